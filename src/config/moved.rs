//! The sections a firmware file no longer takes: the simulator's settings, moved to their
//! own file (`firmware_cfg/sim.toml`, `--sim-config FILE`). A firmware file that still has
//! one is refused with the key and where it lives now, rather than with serde's "unknown
//! field".

use super::ConfigError;

/// (old key path in the firmware file, its table in the simulator's settings, a note on
/// what of it stayed a box fact or moved further).
const MOVED: [(&str, &str, &str); 5] = [
    (
        "camera",
        "[camera]",
        "; whether the camera is simulated is the box's `vision.backend = \"sim\" | \"udp\"`",
    ),
    (
        "dvrk.sim",
        "[arm]",
        "; whether the arm is simulated is the box's `dvrk.backend = \"sim\" | \"udp\"`",
    ),
    (
        "can.sim",
        "[drives]",
        " (its `drive` table as [drives.actuator]); the simulated drives run when `can.backend = \"sim\"`",
    ),
    ("tasks.debridement.grasp", "[grasp]", ""),
    ("experiments", "[experiments]", ""),
];

/// The first moved section `file` (already parsed as a table) still has, as an error naming
/// it and its new home.
pub(super) fn refuse(source: &str, file: &toml::Table) -> Result<(), ConfigError> {
    for (path, home, note) in MOVED {
        if lookup(file, path) {
            return Err(ConfigError::invalid(
                source,
                path,
                format!(
                    "moved to the simulator settings: put it in a --sim-config file as {home}{note}"
                ),
            ));
        }
    }
    Ok(())
}

/// Whether the dotted `path` names a key of `table`.
fn lookup(table: &toml::Table, path: &str) -> bool {
    let mut at = table;
    let mut keys = path.split('.').peekable();
    while let Some(key) = keys.next() {
        match (at.get(key), keys.peek()) {
            (None, _) => return false,
            (Some(_), None) => return true,
            (Some(toml::Value::Table(inner)), Some(_)) => at = inner,
            (Some(_), Some(_)) => return false,
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refused(text: &str) -> Option<(String, String)> {
        let table: toml::Table = text.parse().unwrap();
        refuse("f.toml", &table).err().map(|e| match e {
            ConfigError::Invalid { path, reason, .. } => (path, reason),
            other => panic!("{other}"),
        })
    }

    // Each moved section's refusal: tests/config.rs and, through the binary,
    // tests/sim_settings.rs.

    #[test]
    fn the_box_keys_of_the_same_sections_pass() {
        assert_eq!(
            refused(
                "[dvrk]\nbackend = \"udp\"\n[can]\nbackend = \"sim\"\n[tasks.debridement]\nlift_m = 0.01\n"
            ),
            None
        );
        // `sim` as a value, not a table, is no moved section.
        assert_eq!(refused("[can]\nbackend = \"sim\"\n"), None);
        let (path, reason) = refused("[tasks.debridement.grasp]\nseed = 1\n").unwrap();
        assert_eq!(path, "tasks.debridement.grasp");
        assert!(reason.ends_with("as [grasp]"), "{reason}");
    }
}

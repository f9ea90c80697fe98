//! The optional datagram authentication: an HMAC-SHA256 key read from a file, and the
//! truncated tag that closes a version-2 datagram.
//!
//! Owns the key (loading and validating its file) and the tag: HMAC-SHA256 over the first
//! 76 bytes of the datagram (the version-1 layout with version = 2), truncated to its first
//! [`TAG_LEN`] bytes (128 bits, the truncation RFC 2104 §5 and NIST SP 800-107 allow for
//! a 256-bit MAC). Verification is constant-time (`hmac`'s `verify_truncated_left`, the
//! truncated form of `verify_slice`). Pure apart from [`AuthKey::from_file`].

use hmac::{Hmac, Mac};
use sha2::Sha256;
use std::path::Path;
use thiserror::Error;

/// Bytes of the truncated HMAC-SHA256 tag at the end of a version-2 datagram.
pub const TAG_LEN: usize = 16;
/// Fewest key bytes accepted: the SHA-256 output length (RFC 2104 §3).
pub const MIN_KEY_LEN: usize = 32;

/// Why a key file was refused. The message names the file.
#[derive(Debug, Error, PartialEq)]
pub enum KeyError {
    #[error("{path}: cannot read the HMAC key file: {reason}")]
    Read { path: String, reason: String },
    #[error(
        "{path}: the HMAC key must be hexadecimal digits (e.g. `openssl rand -hex 32`): {reason}"
    )]
    NotHex { path: String, reason: String },
    #[error("{path}: the HMAC key is {len} bytes, at least {MIN_KEY_LEN} are required")]
    TooShort { path: String, len: usize },
}

/// A keyed HMAC-SHA256, ready to tag or verify datagrams. Its `Debug` never shows the key.
#[derive(Clone)]
pub struct AuthKey {
    mac: Hmac<Sha256>,
}

impl std::fmt::Debug for AuthKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("AuthKey(..)")
    }
}

impl AuthKey {
    /// A key from raw bytes (at least [`MIN_KEY_LEN`]).
    pub fn new(key: &[u8]) -> Result<Self, usize> {
        if key.len() < MIN_KEY_LEN {
            return Err(key.len());
        }
        // HMAC accepts keys of any length; the error cannot occur.
        Hmac::<Sha256>::new_from_slice(key)
            .map(|mac| AuthKey { mac })
            .map_err(|_| key.len())
    }

    /// Read the key file: hexadecimal digits (surrounding whitespace ignored), at least
    /// [`MIN_KEY_LEN`] bytes once decoded. Every error names the file.
    pub fn from_file(path: &Path) -> Result<Self, KeyError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| KeyError::Read {
            path: name.clone(),
            reason: e.to_string(),
        })?;
        let bytes = parse_hex(text.trim()).map_err(|reason| KeyError::NotHex {
            path: name.clone(),
            reason,
        })?;
        AuthKey::new(&bytes).map_err(|len| KeyError::TooShort { path: name, len })
    }

    /// The truncated tag of `message`.
    pub fn tag(&self, message: &[u8]) -> [u8; TAG_LEN] {
        let mut mac = self.mac.clone();
        mac.update(message);
        let full = mac.finalize().into_bytes();
        let mut tag = [0u8; TAG_LEN];
        tag.copy_from_slice(&full[..TAG_LEN]);
        tag
    }

    /// Whether `tag` is the truncated tag of `message`, compared in constant time.
    pub fn verify(&self, message: &[u8], tag: &[u8]) -> bool {
        let mut mac = self.mac.clone();
        mac.update(message);
        tag.len() == TAG_LEN && mac.verify_truncated_left(tag).is_ok()
    }
}

fn parse_hex(s: &str) -> Result<Vec<u8>, String> {
    if s.is_empty() {
        return Err("the file is empty".into());
    }
    if !s.len().is_multiple_of(2) {
        return Err(format!("{} digits, an even number is required", s.len()));
    }
    s.as_bytes()
        .chunks(2)
        .enumerate()
        .map(|(i, pair)| {
            std::str::from_utf8(pair)
                .ok()
                .and_then(|p| u8::from_str_radix(p, 16).ok())
                .ok_or_else(|| format!("character {} is not a hex digit pair", 2 * i + 1))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_file(name: &str, text: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("intersync-auth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn rfc4231_case_6_truncated_to_16_bytes() {
        // RFC 4231 test case 6 (the first with a key of at least 32 bytes): the first 16
        // bytes of its HMAC-SHA-256.
        let key = AuthKey::new(&[0xaa; 131]).unwrap();
        let tag = key.tag(b"Test Using Larger Than Block-Size Key - Hash Key First");
        assert_eq!(
            tag,
            [
                0x60, 0xe4, 0x31, 0x59, 0x1e, 0xe0, 0xb6, 0x7f, 0x0d, 0x8a, 0x26, 0xaa, 0xcb, 0xf5,
                0xb7, 0x7f
            ]
        );
        assert!(key.verify(
            b"Test Using Larger Than Block-Size Key - Hash Key First",
            &tag
        ));
        let mut bad = tag;
        bad[15] ^= 1;
        assert!(!key.verify(
            b"Test Using Larger Than Block-Size Key - Hash Key First",
            &bad
        ));
        assert!(!key.verify(
            b"Test Using Larger Than Block-Size Key - Hash Key First",
            &tag[..8]
        ));
    }

    #[test]
    fn key_files_are_validated_and_errors_name_the_file() {
        let good = temp_file("good.key", &format!("{}\n", "ab".repeat(32)));
        assert!(AuthKey::from_file(&good).is_ok());
        let short = temp_file("short.key", &"ab".repeat(16));
        let e = AuthKey::from_file(&short).unwrap_err();
        assert!(matches!(e, KeyError::TooShort { len: 16, .. }), "{e}");
        assert!(
            e.to_string().starts_with(&short.display().to_string()),
            "{e}"
        );
        let junk = temp_file("junk.key", &"zz".repeat(32));
        assert!(matches!(
            AuthKey::from_file(&junk),
            Err(KeyError::NotHex { .. })
        ));
        let odd = temp_file("odd.key", &"a".repeat(65));
        assert!(matches!(
            AuthKey::from_file(&odd),
            Err(KeyError::NotHex { .. })
        ));
        let empty = temp_file("empty.key", "  \n");
        assert!(matches!(
            AuthKey::from_file(&empty),
            Err(KeyError::NotHex { .. })
        ));
        let missing = std::env::temp_dir().join("intersync-no-such.key");
        let e = AuthKey::from_file(&missing).unwrap_err();
        assert!(matches!(e, KeyError::Read { .. }));
        assert!(e.to_string().contains("intersync-no-such.key"), "{e}");
    }
}

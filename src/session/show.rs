//! Where a runtime shows what happens while it runs: result lines, messages (monitor lines,
//! faults, warnings) and one status line. The shell implements it on its console, so that
//! the lines of every thread (the platform monitor, the CAN monitor, the dVRK link, the
//! trial) and the status line never interleave; nothing in `session` prints on its own.
//! Called from monitor and supervisor threads only, never from an RT or release thread.

/// Lines and a status line, written whole.
pub trait Show: Sync {
    /// A result line (a cut, a grasp): stdout.
    fn line(&self, text: &str);
    /// A message for the operator (a monitor line, a fault, a warning): stderr.
    fn message(&self, text: &str);
    /// The status line `text`; `key` is what must change for a plain-text line to be written.
    fn status(&self, text: &str, key: &str);
    fn end_status(&self);
}

//! The output of the long-running commands while they run (`run`, `platform`): event lines
//! from any thread (the platform monitor, the CAN monitor, the trial) and one status line,
//! never interleaved.
//!
//! One writer: every line goes through [`CONSOLE`], which holds a lock while it writes. On a
//! terminal (stderr) the status line is drawn in place at the bottom: an event line first
//! clears it, is written whole, and the status is drawn again below it. Otherwise (a pipe, a
//! file) there is no in-place drawing: each event is one plain line, and the status is one
//! plain line each time what it says (apart from the clock) changes. Not for the RT thread:
//! it locks, allocates and writes.

use std::io::{IsTerminal, Write};
use std::sync::{LazyLock, Mutex, MutexGuard};

use crate::session::show::Show;

/// Clears the terminal line the cursor is on and returns to its start.
const CLEAR_LINE: &str = "\r\x1b[2K";

/// The process's console.
pub static CONSOLE: LazyLock<Console> =
    LazyLock::new(|| Console::new(std::io::stderr().is_terminal()));

/// Event lines and a status line on stdout and stderr.
pub struct Console {
    tty: bool,
    state: Mutex<Status>,
}

#[derive(Default)]
struct Status {
    /// The status line drawn now (terminal).
    shown: Option<String>,
    /// What the last plain status line said, apart from the clock (not a terminal).
    last_key: Option<String>,
}

/// Which stream an event line goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stream {
    Out,
    Err,
}

impl Console {
    fn new(tty: bool) -> Console {
        Console {
            tty,
            state: Mutex::new(Status::default()),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Status> {
        // A writer that panicked leaves nothing half-done that matters here.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// An event line on stdout (results: cuts, grasps).
    pub fn out(&self, line: &str) {
        self.event(Stream::Out, line);
    }

    /// An event line on stderr (monitor lines, faults, warnings).
    pub fn err(&self, line: &str) {
        self.event(Stream::Err, line);
    }

    fn event(&self, stream: Stream, line: &str) {
        let state = self.lock();
        let mut err = std::io::stderr().lock();
        if let (true, Some(_)) = (self.tty, &state.shown) {
            let _ = err.write_all(CLEAR_LINE.as_bytes());
            let _ = err.flush();
        }
        let text = format!("{line}\n");
        match stream {
            Stream::Out => {
                let mut out = std::io::stdout().lock();
                let _ = out.write_all(text.as_bytes());
                let _ = out.flush();
            }
            Stream::Err => {
                let _ = err.write_all(text.as_bytes());
            }
        }
        if let (true, Some(shown)) = (self.tty, &state.shown) {
            let _ = err.write_all(shown.as_bytes());
        }
        let _ = err.flush();
    }

    /// The status: `text`, drawn in place on a terminal; otherwise a plain line on stderr
    /// when `key` (what `text` says apart from the clock) changed.
    pub fn status(&self, text: &str, key: &str) {
        let mut state = self.lock();
        let mut err = std::io::stderr().lock();
        if self.tty {
            let _ = write!(err, "{CLEAR_LINE}{text}");
            state.shown = Some(text.to_string());
        } else if state.last_key.as_deref() != Some(key) {
            let _ = writeln!(err, "{text}");
            state.last_key = Some(key.to_string());
        }
        let _ = err.flush();
    }

    /// Ends the status line: on a terminal it stays as the last thing drawn, and what
    /// follows starts on a new line.
    pub fn end_status(&self) {
        let mut state = self.lock();
        if self.tty && state.shown.take().is_some() {
            let mut err = std::io::stderr().lock();
            let _ = writeln!(err);
            let _ = err.flush();
        }
        state.last_key = None;
    }
}

/// The session's lines and status line on the console.
impl Show for Console {
    fn line(&self, text: &str) {
        self.out(text);
    }

    fn message(&self, text: &str) {
        self.err(text);
    }

    fn status(&self, text: &str, key: &str) {
        Console::status(self, text, key);
    }

    fn end_status(&self) {
        Console::end_status(self);
    }
}

//! Why a session could not be run: bad input (the configuration, the profile) or the
//! machine (sockets, threads, privileges). The shell maps them to its exit statuses.

use thiserror::Error;

/// Why a platform run or a trial could not be run.
#[derive(Debug, Error)]
pub enum TrialError {
    #[error("{0}")]
    Input(String),
    #[error("{0}")]
    System(String),
}

impl TrialError {
    pub(crate) fn input(e: impl std::fmt::Display) -> TrialError {
        TrialError::Input(e.to_string())
    }

    pub(crate) fn system(e: impl std::fmt::Display) -> TrialError {
        TrialError::System(e.to_string())
    }
}

//! Configuration errors: every one names the file, the key path and the reason.

use serde::de::DeserializeOwned;
use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {reason}")]
    Io { file: String, reason: String },
    #[error("{file}: line {line}: {reason}")]
    Syntax {
        file: String,
        line: usize,
        reason: String,
    },
    #[error("{file}: {path}: {reason}")]
    Invalid {
        file: String,
        path: String,
        reason: String,
    },
}

impl ConfigError {
    pub fn io(file: &str, e: &std::io::Error) -> ConfigError {
        ConfigError::Io {
            file: file.to_string(),
            reason: e.to_string(),
        }
    }

    pub fn invalid(file: &str, path: &str, reason: String) -> ConfigError {
        ConfigError::Invalid {
            file: file.to_string(),
            path: path.to_string(),
            reason,
        }
    }

    /// The key path at fault, when the error is about one key.
    pub fn path(&self) -> Option<&str> {
        match self {
            ConfigError::Invalid { path, .. } => Some(path),
            _ => None,
        }
    }
}

/// Deserializes TOML, turning serde's errors into ones that name the key path (or, for
/// syntax errors, the line). Also the simulator's settings' loader.
pub fn deserialize<T: DeserializeOwned>(file: &str, text: &str) -> Result<T, ConfigError> {
    let line_of = |span: Option<std::ops::Range<usize>>| {
        span.map_or(1, |s| {
            text[..s.start.min(text.len())].matches('\n').count() + 1
        })
    };
    let de = toml::Deserializer::parse(text).map_err(|e| ConfigError::Syntax {
        file: file.to_string(),
        line: line_of(e.span()),
        reason: e.message().to_string(),
    })?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let reason = format!("{} (line {})", inner.message(), line_of(inner.span()));
        ConfigError::Invalid {
            file: file.to_string(),
            path,
            reason,
        }
    })
}

//! The one error type of the crate. Every message is a single line that names the file,
//! field or value at fault.

use std::path::PathBuf;

/// Everything that can go wrong loading data, training or predicting.
#[derive(Debug, thiserror::Error)]
pub enum EstimatorError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// An image file could not be decoded.
    #[error("{path}: cannot decode image: {message}")]
    ImageDecode { path: PathBuf, message: String },
    /// An image has the wrong size or pixel format.
    #[error("{what}: {message}")]
    BadImage { what: String, message: String },
    /// A dataset file (targets.csv) is malformed.
    #[error("{path}: {message}")]
    Dataset { path: PathBuf, message: String },
    /// A configuration or model file is malformed or inconsistent.
    #[error("{path}: {message}")]
    Config { path: PathBuf, message: String },
    /// A value given by the caller is out of range.
    #[error("invalid {name} = {value}: {message}")]
    Invalid {
        name: &'static str,
        value: String,
        message: String,
    },
    /// The checkpoint does not match the network its config describes.
    #[error("{path}: checkpoint does not match model.json: {message}")]
    Checkpoint { path: PathBuf, message: String },
    /// A numerical failure (non-finite loss, prediction, ...).
    #[error("numerical failure: {0}")]
    Numerical(String),
    /// An error from candle (tensor shapes, ...), kept as the source. The message shows
    /// only its first line: candle errors can carry multi-line backtraces.
    #[error("tensor error: {}", first_line(.0))]
    Candle(#[from] candle_core::Error),
}

fn first_line(e: &candle_core::Error) -> String {
    e.to_string().lines().next().unwrap_or("").to_string()
}

impl EstimatorError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        EstimatorError::Io {
            path: path.into(),
            source,
        }
    }
    pub(crate) fn invalid(name: &'static str, value: impl ToString, message: &str) -> Self {
        EstimatorError::Invalid {
            name,
            value: value.to_string(),
            message: message.to_string(),
        }
    }
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, EstimatorError>;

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
    /// A numerical failure: a non-finite loss, prediction or NLL.
    #[error("numerical failure: {0}")]
    Numerical(String),
    /// A tensor reached a layer with the wrong shape.
    #[error("{layer}: the input is {got}, expected {expected}")]
    Shape {
        /// The layer ("linear layer", "head").
        layer: &'static str,
        /// The shape it got.
        got: String,
        /// The shape it takes.
        expected: String,
    },
    /// A value could not be encoded as JSON.
    #[error("{what}: cannot encode as JSON: {source}")]
    Json {
        /// What was being encoded (the file it was for).
        what: String,
        #[source]
        source: serde_json::Error,
    },
    /// The distribution of a tensor's initial weights could not be made.
    #[error("initial weights of {tensor}: {message}")]
    Distribution {
        /// The tensor's name.
        tensor: String,
        /// What the distribution said.
        message: String,
    },
    /// The network's variable map was poisoned by a thread that panicked holding its lock.
    #[error("the network's variable map lock is poisoned (a thread panicked holding it)")]
    LockPoisoned,
    /// An operation that needs the log-variance head on a network without it.
    #[error("{0}: the network has no log-variance head")]
    NoLogVarHead(&'static str),
    /// A result that the code's own invariants guarantee was missing.
    #[error("internal error: {0}")]
    Internal(&'static str),
    /// `TACTILE_BENCH_SIMD` names no instruction set, or one the CPU lacks.
    #[error(transparent)]
    Simd(#[from] kernels::SimdError),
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

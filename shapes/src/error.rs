use thiserror::Error;

/// Errors from building shapes and computing metrics.
#[derive(Debug, Error)]
pub enum ShapeError {
    /// A parameter that must be finite and positive was not.
    #[error("{name} must be finite and > 0, got {value}")]
    NonPositive { name: &'static str, value: f64 },
    /// A non-finite coordinate in an input point list.
    #[error("point {index} is not finite: ({x}, {y})")]
    NonFinite { index: usize, x: f64, y: f64 },
    /// Fewer points than a polygon or metric needs.
    #[error("need at least {needed} points, got {got}")]
    TooFewPoints { needed: usize, got: usize },
    /// A polygon or trajectory encloses no area.
    #[error("the polygon encloses zero area")]
    ZeroArea,
    /// Reading a file failed.
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// A CSV file was malformed; `line` is 1-based and counts the header.
    #[error("{path}: line {line}, column {column}: {message}")]
    Csv {
        path: String,
        line: u64,
        column: String,
        message: String,
    },
}

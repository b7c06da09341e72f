use thiserror::Error;

/// Errors from building shapes and computing metrics.
#[derive(Debug, Error)]
pub enum ShapeError {
    /// A parameter that must be finite and positive was not.
    #[error("{name} must be finite and > 0, got {value}")]
    NonPositive { name: &'static str, value: f64 },
    /// A parameter outside its allowed range.
    #[error("{name} must be in {range}, got {value}")]
    OutOfRange {
        name: &'static str,
        value: f64,
        range: String,
    },
    /// A non-finite coordinate in an input point list (`index` is 0-based).
    #[error("point {index} is not finite: ({x}, {y})")]
    NonFinite { index: usize, x: f64, y: f64 },
    /// Fewer points than a polygon or metric needs.
    #[error("need at least {needed} points, got {got}")]
    TooFewPoints { needed: usize, got: usize },
    /// A polygon or trajectory encloses no area.
    #[error("the closed polygon encloses zero area")]
    ZeroArea,
    /// A polygon's boundary crosses or touches itself (0-based segment indices; segment `i`
    /// runs from point `i` to point `i + 1`).
    #[error("the polygon is not simple: segments {first} and {second} intersect")]
    SelfIntersecting { first: usize, second: usize },
    /// A shape spec that is neither a built-in name nor a CSV file.
    #[error("unknown shape '{spec}': expected disk, clover, teardrop or the path of an x_mm,y_mm CSV file")]
    UnknownShape { spec: String },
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
    /// A CSV file lacks a required column.
    #[error("{path}: the header has no '{column}' column (need at least x_mm,y_mm)")]
    MissingColumn { path: String, column: String },
    /// An error about the contents of a file as a whole (too few points, zero area...).
    #[error("{path}: {source}")]
    InFile {
        path: String,
        #[source]
        source: Box<ShapeError>,
    },
}

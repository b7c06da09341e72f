use thiserror::Error;

/// Errors from the simulator and the dataset writer. Every message is one line and names
/// the field, file or value at fault.
#[derive(Debug, Error)]
pub enum SimError {
    /// A config value out of range; `field` is its dotted path (`contact.depth_mm`).
    #[error("config field {field}: {message}")]
    InvalidConfig { field: String, message: String },
    /// A config file that is not valid TOML for [`crate::SimConfig`].
    #[error("{path}{}: {message}", line.map(|l| format!(", line {l}")).unwrap_or_default())]
    ConfigParse {
        path: String,
        line: Option<usize>,
        message: String,
    },
    /// A config file that parsed but failed validation.
    #[error("{path}: {source}")]
    InConfigFile {
        path: String,
        #[source]
        source: Box<SimError>,
    },
    /// A pose with a non-finite component.
    #[error("{what} pose is not finite: ({x}, {y}, {yaw})")]
    NonFinitePose {
        what: &'static str,
        x: f64,
        y: f64,
        yaw: f64,
    },
    /// The dynamics blew up (a non-finite pin position): a config with a too-large step.
    #[error("the pin dynamics diverged (non-finite state); lower skin.dt_s or the stiffnesses")]
    Diverged,
    /// A file-system operation failed.
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// Encoding or decoding an image failed.
    #[error("{path}: {message}")]
    Image { path: String, message: String },
    /// Writing or reading JSON failed.
    #[error("{path}: {message}")]
    Json { path: String, message: String },
    /// The output folder already holds files and neither force nor resume was asked for.
    #[error("{path} is not empty (use --force to overwrite or --resume to complete it)")]
    NotEmpty { path: String },
    /// Another `generate` is writing the folder.
    #[error(
        "{path}: the folder is being written by process {pid}; wait for it (or, if no such \
         process runs, delete the lock file)"
    )]
    Locked { path: String, pid: u32 },
    /// A resume target that does not match the requested run.
    #[error("cannot resume {path}: {message}")]
    ResumeMismatch { path: String, message: String },
    /// A bad argument to a dataset function.
    #[error("{name}: {message}")]
    InvalidArgument { name: &'static str, message: String },
}

impl SimError {
    pub(crate) fn invalid(field: &str, message: impl Into<String>) -> Self {
        SimError::InvalidConfig {
            field: field.to_string(),
            message: message.into(),
        }
    }

    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        SimError::Io {
            path: path.display().to_string(),
            source,
        }
    }
}

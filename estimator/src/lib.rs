//! Uncertainty-aware tactile pose estimation (paper §III): a ResNet18-family CNN in candle,
//! its training, and an assumed-density-filtering (ADF) + Monte-Carlo-dropout predictor that
//! returns a mean and a total variance per pose parameter.
//!
//! Why it is built this way:
//! - Training and inference use different network structs over the same named tensors:
//!   `net::ResNet` (candle `Var`s, batch-norm in train mode) and `fused::FusedNet`
//!   (batch-norm folded into the convolutions, exact in eval mode). The ADF pass runs on the
//!   fused net, so its mean with zero input variance *is* the deterministic forward pass.
//! - With head-only dropout the trunk runs once in ADF and only the last layer is sampled
//!   (the hidden layer's Gaussian is shared by all samples), so n = 13 samples cost little
//!   more than one ADF pass; the sweep in [`tune`](mod@tune) reuses the hidden Gaussians across p.
//! - Every random draw comes from a seeded ChaCha8 stream (candle's CPU RNG cannot be seeded).
//!
//! Units: inputs are 128×128 8-bit gray images; outputs are x in mm and yaw in degrees,
//! variances in mm² and deg². Internally the network works in labels normalised to [−1, 1]
//! by the training split's ranges (stored in `model.json`).

pub mod adf;
mod bn;
pub mod config;
pub mod data;
mod error;
mod fused;
mod head;
mod hetero;
mod linear;
pub mod method;
pub mod model;
mod net;
mod ops;
mod pool;
/// The camera preprocessing (the `preprocess` crate), which the dataset loader applies to
/// recorded images of other sizes.
pub use preprocess;
pub mod quality;
pub mod simd;
mod torch_names;
pub mod train;
pub mod tune;

#[cfg(test)]
mod reliability_tests;
#[cfg(test)]
mod test_util;

pub use config::{
    AdfConfig, DropoutPlacement, LabelRanges, McConfig, NetConfig, Range, IMAGE_SIZE,
};
pub use data::{Columns, Dataset, DatasetLayout, Sample, Split};
pub use error::{EstimatorError, Result};
pub use method::{assess, tune_method, Assessment, Method, MethodTune, MethodTuneSpec};
pub use model::{Model, ModelInfo, PosePrediction, TunedMc, UncertainPredictor};
pub use train::{
    train, EpochLog, LrSchedule, TrainConfig, TrainProgress, TrainReport, TrainingSummary,
};
pub use tune::{tune, TuneRow, TuneSpec};

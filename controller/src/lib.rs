//! Filtering and control for tactile servoing, and the loop that ties them to a robot.
//!
//! The servo loop drives two small traits: a [`Robot`] (move, read pose, read a tactile
//! image) and a [`PoseEstimator`] (image → edge pose with variance). The simulator, the ABB
//! arm and any test double implement `Robot`; the candle network and an oracle implement
//! `PoseEstimator`. Nothing here knows which one it is talking to.

mod kalman;
mod robot;

pub use kalman::{KalmanFilter1d, PoseFilter};
pub use robot::{EstimateError, Measurement, PoseEstimator, Robot, RobotError};

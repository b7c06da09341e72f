//! Filtering and control for tactile servoing, and the loop that ties them to a robot.
//!
//! The servo loop drives two small traits: a [`Robot`] (move, read pose, read a tactile
//! image) and a [`PoseEstimator`] (image → edge pose with variance). The simulator, the ABB
//! arm and any test double implement `Robot`; the candle network and an oracle implement
//! `PoseEstimator`. Nothing here knows which one it is talking to.
//!
//! Pieces: [`KalmanFilter1d`] / [`PoseFilter`] (paper eq. 1), [`PiController`] (the lab's PI
//! law with integral clipping and a tangential step), [`Limiter`] (a workspace/step-size
//! decorator around any robot), and [`run_servo`], the loop that records every step.

mod config;
mod kalman;
mod limiter;
mod pi;
mod robot;
mod servo;

pub use config::ConfigError;
pub use kalman::{KalmanFilter1d, PoseFilter};
pub use limiter::{Limiter, LimiterConfig};
pub use pi::{PiConfig, PiController};
pub use robot::{EstimateError, Measurement, PoseEstimator, Robot, RobotError};
pub use servo::{
    run_servo, run_servo_until, run_servo_with, ConstantR, KalmanConfig, ServoConfig, ServoError,
    ServoOutcome, ServoRecord, ServoStatus,
};

use image::GrayImage;
use shapes::{EdgePose, Pose2};
use thiserror::Error;

/// Why a robot (simulated or real) could not do what it was asked.
#[derive(Debug, Error)]
pub enum RobotError {
    /// The command was refused before anything moved (workspace box, step size, NaN).
    #[error("refused: {0}")]
    Refused(String),
    /// The connection to the robot or sensor failed (dropped, timed out, short reply, nack).
    #[error("connection: {0}")]
    Connection(String),
    /// Anything else the backend reports.
    #[error("{0}")]
    Backend(String),
}

/// A robot carrying a tactile sensor, seen as a planar pose in the work frame.
///
/// The servo loop is the only caller; it calls `move_to` with the next commanded pose and
/// `read_image` once per step. Backends decide how "move" happens: the simulator slides in
/// contact (so shear builds up), the ABB arm moves linearly at its set speed.
pub trait Robot {
    /// Move the sensor to `pose` (work frame, mm/deg) and wait until the motion is done.
    fn move_to(&mut self, pose: Pose2) -> Result<(), RobotError>;
    /// The sensor's current pose as the robot reports it.
    fn pose(&mut self) -> Result<Pose2, RobotError>;
    /// A 128×128 binary tactile image taken at the current pose.
    fn read_image(&mut self) -> Result<GrayImage, RobotError>;
    /// The true edge-relative pose, where the backend knows it (simulators); `None` on
    /// real hardware.
    fn true_edge_pose(&self) -> Option<EdgePose> {
        None
    }
}

impl<R: Robot + ?Sized> Robot for Box<R> {
    fn move_to(&mut self, pose: Pose2) -> Result<(), RobotError> {
        (**self).move_to(pose)
    }
    fn pose(&mut self) -> Result<Pose2, RobotError> {
        (**self).pose()
    }
    fn read_image(&mut self) -> Result<GrayImage, RobotError> {
        (**self).read_image()
    }
    fn true_edge_pose(&self) -> Option<EdgePose> {
        (**self).true_edge_pose()
    }
}

/// One estimate of the edge pose from one tactile image: means and variances in physical
/// units (mm, deg, mm², deg²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    pub x_mm: f64,
    pub yaw_deg: f64,
    pub var_x_mm2: f64,
    pub var_yaw_deg2: f64,
}

/// Anything that turns a tactile image into an edge-pose estimate with variance.
pub trait PoseEstimator {
    /// Estimate the edge pose from `image`. `None` means "no usable estimate" (the filter
    /// then skips its update); an `Err` stops the loop.
    fn estimate(&mut self, image: &GrayImage) -> Result<Option<Measurement>, EstimateError>;
}

/// The estimator failed on an image (bad size, backend error).
#[derive(Debug, Error)]
#[error("estimator: {0}")]
pub struct EstimateError(pub String);

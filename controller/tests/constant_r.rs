//! The `kalman-constant-r` variant against the per-step R_k: an oracle whose noise level
//! changes from step to step (mostly precise, sometimes a wild outlier) and which reports
//! each step's true variance. Per-step R_k down-weights the outliers; a constant R (the mean
//! variance) cannot, so its filtered estimates and trajectory are worse.

use controller::{
    run_servo, ConstantR, EstimateError, KalmanConfig, Measurement, PoseEstimator, Robot,
    RobotError, ServoConfig, ServoError, ServoStatus,
};
use image::GrayImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use shapes::{Contour, Disk, EdgePose, Pose2, TrajectoryMetrics};
use std::cell::RefCell;
use std::sync::Arc;

/// Moves exactly where commanded.
struct Kinematic {
    contour: Arc<dyn Contour>,
    pose: Option<Pose2>,
}

impl Robot for Kinematic {
    fn move_to(&mut self, pose: Pose2) -> Result<(), RobotError> {
        self.pose = Some(pose);
        Ok(())
    }
    fn pose(&mut self) -> Result<Pose2, RobotError> {
        self.pose
            .ok_or_else(|| RobotError::Backend("not placed".into()))
    }
    fn read_image(&mut self) -> Result<GrayImage, RobotError> {
        Ok(GrayImage::new(128, 128))
    }
    fn true_edge_pose(&self) -> Option<EdgePose> {
        self.pose.map(|p| EdgePose::of(self.contour.as_ref(), &p))
    }
}

/// Truth + noise of σ = `sd.0` (probability 1 − `outlier`) or `sd.1`, reporting σ².
struct Mixed {
    contour: Arc<dyn Contour>,
    pose: Option<Pose2>,
    rng: ChaCha8Rng,
    outlier: f64,
    sd: (f64, f64),
}

const YAW_PER_MM: f64 = 10.0;

impl Mixed {
    fn measure(&mut self) -> Option<Measurement> {
        let t = EdgePose::of(self.contour.as_ref(), &self.pose?);
        let sd = if self.rng.random_bool(self.outlier) {
            self.sd.1
        } else {
            self.sd.0
        };
        let zx: f64 = StandardNormal.sample(&mut self.rng);
        let zy: f64 = StandardNormal.sample(&mut self.rng);
        Some(Measurement {
            x_mm: t.x_mm + sd * zx,
            yaw_deg: t.yaw_deg + YAW_PER_MM * sd * zy,
            var_x_mm2: sd * sd,
            var_yaw_deg2: (YAW_PER_MM * sd).powi(2),
        })
    }
}

/// Hands on what the robot measured at its last image.
struct Slot<'a>(&'a RefCell<Option<Measurement>>);

impl PoseEstimator for Slot<'_> {
    fn estimate(&mut self, _image: &GrayImage) -> Result<Option<Measurement>, EstimateError> {
        Ok(*self.0.borrow())
    }
}

/// A robot that measures (with [`Mixed`]) on every image read, so the estimator sees the
/// pose the image was taken at.
struct Measuring<'a> {
    robot: Kinematic,
    est: Mixed,
    slot: &'a RefCell<Option<Measurement>>,
}

impl Robot for Measuring<'_> {
    fn move_to(&mut self, pose: Pose2) -> Result<(), RobotError> {
        self.est.pose = Some(pose);
        self.robot.move_to(pose)
    }
    fn pose(&mut self) -> Result<Pose2, RobotError> {
        self.robot.pose()
    }
    fn read_image(&mut self) -> Result<GrayImage, RobotError> {
        *self.slot.borrow_mut() = self.est.measure();
        self.robot.read_image()
    }
    fn true_edge_pose(&self) -> Option<EdgePose> {
        self.robot.true_edge_pose()
    }
}

/// One lap; returns (filtered x MAE against the truth, trajectory metrics).
fn lap(
    seed: u64,
    kalman: KalmanConfig,
) -> Result<(f64, TrajectoryMetrics), Box<dyn std::error::Error>> {
    let contour: Arc<dyn Contour> = Arc::new(Disk::default());
    let slot = RefCell::new(None);
    let mut robot = Measuring {
        robot: Kinematic {
            contour: contour.clone(),
            pose: None,
        },
        est: Mixed {
            contour: contour.clone(),
            pose: None,
            rng: ChaCha8Rng::seed_from_u64(seed),
            outlier: 0.15,
            sd: (0.1, 1.5),
        },
        slot: &slot,
    };
    let cfg = ServoConfig {
        kalman,
        ..ServoConfig::default()
    };
    let out = run_servo(&mut robot, &mut Slot(&slot), contour.as_ref(), &cfg);
    assert_eq!(out.status, ServoStatus::Completed, "{:?}", out.error);
    let errs: Vec<f64> = out
        .records
        .iter()
        .filter_map(|r| Some((r.filtered?.x_mm - r.true_edge?.x_mm).abs()))
        .collect();
    let mae = errs.iter().sum::<f64>() / errs.len() as f64;
    Ok((
        mae,
        TrajectoryMetrics::compute(contour.as_ref(), &out.trajectory())?,
    ))
}

#[test]
fn per_step_r_beats_a_constant_r_on_mixed_noise() -> Result<(), Box<dyn std::error::Error>> {
    // The mean reported variance: 0.85·0.1² + 0.15·1.5².
    let mean_var = 0.85 * 0.01 + 0.15 * 2.25;
    let constant = KalmanConfig {
        constant_r: Some(ConstantR {
            x_mm2: mean_var,
            yaw_deg2: YAW_PER_MM * YAW_PER_MM * mean_var,
        }),
        ..KalmanConfig::default()
    };
    for seed in [1, 2, 3] {
        let (mae_k, m_k) = lap(seed, KalmanConfig::default())?;
        let (mae_c, m_c) = lap(seed, constant)?;
        assert!(
            mae_k < 0.8 * mae_c,
            "seed {seed}: filtered x MAE per-step R {mae_k} vs constant R {mae_c}"
        );
        let (rk, rc) = (m_k.mae_mm.ok_or("disk")?, m_c.mae_mm.ok_or("disk")?);
        assert!(rk < rc, "seed {seed}: radial MAE {rk} vs {rc}");
    }
    Ok(())
}

#[test]
fn a_bad_constant_r_is_a_config_error() {
    for r in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let cfg = ServoConfig {
            kalman: KalmanConfig {
                constant_r: Some(ConstantR {
                    x_mm2: 0.1,
                    yaw_deg2: r,
                }),
                ..KalmanConfig::default()
            },
            ..ServoConfig::default()
        };
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains("kalman.constant_r.yaw_deg2"), "{e}");
        let contour = Disk::default();
        let slot = RefCell::new(None);
        let mut robot = Kinematic {
            contour: Arc::new(Disk::default()),
            pose: None,
        };
        let out = run_servo(&mut robot, &mut Slot(&slot), &contour, &cfg);
        assert!(matches!(out.error, Some(ServoError::Config(_))));
    }
}

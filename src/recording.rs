//! rerun recordings (feature `rerun`): `servo --rerun FILE.rrd` and `evaluate --rerun
//! FILE.rrd`. Open a recording with the rerun viewer (`pip install rerun-sdk`, then
//! `rerun FILE.rrd`).
//!
//! A servo lap, on the timeline `step`:
//! - `world/contour` (static), `world/trajectory` (the sensor path so far), `world/sensor`
//!   (position) and `world/sensor/x_axis`, `world/sensor/y_axis` (its pose): the work frame,
//!   mm;
//! - `tactile/image`: the image the step's estimate came from;
//! - `estimate/{x_mm,yaw_deg}/{raw,filtered}` with `…/plus_sigma`, `…/minus_sigma` and
//!   `estimate/{x_mm,yaw_deg}/truth`: time series;
//! - `edge_pose/{raw,filtered}`: the estimate's 1σ ellipse in the (x mm, yaw °) plane, and
//!   `edge_pose/truth`;
//! - `control/correction/{x_mm,yaw_deg}`: the commanded correction of the step (the move to
//!   the next pose in the sensor frame, less the tangential step).
//!
//! An offline evaluation, on the timeline `test_image` (test images ordered as in
//! `predictions.csv`): `test/image`, `test/{x_mm,yaw_deg}/{prediction,truth,plus_sigma,
//! minus_sigma}`.
//!
//! The file is written under a temporary name and renamed when the recording is finished, so
//! an interrupted run leaves no half-written FILE.rrd.

use controller::ServoRecord;
use image::GrayImage;
use shapes::{Contour, Pose2};
use std::path::Path;
use thiserror::Error;

/// A recording that cannot be written.
#[derive(Debug, Error)]
pub enum RecordingError {
    /// The rerun SDK refused to create or log to the recording.
    #[error("rerun recording {path}: {message}")]
    Rerun {
        /// The recording file.
        path: String,
        /// rerun's message.
        message: String,
    },
    /// The finished file could not be moved into place.
    #[error("rerun recording {path}: {source}")]
    Io {
        /// The recording file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

/// Where a recording goes: a file (written via a temporary name) or a caller's stream.
#[derive(Debug)]
struct Target {
    rec: rerun::RecordingStream,
    /// The file being recorded (under its temporary name until [`Target::finish`]).
    file: Option<atomic_file::Pending>,
    /// The first logging failure (later calls keep going; [`Target::finish`] reports it).
    error: Option<String>,
}

impl Target {
    fn file(path: &Path) -> Result<Self, RecordingError> {
        let pending =
            atomic_file::Pending::begin(path, atomic_file::Durability::Synced).map_err(|e| {
                RecordingError::Io {
                    path: path.display().to_string(),
                    source: e.source,
                }
            })?;
        let rec = rerun::RecordingStreamBuilder::new("tactile-bench")
            .save(pending.temp())
            .map_err(|e| rerun_err(path, e))?;
        Ok(Target {
            rec,
            file: Some(pending),
            error: None,
        })
    }

    fn stream(rec: rerun::RecordingStream) -> Self {
        Target {
            rec,
            file: None,
            error: None,
        }
    }

    fn log<A: rerun::AsComponents + ?Sized>(&mut self, entity: &str, a: &A) {
        if let Err(e) = self.rec.log(entity, a) {
            self.error.get_or_insert(e.to_string());
        }
    }

    fn log_static<A: rerun::AsComponents + ?Sized>(&mut self, entity: &str, a: &A) {
        if let Err(e) = self.rec.log_static(entity, a) {
            self.error.get_or_insert(e.to_string());
        }
    }

    fn scalar(&mut self, entity: &str, v: f64) {
        if v.is_finite() {
            self.log(entity, &rerun::Scalars::single(v));
        }
    }

    /// Mean and mean ± σ under `base/{name}`, `base/{name}/plus_sigma`, `…/minus_sigma`.
    fn with_sigma(&mut self, base: &str, name: &str, mean: f64, var: f64) {
        self.scalar(&format!("{base}/{name}"), mean);
        if var.is_finite() && var >= 0.0 {
            let sd = var.sqrt();
            self.scalar(&format!("{base}/{name}/plus_sigma"), mean + sd);
            self.scalar(&format!("{base}/{name}/minus_sigma"), mean - sd);
        }
    }

    fn image(&mut self, entity: &str, img: &GrayImage) {
        let a = rerun::Image::from_l8(img.as_raw().clone(), [img.width(), img.height()]);
        self.log(entity, &a);
    }

    /// Flush, close and (for a file) rename into place.
    fn finish(self) -> Result<(), RecordingError> {
        let name = self
            .file
            .as_ref()
            .map(|p| p.path().display().to_string())
            .unwrap_or_else(|| "<stream>".into());
        let flushed = self.rec.flush_blocking();
        if self.file.is_some() {
            // Close the file sink (a caller's stream stays theirs).
            self.rec.disconnect();
        }
        drop(self.rec);
        if let Some(message) = self.error {
            return Err(RecordingError::Rerun {
                path: name,
                message,
            });
        }
        flushed.map_err(|e| RecordingError::Rerun {
            path: name.clone(),
            message: e.to_string(),
        })?;
        if let Some(pending) = self.file {
            pending.commit().map_err(|e| RecordingError::Io {
                path: e.path.display().to_string(),
                source: e.source,
            })?;
        }
        Ok(())
    }
}

fn rerun_err(path: &Path, e: impl std::fmt::Display) -> RecordingError {
    RecordingError::Rerun {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

fn xy(x: f64, y: f64) -> [f32; 2] {
    [x as f32, y as f32]
}

/// The recording of one servo lap (see the module docs for its entities).
#[derive(Debug)]
pub struct ServoRecorder {
    target: Target,
    trajectory: Vec<[f32; 2]>,
    last_pose: Option<Pose2>,
    step_mm: f64,
    images: usize,
}

impl ServoRecorder {
    /// Record into `path` (`.rrd`), around `contour`; `step_mm` is the tangential step the
    /// controller adds to every correction.
    pub fn to_file(
        path: &Path,
        contour: &dyn Contour,
        step_mm: f64,
    ) -> Result<Self, RecordingError> {
        Ok(Self::with_target(Target::file(path)?, contour, step_mm))
    }

    /// Record into a caller's stream (e.g. rerun's memory sink).
    pub fn to_stream(rec: rerun::RecordingStream, contour: &dyn Contour, step_mm: f64) -> Self {
        Self::with_target(Target::stream(rec), contour, step_mm)
    }

    fn with_target(mut target: Target, contour: &dyn Contour, step_mm: f64) -> Self {
        let p = contour.perimeter();
        let n = 400;
        let mut outline: Vec<[f32; 2]> = (0..n)
            .map(|i| {
                let b = contour.point_at(p * i as f64 / n as f64);
                xy(b.point.x, b.point.y)
            })
            .collect();
        if let Some(&first) = outline.first() {
            outline.push(first);
        }
        target.log_static("world/contour", &rerun::LineStrips2D::new([outline]));
        ServoRecorder {
            target,
            trajectory: Vec::new(),
            last_pose: None,
            step_mm,
            images: 0,
        }
    }

    /// The image of the next step (its estimate's input; each is followed by that step's
    /// [`ServoRecorder::step`]).
    pub fn image(&mut self, image: &GrayImage) {
        self.target
            .rec
            .set_time_sequence("step", self.images as i64);
        self.target.image("tactile/image", image);
        self.images += 1;
    }

    /// One finished step.
    pub fn step(&mut self, r: &ServoRecord) {
        let t = &mut self.target;
        t.rec.set_time_sequence("step", r.step as i64);
        let pos = xy(r.pose.x_mm, r.pose.y_mm);
        self.trajectory.push(pos);
        t.log(
            "world/trajectory",
            &rerun::LineStrips2D::new([self.trajectory.clone()]),
        );
        t.log("world/sensor", &rerun::Points2D::new([pos]));
        let (s, c) = r.pose.yaw_deg.to_radians().sin_cos();
        let len = 3.0f32;
        t.log(
            "world/sensor/x_axis",
            &rerun::Arrows2D::from_vectors([[len * c as f32, len * s as f32]]).with_origins([pos]),
        );
        t.log(
            "world/sensor/y_axis",
            &rerun::Arrows2D::from_vectors([[-len * s as f32, len * c as f32]]).with_origins([pos]),
        );
        for (name, m) in [("raw", r.raw), ("filtered", r.filtered)] {
            let Some(m) = m else { continue };
            t.with_sigma("estimate/x_mm", name, m.x_mm, m.var_x_mm2);
            t.with_sigma("estimate/yaw_deg", name, m.yaw_deg, m.var_yaw_deg2);
            let half = [m.var_x_mm2.sqrt() as f32, m.var_yaw_deg2.sqrt() as f32];
            if half.iter().all(|h| h.is_finite()) {
                t.log(
                    &format!("edge_pose/{name}"),
                    &rerun::Ellipses2D::from_centers_and_half_sizes(
                        [[m.x_mm as f32, m.yaw_deg as f32]],
                        [half],
                    ),
                );
            }
        }
        if let Some(e) = r.true_edge {
            t.scalar("estimate/x_mm/truth", e.x_mm);
            t.scalar("estimate/yaw_deg/truth", e.yaw_deg);
            t.log(
                "edge_pose/truth",
                &rerun::Points2D::new([[e.x_mm as f32, e.yaw_deg as f32]]),
            );
        }
        // The previous step's command: the move from its pose to this one, in its frame.
        if let Some(prev) = self.last_pose {
            let m = prev.between(&r.pose);
            t.rec.set_time_sequence("step", r.step as i64 - 1);
            t.scalar("control/correction/x_mm", m.x_mm);
            t.scalar("control/correction/yaw_deg", m.yaw_deg);
            t.scalar("control/correction/tangential_mm", m.y_mm - self.step_mm);
        }
        self.last_pose = Some(r.pose);
    }

    /// Flush and close the recording (renaming the file into place).
    pub fn finish(self) -> Result<(), RecordingError> {
        self.target.finish()
    }
}

/// One test image of an offline evaluation.
#[derive(Debug, Clone, Copy)]
pub struct TestPoint<'a> {
    /// 128·128 pixel bytes.
    pub pixels: &'a [u8],
    /// Prediction: x (mm), yaw (deg) and their variances.
    pub prediction: estimator::PosePrediction,
    /// Truth: x (mm), yaw (deg).
    pub truth: (f64, f64),
}

/// Record an offline evaluation's test images with prediction, truth and σ into `path`.
pub fn record_evaluation(path: &Path, points: &[TestPoint]) -> Result<(), RecordingError> {
    let mut t = Target::file(path)?;
    log_evaluation(&mut t, points);
    t.finish()
}

/// [`record_evaluation`] into a caller's stream.
pub fn record_evaluation_to(
    rec: rerun::RecordingStream,
    points: &[TestPoint],
) -> Result<(), RecordingError> {
    let mut t = Target::stream(rec);
    log_evaluation(&mut t, points);
    t.finish()
}

fn log_evaluation(t: &mut Target, points: &[TestPoint]) {
    let n = estimator::IMAGE_SIZE as u32;
    for (i, p) in points.iter().enumerate() {
        t.rec.set_time_sequence("test_image", i as i64);
        if let Some(img) = GrayImage::from_raw(n, n, p.pixels.to_vec()) {
            t.image("test/image", &img);
        }
        let q = &p.prediction;
        t.with_sigma("test/x_mm", "prediction", q.x_mm, q.var_x_mm2);
        t.with_sigma("test/yaw_deg", "prediction", q.yaw_deg, q.var_yaw_deg2);
        t.scalar("test/x_mm/truth", p.truth.0);
        t.scalar("test/yaw_deg/truth", p.truth.1);
    }
}

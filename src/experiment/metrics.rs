//! A run's `metrics.json`: the `metrics` command's keys, the run's status and step times,
//! the estimators' errors against the truth and the loop diagnostics ([`RunMetrics`]).

use super::job::JobConfig;
use super::lap::LapStats;
use controller::{ServoOutcome, ServoRecord, ServoStatus};
use serde::{Deserialize, Serialize};
use shapes::{wrap_deg, Contour};

/// The contents of a run's `metrics.json`: the `metrics` command's keys (null where a
/// metric cannot be computed: MAE/MSE on non-circles, or fewer than 3 points), the run's
/// status, step count and mean step latency, and the estimators' errors against the truth
/// where the backend knows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunMetrics {
    /// Radial MAE against the ideal circle, mm (circles only).
    pub mae_mm: Option<f64>,
    /// Radial MSE against the ideal circle, mm² (circles only).
    pub mse_mm2: Option<f64>,
    /// Smoothness S100, % (completed laps only: an open path encloses no meaningful area).
    pub s100_percent: Option<f64>,
    /// Mean |distance| of the trajectory to the contour, mm.
    pub mean_contour_distance_mm: Option<f64>,
    /// Largest |distance| of the trajectory to the contour, mm.
    pub max_contour_distance_mm: Option<f64>,
    /// Fraction of the contour's arc length the trajectory passed near.
    pub coverage: Option<f64>,
    /// `completed`, `lost_off_contour`, `lost_no_estimate`, `step_cap`, `failed` or
    /// `interrupted` (the `servo` command stopped by SIGINT/SIGTERM).
    pub status: ServoStatus,
    /// Servo steps taken.
    pub steps: usize,
    /// Mean wall time of a step, ms.
    pub mean_step_ms: f64,
    /// Mean |raw x estimate − true|, mm (sim only).
    pub raw_x_mae_mm: Option<f64>,
    /// Mean |raw yaw estimate − true|, deg (sim only).
    pub raw_yaw_mae_deg: Option<f64>,
    /// Mean |filtered x estimate − true|, mm (filter on, sim only).
    pub filtered_x_mae_mm: Option<f64>,
    /// Mean |filtered yaw estimate − true|, deg (filter on, sim only).
    pub filtered_yaw_mae_deg: Option<f64>,
    /// Why the metrics are missing, or why the run failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// The raw errors' statistics along the lap, how σ flags the bad frames, and the
    /// simulator's press depth and release events (where there is a truth; `lap.rs`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lap: Option<LapStats>,
    /// How `s100_percent` was sampled: `every step` (the trajectory's points as taken).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub s100_sampling: Option<String>,
    /// S100 of the trajectory resampled every 2 mm of its own arc length
    /// (`shapes::metrics::S100_SPACING_MM`; completed laps only), %.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub s100_2mm_percent: Option<f64>,
    /// The rms change of the signed contour distance from one step to the next, mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contour_distance_step_rms_mm: Option<f64>,
    /// Frames taken (steps plus σ-scheduled re-taps).
    #[serde(default)]
    pub frames: u64,
    /// Re-tap frames among them.
    #[serde(default)]
    pub extra_frames: u64,
    /// Steps the σ schedule shortened (and/or whose gains it lowered).
    #[serde(default)]
    pub scheduled_steps: usize,
    /// Length of the commanded path, mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path_length_mm: Option<f64>,
    /// Frames per mm of path (the cost of the accuracy).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames_per_mm: Option<f64>,
    /// Steady filter gain and spectral radius of the linearised loop for the job's gains, Q
    /// and the estimator's typical R, with a warning when unstable or within 10 %.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loop_diagnostics: Option<controller::LoopDiagnostics>,
}

impl RunMetrics {
    /// Metrics of an outcome against its contour. Each metric is computed on its own, so
    /// one that cannot be (S100 of a straight path, MAE of a non-circle) leaves the others.
    pub(crate) fn of(outcome: &ServoOutcome, contour: &dyn Contour) -> Self {
        use shapes::metrics;
        let traj = outcome.trajectory();
        let mut notes: Vec<String> = Vec::new();
        let mut keep = |r: Result<f64, shapes::ShapeError>, what: &str| match r {
            Ok(v) => Some(v),
            Err(e) => {
                let msg = format!("{what}: {e}");
                if !notes.contains(&msg) {
                    notes.push(msg);
                }
                None
            }
        };
        let radial = contour
            .circle()
            .map(|(c, r)| metrics::radial_errors(&traj, c, r));
        let (mae_mm, mse_mm2) = match radial {
            Some(Ok((mae, mse))) => (Some(mae), Some(mse)),
            Some(Err(e)) => {
                keep(Err(e), "mae/mse");
                (None, None)
            }
            None => (None, None),
        };
        let dist = metrics::contour_distances(contour, &traj);
        let (mean_d, max_d) = match dist {
            Ok((a, b)) => (Some(a), Some(b)),
            Err(e) => {
                keep(Err(e), "contour distance");
                (None, None)
            }
        };
        // S100 compares the path's area with the contour's: it means something only for a
        // path that went once around.
        let closed = outcome.status == ServoStatus::Completed;
        let s100 = if closed {
            keep(metrics::s100_percent(contour, &traj), "s100")
        } else {
            None
        };
        let s100_2mm = if closed {
            keep(
                metrics::s100_resampled_percent(contour, &traj, metrics::S100_SPACING_MM),
                "s100_2mm",
            )
        } else {
            None
        };
        let step_rms = keep(
            metrics::contour_distance_step_rms(contour, &traj),
            "contour distance step rms",
        );
        let cov = keep(
            metrics::coverage(contour, &traj, metrics::COVERAGE_RADIUS_MM),
            "coverage",
        );
        if !closed {
            notes.push(format!(
                "s100: only for a completed lap (this run: {})",
                outcome.status
            ));
        }
        let note = (!notes.is_empty()).then(|| notes.join("; "));
        let m = MetricValues {
            mae_mm,
            mse_mm2,
            s100_percent: s100,
            mean_contour_distance_mm: mean_d,
            max_contour_distance_mm: max_d,
            coverage: cov,
        };
        let err_mean = |f: &dyn Fn(&ServoRecord) -> Option<f64>| {
            let v: Vec<f64> = outcome.records.iter().filter_map(f).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        Self {
            mae_mm: m.mae_mm,
            mse_mm2: m.mse_mm2,
            s100_percent: m.s100_percent,
            mean_contour_distance_mm: m.mean_contour_distance_mm,
            max_contour_distance_mm: m.max_contour_distance_mm,
            coverage: m.coverage,
            status: outcome.status,
            steps: outcome.records.len(),
            mean_step_ms: outcome.mean_step_ms(),
            raw_x_mae_mm: err_mean(&|r| Some((r.raw?.x_mm - r.true_edge?.x_mm).abs())),
            raw_yaw_mae_deg: err_mean(&|r| {
                Some(wrap_deg(r.raw?.yaw_deg - r.true_edge?.yaw_deg).abs())
            }),
            filtered_x_mae_mm: err_mean(&|r| Some((r.filtered?.x_mm - r.true_edge?.x_mm).abs())),
            filtered_yaw_mae_deg: err_mean(&|r| {
                Some(wrap_deg(r.filtered?.yaw_deg - r.true_edge?.yaw_deg).abs())
            }),
            note: outcome.error.as_ref().map(|e| e.to_string()).or(note),
            lap: None,
            s100_sampling: s100.map(|_| "every step".to_string()),
            s100_2mm_percent: s100_2mm,
            contour_distance_step_rms_mm: step_rms,
            frames: outcome.frames(),
            extra_frames: outcome.frames() - outcome.records.len() as u64,
            scheduled_steps: outcome.records.iter().filter(|r| r.scheduled).count(),
            path_length_mm: (traj.len() >= 2).then(|| metrics::path_length(&traj)),
            frames_per_mm: (traj.len() >= 2)
                .then(|| metrics::path_length(&traj))
                .filter(|l| *l > 0.0)
                .map(|l| outcome.frames() as f64 / l),
            loop_diagnostics: None,
        }
    }

    /// The loop diagnostics of `job` with its typical R ([`super::diagnostics::typical_r`]),
    /// or, where none is known, the mean variance the estimator reported over `outcome`.
    pub(crate) fn with_loop_diagnostics(mut self, job: &JobConfig, outcome: &ServoOutcome) -> Self {
        let typical = super::diagnostics::typical_r(job)
            .map(|r| (r.x_mm2, r.yaw_deg2, r.source))
            .or_else(|| {
                let raws: Vec<_> = outcome
                    .records
                    .iter()
                    .filter_map(|r| r.raw)
                    .filter(|m| m.var_x_mm2.is_finite() && m.var_yaw_deg2.is_finite())
                    .collect();
                let n = raws.len() as f64;
                (n > 0.0).then(|| {
                    (
                        raws.iter().map(|m| m.var_x_mm2).sum::<f64>() / n,
                        raws.iter().map(|m| m.var_yaw_deg2).sum::<f64>() / n,
                        "lap",
                    )
                })
            });
        self.loop_diagnostics = typical
            .map(|(rx, ry, src)| controller::LoopDiagnostics::of(&job.servo_config(), rx, ry, src));
        self
    }
}

struct MetricValues {
    mae_mm: Option<f64>,
    mse_mm2: Option<f64>,
    s100_percent: Option<f64>,
    mean_contour_distance_mm: Option<f64>,
    max_contour_distance_mm: Option<f64>,
    coverage: Option<f64>,
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    /// A completed outcome through `poses` (a step a pose, no estimates).
    pub(in crate::experiment) fn outcome(poses: &[shapes::Pose2]) -> ServoOutcome {
        ServoOutcome {
            records: poses
                .iter()
                .enumerate()
                .map(|(step, &pose)| ServoRecord {
                    step,
                    pose,
                    true_edge: None,
                    raw: None,
                    filtered: None,
                    frames: 1,
                    scheduled: false,
                    progress_mm: 0.0,
                    step_ms: 2.0,
                })
                .collect(),
            status: ServoStatus::LostOffContour,
            error: None,
            perimeter_mm: 1.0,
        }
    }

    #[test]
    fn metrics_that_cannot_be_computed_leave_the_others() {
        let disk = shapes::Disk::default();
        // A straight path: no area, so no S100; the distances still exist.
        let line: Vec<shapes::Pose2> = (0..5)
            .map(|i| shapes::Pose2::new(50.0, i as f64, 0.0))
            .collect();
        let m = RunMetrics::of(&outcome(&line), &disk);
        assert!(m.s100_percent.is_none());
        assert!(m.note.as_deref().is_some_and(|n| n.contains("s100")));
        assert!(m.mae_mm.is_some() && m.mean_contour_distance_mm.is_some());
        assert_eq!(m.steps, 5);
        assert_eq!(m.mean_step_ms, 2.0);
        assert!(m.raw_x_mae_mm.is_none());
        // Too few points: every trajectory metric is missing, with a note.
        let m = RunMetrics::of(&outcome(&line[..1]), &disk);
        assert!(m.mae_mm.is_none() && m.coverage.is_none() && m.note.is_some());
        // A completed straight path: S100 is tried and fails on the zero area.
        let mut done = outcome(&line);
        done.status = ServoStatus::Completed;
        let m = RunMetrics::of(&done, &disk);
        assert!(m.s100_percent.is_none());
        assert!(m.note.as_deref().is_some_and(|n| n.contains("s100")));
    }

    #[test]
    fn s100_is_reported_only_for_a_completed_lap() {
        let disk = shapes::Disk::default();
        let (c, r) = disk.circle().unwrap();
        let ring: Vec<shapes::Pose2> = (0..200)
            .map(|i| {
                let a = i as f64 / 200.0 * std::f64::consts::TAU;
                shapes::Pose2::new(c.x + r * a.cos(), c.y + r * a.sin(), 0.0)
            })
            .collect();
        // The same points: a lap that was lost (here, interrupted) gets no S100 ...
        let mut run = outcome(&ring);
        run.status = ServoStatus::Interrupted;
        let m = RunMetrics::of(&run, &disk);
        assert!(m.s100_percent.is_none());
        assert!(
            m.note
                .as_deref()
                .is_some_and(|n| n.contains("only for a completed lap (this run: interrupted)")),
            "{:?}",
            m.note
        );
        assert!(m.mae_mm.is_some());
        // ... a completed one does.
        run.status = ServoStatus::Completed;
        let m = RunMetrics::of(&run, &disk);
        assert!(
            m.s100_percent.is_some_and(|s| (s - 100.0).abs() < 1.0),
            "{m:?}"
        );
    }
}

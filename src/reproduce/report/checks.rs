//! The fidelity checks as data: each compares one of the paper's qualitative results with
//! this run's numbers ([`Check`]: what it asks, its threshold, what was measured, whether it
//! holds), decided here from named thresholds, and only rendered by the markdown
//! (`docs/fidelity.md` lists them).

use super::paper;
use super::{LapErrors, OpenLoopSlide, ServoRun, SigmaProfile, Summary};
use crate::evaluate::BiasBin;
use estimator::TrainingSummary;

/// |mean signed error| bound, x (mm).
pub(crate) const BIAS_MEAN_X_MM: f64 = 0.03;
/// |mean signed error| bound, yaw (deg).
pub(crate) const BIAS_MEAN_YAW_DEG: f64 = 0.3;
/// Every bin of the true x: |mean signed error| bound (mm).
pub(crate) const BIAS_BIN_X_MM: f64 = 0.10;
/// The inner bins of the true yaw (the outermost two left out): bound (deg).
pub(crate) const BIAS_BIN_YAW_DEG: f64 = 0.75;
/// The disk lap without a filter: |mean true x| bound (mm).
pub(crate) const LAP_CENTRE_MM: f64 = 0.05;
/// Training converged unless the best epoch is in the last this-many percent of the run...
pub(crate) const LATE_EPOCHS_PERCENT: usize = 10;
/// ... and the last learning rate is above the first over this factor.
pub(crate) const LR_DECAY: f64 = 20.0;
/// The Kalman filter's offline MAE cut that counts as "about in half" (%).
pub(crate) const KALMAN_CUT_PERCENT: f64 = 40.0;
/// Lag-1 autocorrelation of the raw error along the open-loop slide, each parameter.
pub(crate) const SLIDE_LAG1: f64 = 0.5;
/// σ predicts the error: least Spearman ρ(|err|, σ).
pub(crate) const SIGMA_RHO: f64 = 0.25;
/// ... least MAE ratio of the top over the bottom σ decile.
pub(crate) const SIGMA_DECILE_RATIO: f64 = 2.0;
/// ... least NLL margin below one constant σ (nats).
pub(crate) const SIGMA_NLL_MARGIN: f64 = 0.05;
/// ... the 1σ coverage band.
pub(crate) const COVERAGE_1SIGMA: (f64, f64) = (0.63, 0.73);
/// ... the 2σ coverage band.
pub(crate) const COVERAGE_2SIGMA: (f64, f64) = (0.92, 0.97);

/// The open-loop slide on `lab`: least kurtosis of the raw error, in at least one parameter.
pub(crate) const SLIDE_KURTOSIS: f64 = 4.0;
/// The `lab` disk lap without a filter: AUROC of σ for its 10 % largest |errors|, each
/// parameter.
pub(crate) const LAP_SIGMA_AUROC: f64 = 0.7;
/// The band `lab` was calibrated to (the paper's real disk lap without a filter): MAE, mm.
pub(crate) const LAB_LAP_MAE_MM: (f64, f64) =
    (0.75 * paper::DISK_MAE_MM.0, 1.25 * paper::DISK_MAE_MM.0);
/// ... and S100, %.
pub(crate) const LAB_LAP_S100: (f64, f64) = (paper::DISK_S100.0 - 3.0, paper::DISK_S100.0 + 3.0);

/// One fidelity check.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Check {
    /// What it checks, as the report's line words it (its threshold spelled in).
    pub name: String,
    /// For a check reported in parts on one line (x, then yaw): this part's label.
    pub part: Option<&'static str>,
    /// The bound it is decided on, from the named constants above.
    pub threshold: String,
    /// The values it was decided on, as the report prints them (empty: nothing to add).
    pub measured: String,
    /// Whether this run reproduces the result.
    pub pass: bool,
}

/// Every check that applies to this run, in the report's order.
pub(crate) fn checks(s: &Summary) -> Vec<Check> {
    let o = &s.offline;
    let mut all = vec![raw_mae(o.mae_x_mm, o.mae_yaw_deg)];
    all.push(no_bias(
        o.mean_error_x_mm,
        o.mean_error_yaw_deg,
        &o.bias_bins_x,
        &o.bias_bins_yaw,
    ));
    let lab = s.scenario.as_deref() == Some("lab");
    // On `lab` the surface's tilt moves where the lap centres (the press depth swings by
    // ±1.75 mm around the disk), so the centring check is the flat object's.
    if let (Some(l), false) = (&s.disk_lap, lab) {
        all.push(lap_centres(l));
    }
    if let Some(t) = &s.training {
        all.push(converged(t, s.best_epoch));
    }
    all.extend(sigma_at_ends(&s.sigma));
    all.push(kalman_halves("x", o.mae_x_mm, o.mae_x_mm_filtered));
    all.push(kalman_halves("yaw", o.mae_yaw_deg, o.mae_yaw_deg_filtered));
    let disk = |filter: &str| {
        s.servo
            .iter()
            .find(|r| r.shape == "disk" && r.filter == filter)
    };
    if let (Some(raw), Some(filt)) = (disk("none"), disk("kalman")) {
        if let (Some(m0), Some(m1)) = (raw.metrics.mae_mm, filt.metrics.mae_mm) {
            all.push(disk_more_accurate(m0, m1));
        }
        if let (Some(a), Some(b)) = (raw.metrics.s100_percent, filt.metrics.s100_percent) {
            all.push(disk_smoother(a, b));
        }
    }
    if let Some(o) = &s.open_loop {
        all.push(slide_persists(o));
        if let (true, Some(l)) = (lab, &o.lap) {
            all.push(slide_heavy_tailed(l));
        }
    }
    if lab {
        if let Some(raw) = disk("none") {
            if let (Some(m), Some(s100)) = (raw.metrics.mae_mm, raw.metrics.s100_percent) {
                all.push(lab_lap_in_band(m, s100));
            }
            if let Some(l) = &raw.metrics.lap {
                all.extend(sigma_flags_lap(l));
            }
        }
    }
    all.push(laps_complete(&s.servo));
    for (name, unit, q) in [
        (
            "x",
            "mm",
            SigmaQuality {
                rho: o.spearman_x,
                decile_ratio: o.sigma_decile_ratio_x,
                nll: o.nll_recalibrated_x,
                nll_constant: o.nll_constant_sigma_x,
                coverage_1sigma: o.coverage_1sigma_recalibrated_x,
                coverage_2sigma: o.coverage_2sigma_recalibrated_x,
            },
        ),
        (
            "yaw",
            "deg",
            SigmaQuality {
                rho: o.spearman_yaw,
                decile_ratio: o.sigma_decile_ratio_yaw,
                nll: o.nll_recalibrated_yaw,
                nll_constant: o.nll_constant_sigma_yaw,
                coverage_1sigma: o.coverage_1sigma_recalibrated_yaw,
                coverage_2sigma: o.coverage_2sigma_recalibrated_yaw,
            },
        ),
    ] {
        all.push(sigma_predicts(name, unit, &o.method, &q));
    }
    let mae = |filter: &str| disk(filter).and_then(|r| r.metrics.mae_mm);
    if let (Some(k), Some(c)) = (mae("kalman"), mae("kalman-constant-r")) {
        all.push(per_step_r(k, c));
    }
    all
}

/// Raw errors at or below the paper's probabilistic network's.
pub(crate) fn raw_mae(x: f64, yaw: f64) -> Check {
    Check {
        name: format!(
            "Raw errors at or below the paper's (x {} mm, yaw {}°; its deterministic network {} mm / {}°)",
            paper::MAE_X_MM,
            paper::MAE_YAW_DEG,
            paper::MAE_X_MM_DETERMINISTIC,
            paper::MAE_YAW_DEG_DETERMINISTIC,
        ),
        part: None,
        threshold: format!("x ≤ {} mm, yaw ≤ {}°", paper::MAE_X_MM, paper::MAE_YAW_DEG),
        measured: format!("x {x:.3} mm, yaw {yaw:.2}°"),
        pass: x <= paper::MAE_X_MM && yaw <= paper::MAE_YAW_DEG,
    }
}

/// No systematic bias: the mean signed error, every bin of the true x and the inner bins
/// of the true yaw within their bounds (an empty bin passes).
pub(crate) fn no_bias(mx: f64, my: f64, bins_x: &[BiasBin], bins_yaw: &[BiasBin]) -> Check {
    let within = |bins: &[BiasBin], lim: f64| bins.iter().all(|b| b.n == 0 || b.mean.abs() <= lim);
    let inner = if bins_yaw.len() > 2 {
        &bins_yaw[1..bins_yaw.len() - 1]
    } else {
        bins_yaw
    };
    let list = |bins: &[BiasBin], d: usize| {
        bins.iter()
            .map(|b| format!("{:+.d$}", b.mean))
            .collect::<Vec<_>>()
            .join(", ")
    };
    Check {
        name: format!(
            "No systematic bias (|mean signed error| ≤ {BIAS_MEAN_X_MM} mm and ≤ {BIAS_MEAN_YAW_DEG}°; every bin of the true x within ± {BIAS_BIN_X_MM:.2} mm; the inner bins of the true yaw within ± {BIAS_BIN_YAW_DEG}°)"
        ),
        part: None,
        threshold: format!(
            "|mean| ≤ {BIAS_MEAN_X_MM} mm, ≤ {BIAS_MEAN_YAW_DEG}°; x bins ± {BIAS_BIN_X_MM:.2} mm; inner yaw bins ± {BIAS_BIN_YAW_DEG}°"
        ),
        measured: format!(
            "mean x {mx:+.3} mm, yaw {my:+.2}°; x bins {}; yaw bins {}",
            list(bins_x, 3),
            list(bins_yaw, 2)
        ),
        pass: mx.abs() <= BIAS_MEAN_X_MM
            && my.abs() <= BIAS_MEAN_YAW_DEG
            && within(bins_x, BIAS_BIN_X_MM)
            && within(inner, BIAS_BIN_YAW_DEG),
    }
}

/// The disk lap without a filter centres on the edge.
pub(crate) fn lap_centres(l: &LapErrors) -> Check {
    Check {
        name: format!(
            "The disk lap without a filter centres on the edge (|mean true x| ≤ {LAP_CENTRE_MM} mm)"
        ),
        part: None,
        threshold: format!("|mean true x| ≤ {LAP_CENTRE_MM} mm"),
        measured: format!("{:+.3} mm", l.mean_true_x_mm),
        pass: l.mean_true_x_mm.abs() <= LAP_CENTRE_MM,
    }
}

/// Training converged: the best validation loss not in the last epochs of the run, or the
/// learning rate decayed far enough.
pub(crate) fn converged(t: &TrainingSummary, best_epoch: usize) -> Check {
    let late = t.epochs_run > 0 && best_epoch * 100 > t.epochs_run * (100 - LATE_EPOCHS_PERCENT);
    let decayed = t.last_lr <= t.first_lr.max(t.lr) / LR_DECAY;
    Check {
        name: format!(
            "Training converged (the best validation loss not in the last {LATE_EPOCHS_PERCENT} % of the epochs run, or the last learning rate ≤ 1/{LR_DECAY} of the first)"
        ),
        part: None,
        threshold: format!(
            "best epoch not in the last {LATE_EPOCHS_PERCENT} %, or last lr ≤ first / {LR_DECAY}"
        ),
        measured: format!(
            "best epoch {} of {} run, cap {}{}; lr {:.1e} → {:.1e}",
            best_epoch,
            t.epochs_run,
            t.epochs,
            if t.stopped_early {
                ", stopped early"
            } else {
                ""
            },
            t.lr,
            t.last_lr
        ),
        pass: !late || decayed,
    }
}

/// Larger σ at the ends of the label ranges than in the middle, x and yaw (two parts).
pub(crate) fn sigma_at_ends(sg: &SigmaProfile) -> [Check; 2] {
    let name = "Larger σ at the ends of the ranges than in the middle";
    [
        Check {
            name: name.into(),
            part: Some("x"),
            threshold: "σ at the ends > σ in the middle".into(),
            measured: format!("{:.3} → {:.3} mm", sg.x_centre_mm, sg.x_ends_mm),
            pass: sg.x_ends_mm > sg.x_centre_mm,
        },
        Check {
            name: name.into(),
            part: Some("yaw"),
            threshold: "σ at the ends > σ in the middle".into(),
            measured: format!("{:.2} → {:.2}°", sg.yaw_centre_deg, sg.yaw_ends_deg),
            pass: sg.yaw_ends_deg > sg.yaw_centre_deg,
        },
    ]
}

/// The Kalman filter cuts the offline MAE of parameter `name` ("x" or "yaw") about in half.
pub(crate) fn kalman_halves(name: &str, raw: f64, filtered: f64) -> Check {
    let cut = 100.0 * (1.0 - filtered / raw);
    let paper_cut = if name == "x" {
        100.0 * (1.0 - paper::MAE_X_MM_FILTERED / paper::MAE_X_MM)
    } else {
        100.0 * (1.0 - paper::MAE_YAW_DEG_FILTERED / paper::MAE_YAW_DEG)
    };
    Check {
        name: format!("Kalman filter cuts offline MAE about in half ({name})"),
        part: None,
        threshold: format!("≥ {KALMAN_CUT_PERCENT} % lower"),
        measured: format!("{cut:.0} % lower; paper {paper_cut:.0} %"),
        pass: cut >= KALMAN_CUT_PERCENT,
    }
}

/// Disk: the filtered lap's MAE below the unfiltered one's.
pub(crate) fn disk_more_accurate(m0: f64, m1: f64) -> Check {
    let (p0, p1) = paper::DISK_MAE_MM;
    Check {
        name: "Disk: filtered trajectory more accurate".into(),
        part: None,
        threshold: "filtered MAE < unfiltered MAE".into(),
        measured: format!("MAE {m0:.3} → {m1:.3} mm; paper {p0} → {p1}"),
        pass: m1 < m0,
    }
}

/// Disk: the filtered lap's S100 above the unfiltered one's.
pub(crate) fn disk_smoother(a: f64, b: f64) -> Check {
    let (p0, p1) = paper::DISK_S100;
    Check {
        name: "Disk: filtered trajectory smoother".into(),
        part: None,
        threshold: "filtered S100 > unfiltered S100".into(),
        measured: format!("S100 {a:.1} → {b:.1} %; paper {p0} → {p1} %"),
        pass: b > a,
    }
}

/// Errors along the open-loop slide persist from step to step.
pub(crate) fn slide_persists(o: &OpenLoopSlide) -> Check {
    Check {
        name: format!(
            "Errors along a slide persist from one 0.5 mm step to the next, as a real sensor's do \
             (lag-1 autocorrelation of the raw error ≥ {SLIDE_LAG1} in an open-loop slide, {} at x = {} mm, \
             yaw = {}°)",
            o.shape, o.x_mm, o.yaw_deg,
        ),
        part: None,
        threshold: format!("lag-1 ≥ {SLIDE_LAG1}, x and yaw"),
        measured: format!("x {:.2}, yaw {:.2}", o.lag1_x, o.lag1_yaw),
        pass: o.lag1_x >= SLIDE_LAG1 && o.lag1_yaw >= SLIDE_LAG1,
    }
}

/// On `lab`, the open-loop slide's errors are not Gaussian: kurtosis ≥ 4 in at least one
/// parameter; the measured part gives the share of the 10 % largest errors at a release
/// event beside the share of all frames at one (chance).
pub(crate) fn slide_heavy_tailed(l: &crate::experiment::LapStats) -> Check {
    let k = |e: &crate::experiment::ErrorStats| e.kurtosis.unwrap_or(f64::NAN);
    let (kx, ky) = (k(&l.x), k(&l.yaw));
    let pct = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{:.0} %", 100.0 * v));
    Check {
        name: format!(
            "On `lab` the errors along the open-loop slide have heavy tails, as stick-slip and \
             the uneven surface should give (kurtosis ≥ {SLIDE_KURTOSIS} in x or yaw)"
        ),
        part: None,
        threshold: format!("kurtosis ≥ {SLIDE_KURTOSIS}, x or yaw"),
        measured: format!(
            "kurtosis x {kx:.2}, yaw {ky:.2}; largest errors at a release event x {}, yaw {}, all frames {}",
            pct(l.x.spikes_at_release),
            pct(l.yaw.spikes_at_release),
            pct(l.frames_at_release),
        ),
        pass: kx >= SLIDE_KURTOSIS || ky >= SLIDE_KURTOSIS,
    }
}

/// The `lab` disk lap without a filter lies in the band the scenario was calibrated to.
pub(crate) fn lab_lap_in_band(mae: f64, s100: f64) -> Check {
    let (m0, m1) = LAB_LAP_MAE_MM;
    let (s0, s1) = LAB_LAP_S100;
    Check {
        name: format!(
            "The `lab` disk lap without a filter lies in the band `lab` was calibrated to (the \
             paper's real lap: MAE {} mm ± 25 %, S100 {} ± 3 %; this model, one seed)",
            paper::DISK_MAE_MM.0,
            paper::DISK_S100.0,
        ),
        part: None,
        threshold: format!("MAE {m0:.2}–{m1:.2} mm, S100 {s0}–{s1} %"),
        measured: format!("MAE {mae:.3} mm, S100 {s100:.1} %"),
        pass: (m0..=m1).contains(&mae) && (s0..=s1).contains(&s100),
    }
}

/// Along the `lab` disk lap without a filter, σ flags the largest errors: AUROC of σ for
/// the 10 % largest |errors| ≥ 0.7, x and yaw.
pub(crate) fn sigma_flags_lap(l: &crate::experiment::LapStats) -> [Check; 2] {
    let part = |label: &'static str, e: &crate::experiment::ErrorStats| {
        let a = e.auroc_sigma.unwrap_or(f64::NAN);
        Check {
            name: format!(
                "Along the `lab` disk lap without a filter σ flags the bad frames (AUROC of σ for \
                 the 10 % largest |errors| ≥ {LAP_SIGMA_AUROC})"
            ),
            part: Some(label),
            threshold: format!("AUROC ≥ {LAP_SIGMA_AUROC}"),
            measured: format!("AUROC {a:.2}"),
            pass: a >= LAP_SIGMA_AUROC,
        }
    };
    [part("x", &l.x), part("yaw", &l.yaw)]
}

/// Every servo lap completes; the measured part lists those that did not.
pub(crate) fn laps_complete(servo: &[ServoRun]) -> Check {
    let unfinished: Vec<String> = servo
        .iter()
        .filter(|r| r.metrics.status != controller::ServoStatus::Completed)
        .map(|r| format!("{} / {}: {}", r.shape, r.filter, r.metrics.status))
        .collect();
    Check {
        name: "Every lap completes (all shapes, every filter)".into(),
        part: None,
        threshold: "status completed, every run".into(),
        measured: unfinished.join("; "),
        pass: unfinished.is_empty(),
    }
}

/// The uncertainty quality of one parameter on the test split (ρ and the decile ratio do
/// not depend on a variance scale; NLL and coverage as deployed, recalibrated).
#[derive(Debug, Clone, Copy)]
pub(crate) struct SigmaQuality {
    pub rho: f64,
    pub decile_ratio: f64,
    pub nll: f64,
    pub nll_constant: f64,
    pub coverage_1sigma: f64,
    pub coverage_2sigma: f64,
}

/// σ predicts the error of parameter `name` (in `unit`) for the servo's `method`.
pub(crate) fn sigma_predicts(name: &str, unit: &str, method: &str, q: &SigmaQuality) -> Check {
    let (c1, c2) = (q.coverage_1sigma, q.coverage_2sigma);
    let pass = q.rho >= SIGMA_RHO
        && q.decile_ratio >= SIGMA_DECILE_RATIO
        && q.nll <= q.nll_constant - SIGMA_NLL_MARGIN
        && (COVERAGE_1SIGMA.0..=COVERAGE_1SIGMA.1).contains(&c1)
        && (COVERAGE_2SIGMA.0..=COVERAGE_2SIGMA.1).contains(&c2);
    let threshold = format!(
        "ρ ≥ {SIGMA_RHO}, top/bottom σ-decile MAE ≥ {SIGMA_DECILE_RATIO}, \
         NLL ≥ {SIGMA_NLL_MARGIN} nats below one constant σ, coverage 1σ in [{}, {}] and 2σ in \
         [{}, {}]",
        COVERAGE_1SIGMA.0, COVERAGE_1SIGMA.1, COVERAGE_2SIGMA.0, COVERAGE_2SIGMA.1
    );
    Check {
        name: format!("σ predicts the error ({name}, `{method}` recalibrated; {threshold})"),
        part: None,
        measured: format!(
            "ρ {:.3}, ratio {:.2}, NLL {:.3} vs {:.3} ({unit}), coverage {c1:.3} / {c2:.3}",
            q.rho, q.decile_ratio, q.nll, q.nll_constant
        ),
        threshold,
        pass,
    }
}

/// Disk: the per-step R (the network's variance) no worse than a constant R.
pub(crate) fn per_step_r(k: f64, c: f64) -> Check {
    Check {
        name: "Disk: per-step R no worse than a constant R".into(),
        part: None,
        threshold: "MAE with per-step R ≤ MAE with constant R".into(),
        measured: format!("MAE {k:.3} vs {c:.3} mm"),
        pass: k <= c,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bin(mean: f64, n: usize) -> BiasBin {
        BiasBin {
            lo: 0.0,
            hi: 1.0,
            n,
            mean,
            se: 0.01,
        }
    }

    #[test]
    fn raw_mae_passes_at_the_papers_figures_and_fails_above() {
        assert!(raw_mae(paper::MAE_X_MM, paper::MAE_YAW_DEG).pass);
        assert!(!raw_mae(paper::MAE_X_MM + 1e-9, 1.0).pass);
        assert!(!raw_mae(0.1, paper::MAE_YAW_DEG + 0.01).pass);
        assert_eq!(raw_mae(0.1064, 1.789).measured, "x 0.106 mm, yaw 1.79°");
    }

    /// The mean, each x bin and the inner yaw bins are bounded; the outer yaw bins and
    /// empty bins are not.
    #[test]
    fn no_bias_bounds_the_mean_and_the_bins() {
        let xs = [bin(0.05, 9), bin(-0.09, 9)];
        let yaws = [bin(5.0, 9), bin(0.7, 9), bin(-0.7, 9), bin(-5.0, 9)];
        assert!(no_bias(0.02, -0.2, &xs, &yaws).pass);
        assert!(!no_bias(0.031, 0.0, &xs, &yaws).pass);
        assert!(!no_bias(0.0, 0.31, &xs, &yaws).pass);
        assert!(!no_bias(0.0, 0.0, &[bin(0.11, 9)], &yaws).pass);
        assert!(
            no_bias(0.0, 0.0, &[bin(0.5, 0)], &yaws).pass,
            "an empty bin"
        );
        let inner_bad = [bin(0.0, 9), bin(0.8, 9), bin(0.0, 9)];
        assert!(!no_bias(0.0, 0.0, &xs, &inner_bad).pass);
        let c = no_bias(0.0, 0.0, &xs, &yaws);
        assert!(
            c.measured.contains("x bins +0.050, -0.090"),
            "{}",
            c.measured
        );
    }

    #[test]
    fn lap_centres_within_the_bound() {
        let lap = |x: f64| LapErrors {
            shape: "disk".into(),
            filter: "none".into(),
            steps: 10,
            kurtosis_x: 3.0,
            kurtosis_yaw: 3.0,
            sigma_cv_x: 0.1,
            sigma_cv_yaw: 0.1,
            mean_true_x_mm: x,
        };
        assert!(lap_centres(&lap(-0.05)).pass);
        assert!(!lap_centres(&lap(0.051)).pass);
        assert_eq!(lap_centres(&lap(0.014)).measured, "+0.014 mm");
        assert_eq!(lap_centres(&lap(0.0)).threshold, "|mean true x| ≤ 0.05 mm");
    }

    /// Converged: a best epoch late in the run fails unless the learning rate decayed.
    #[test]
    fn converged_by_the_best_epoch_or_the_decay() {
        let t: TrainingSummary = serde_json::from_value(serde_json::json!({
            "lr": 1e-3, "lr_schedule": "cosine", "warmup_epochs": 1, "epochs": 40,
            "epochs_run": 40, "patience": 8, "min_improvement": 0.002, "stopped_early": false,
            "first_lr": 1e-3, "last_lr": 1e-3, "variance_fit": "calibration"
        }))
        .expect("a training summary");
        assert!(
            converged(&t, 36).pass,
            "best epoch 36 of 40: not in the last 10 %"
        );
        assert!(!converged(&t, 37).pass, "best epoch 37 of 40, no decay");
        let decayed = TrainingSummary {
            last_lr: 1e-3 / LR_DECAY,
            ..t.clone()
        };
        assert!(converged(&decayed, 40).pass);
    }

    #[test]
    fn sigma_at_ends_is_two_parts() {
        let c = sigma_at_ends(&SigmaProfile {
            x_centre_mm: 0.3,
            x_ends_mm: 0.2,
            yaw_centre_deg: 1.0,
            yaw_ends_deg: 2.5,
        });
        assert_eq!((c[0].part, c[0].pass), (Some("x"), false));
        assert_eq!((c[1].part, c[1].pass), (Some("yaw"), true));
    }

    #[test]
    fn kalman_halves_needs_a_forty_percent_cut() {
        assert!(kalman_halves("x", 1.0, 0.6).pass);
        assert!(!kalman_halves("x", 1.0, 0.61).pass);
        assert_eq!(
            kalman_halves("yaw", 1.0, 0.5).measured,
            "50 % lower; paper 56 %"
        );
    }

    #[test]
    fn disk_filter_checks_compare_the_two_laps() {
        assert!(disk_more_accurate(0.24, 0.14).pass);
        assert!(!disk_more_accurate(0.14, 0.14).pass);
        assert!(disk_smoother(93.0, 98.0).pass);
        assert!(!disk_smoother(98.0, 93.0).pass);
        assert!(per_step_r(0.036, 0.036).pass);
        assert!(!per_step_r(0.037, 0.036).pass);
    }

    #[test]
    fn slide_persists_needs_both_parameters() {
        let slide = |x: f64, y: f64| OpenLoopSlide {
            shape: "disk".into(),
            x_mm: 1.0,
            yaw_deg: 10.0,
            steps: 100,
            lag1_x: x,
            lag1_yaw: y,
            mean_error_x_mm: 0.0,
            sd_error_x_mm: 0.1,
            mean_error_yaw_deg: 0.0,
            sd_error_yaw_deg: 1.0,
            lap: None,
            dir: String::new(),
        };
        assert!(slide_persists(&slide(0.5, 0.9)).pass);
        assert!(!slide_persists(&slide(0.9, 0.49)).pass);
    }

    #[test]
    fn sigma_predicts_needs_every_measure() {
        let good = SigmaQuality {
            rho: 0.3,
            decile_ratio: 2.5,
            nll: 1.0,
            nll_constant: 1.05,
            coverage_1sigma: 0.68,
            coverage_2sigma: 0.95,
        };
        assert!(sigma_predicts("x", "mm", "hetero", &good).pass);
        for bad in [
            SigmaQuality { rho: 0.24, ..good },
            SigmaQuality {
                decile_ratio: 1.9,
                ..good
            },
            SigmaQuality {
                nll_constant: 1.04,
                ..good
            },
            SigmaQuality {
                coverage_1sigma: 0.74,
                ..good
            },
            SigmaQuality {
                coverage_2sigma: 0.91,
                ..good
            },
        ] {
            assert!(!sigma_predicts("x", "mm", "hetero", &bad).pass, "{bad:?}");
        }
    }

    fn lap_stats(kx: f64, ky: f64, ax: f64, ay: f64) -> crate::experiment::LapStats {
        let e = |k: f64, a: f64| crate::experiment::ErrorStats {
            mean: 0.0,
            sd: 0.1,
            skew: Some(0.0),
            kurtosis: Some(k),
            lag1: Some(0.5),
            auroc_sigma: Some(a),
            spearman_sigma: Some(0.1),
            spikes_at_release: Some(0.4),
        };
        crate::experiment::LapStats {
            frames: 600,
            x: e(kx, ax),
            yaw: e(ky, ay),
            release_events: Some(100),
            frames_at_release: Some(0.3),
            depth_mean_mm: Some(3.0),
            depth_sd_mm: Some(1.0),
            depth_min_mm: Some(1.0),
            depth_max_mm: Some(5.0),
        }
    }

    #[test]
    fn slide_heavy_tailed_needs_one_parameter_past_four() {
        assert!(slide_heavy_tailed(&lap_stats(4.0, 2.0, 0.5, 0.5)).pass);
        assert!(slide_heavy_tailed(&lap_stats(2.0, 4.5, 0.5, 0.5)).pass);
        let c = slide_heavy_tailed(&lap_stats(3.9, 3.0, 0.5, 0.5));
        assert!(!c.pass);
        assert!(
            c.measured.contains("kurtosis x 3.90, yaw 3.00"),
            "{}",
            c.measured
        );
        assert!(c.measured.contains("all frames 30 %"), "{}", c.measured);
    }

    #[test]
    fn lab_lap_in_band_is_the_papers_lap_within_its_tolerances() {
        assert!(lab_lap_in_band(0.24, 93.0).pass);
        assert!(lab_lap_in_band(0.18, 90.0).pass);
        assert!(lab_lap_in_band(0.30, 96.0).pass);
        assert!(!lab_lap_in_band(0.179, 93.0).pass);
        assert!(!lab_lap_in_band(0.24, 96.1).pass);
        assert_eq!(
            lab_lap_in_band(0.2, 94.0).threshold,
            "MAE 0.18–0.30 mm, S100 90–96 %"
        );
    }

    #[test]
    fn sigma_flags_lap_is_two_parts_at_seven_tenths() {
        let [x, yaw] = sigma_flags_lap(&lap_stats(3.0, 3.0, 0.7, 0.69));
        assert!(x.pass && !yaw.pass);
        assert_eq!((x.part, yaw.part), (Some("x"), Some("yaw")));
        assert_eq!(yaw.measured, "AUROC 0.69");
    }
}

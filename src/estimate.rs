//! Pose estimators behind [`controller::PoseEstimator`]: the network ([`NetEstimator`], ADF
//! and MC dropout) and an oracle ([`OracleEstimator`]: the true edge pose plus seeded Gaussian
//! noise of known variance) for tests and for separating controller from estimator effects.

use controller::{EstimateError, Measurement, PoseEstimator};
use estimator::{McConfig, Model, UncertainPredictor};
use image::GrayImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use shapes::EdgePose;
use std::sync::{Arc, Mutex};

/// The network as a pose estimator: each image goes through the uncertainty-aware predictor
/// (ADF + MC dropout), whose mean and total variance become the measurement.
#[derive(Debug)]
pub struct NetEstimator {
    predictor: UncertainPredictor,
}

impl NetEstimator {
    /// Wrap an existing predictor.
    pub fn new(predictor: UncertainPredictor) -> Self {
        Self { predictor }
    }

    /// A predictor on `model` with `mc`, dropout masks seeded by `seed`. With `mc = None` it
    /// runs the model's tuned settings and reports the *recalibrated* variance (the
    /// per-parameter scales fitted on validation, `var_scale` in `mc.json`; [1, 1] for a
    /// model without them): the measurement variance a Kalman filter needs. An explicit `mc`
    /// is used as given, unscaled.
    pub fn from_model(model: &Model, mc: Option<McConfig>, seed: u64) -> Self {
        match mc {
            Some(mc) => Self::new(model.uncertain(mc, seed)),
            None => Self::new(
                model
                    .uncertain(model.tuned_mc(), seed)
                    .with_var_scale(model.var_scale()),
            ),
        }
    }

    /// The predictor behind the estimator.
    pub fn predictor(&self) -> &UncertainPredictor {
        &self.predictor
    }
}

impl PoseEstimator for NetEstimator {
    fn estimate(&mut self, image: &GrayImage) -> Result<Option<Measurement>, EstimateError> {
        let p = self
            .predictor
            .predict(image)
            .map_err(|e| EstimateError(e.to_string()))?;
        let m = Measurement {
            x_mm: p.x_mm,
            yaw_deg: p.yaw_deg,
            var_x_mm2: p.var_x_mm2,
            var_yaw_deg2: p.var_yaw_deg2,
        };
        // A non-finite mean is "no estimate"; the servo loop also checks, the filter skips.
        Ok((m.x_mm.is_finite() && m.yaw_deg.is_finite()).then_some(m))
    }
}

/// The true edge pose as a backend publishes it after every move, shared with an
/// [`OracleEstimator`] (cheap to clone; all clones see the same value).
#[derive(Debug, Clone, Default)]
pub struct TruthCell(Arc<Mutex<Option<EdgePose>>>);

impl TruthCell {
    /// Publish the true edge pose (`None`: unknown).
    pub fn set(&self, truth: Option<EdgePose>) {
        if let Ok(mut g) = self.0.lock() {
            *g = truth;
        }
    }

    /// The last published true edge pose.
    pub fn get(&self) -> Option<EdgePose> {
        self.0.lock().ok().and_then(|g| *g)
    }
}

/// True edge pose + N(0, σ²) noise per parameter, seeded; reports σ² as the variance.
/// Returns `None` while the backend has published no truth.
///
/// The noise is i.i.d. from step to step by default; [`Self::with_correlation`] makes it a
/// stationary AR(1) process, `e_k = ρ·e_{k−1} + sqrt(1 − ρ²)·σ·z_k`, with the same marginal
/// σ and lag-1 autocorrelation ρ — errors that persist along a slide, as a real sensor's do.
/// [`Self::with_outliers`] adds heavy tails: a fraction of frames whose error is drawn
/// afresh with a larger σ, reported as such or hidden in one variance for every frame.
#[derive(Debug)]
pub struct OracleEstimator {
    truth: TruthCell,
    sd_x_mm: f64,
    sd_yaw_deg: f64,
    correlation: f64,
    outliers: Outliers,
    /// The last step's errors in units of σ (`None` before the first estimate).
    last: Option<(f64, f64)>,
    rng: ChaCha8Rng,
}

impl OracleEstimator {
    /// An oracle reading `truth`, with noise standard deviations in mm and degrees (both
    /// finite and ≥ 0).
    pub fn new(
        truth: TruthCell,
        sd_x_mm: f64,
        sd_yaw_deg: f64,
        seed: u64,
    ) -> Result<Self, EstimateError> {
        for (name, v) in [("sd_x_mm", sd_x_mm), ("sd_yaw_deg", sd_yaw_deg)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(EstimateError(format!(
                    "oracle {name} must be finite and >= 0, got {v}"
                )));
            }
        }
        Ok(Self {
            truth,
            sd_x_mm,
            sd_yaw_deg,
            correlation: 0.0,
            outliers: Outliers::default(),
            last: None,
            rng: ChaCha8Rng::seed_from_u64(seed),
        })
    }

    /// The same oracle with outlier frames: each frame, with probability `rate` in [0, 1),
    /// the error is a fresh N(0, (scale·σ)²) draw (`scale` ≥ 1) instead of the i.i.d. or
    /// AR(1) one (which goes on underneath). `flagged`: the frame reports its own variance
    /// (σ² or scale²·σ²), as an estimator whose σ picks out its bad frames; otherwise every
    /// frame reports the mixture's variance σ²·(1 − rate + rate·scale²), as one with a
    /// constant σ. Rate 0 is the oracle without outliers, draw for draw.
    pub fn with_outliers(
        mut self,
        rate: f64,
        scale: f64,
        flagged: bool,
    ) -> Result<Self, EstimateError> {
        unit_interval(rate).map_err(|m| EstimateError(format!("oracle outlier rate {m}")))?;
        outlier_scale(scale).map_err(|m| EstimateError(format!("oracle outlier scale {m}")))?;
        self.outliers = Outliers {
            rate,
            scale,
            flagged,
        };
        Ok(self)
    }

    /// The same oracle with AR(1) noise of lag-1 autocorrelation `rho` per step, in [0, 1)
    /// (0 is the i.i.d. noise).
    pub fn with_correlation(mut self, rho: f64) -> Result<Self, EstimateError> {
        unit_interval(rho).map_err(|m| EstimateError(format!("oracle correlation {m}")))?;
        self.correlation = rho;
        Ok(self)
    }
}

/// The bound on the oracle's correlation and outlier rate: `Err` with the reason (to follow
/// the setting's name) unless `v` lies in [0, 1).
pub(crate) fn unit_interval(v: f64) -> Result<(), String> {
    if v.is_finite() && (0.0..1.0).contains(&v) {
        Ok(())
    } else {
        Err(format!("must be in [0, 1), got {v}"))
    }
}

/// The bound on the oracle's outlier scale: `Err` with the reason unless `v` is finite and ≥ 1.
pub(crate) fn outlier_scale(v: f64) -> Result<(), String> {
    if v.is_finite() && v >= 1.0 {
        Ok(())
    } else {
        Err(format!("must be finite and >= 1, got {v}"))
    }
}

impl PoseEstimator for OracleEstimator {
    fn estimate(&mut self, _image: &GrayImage) -> Result<Option<Measurement>, EstimateError> {
        let Some(t) = self.truth.get() else {
            return Ok(None);
        };
        let zx: f64 = StandardNormal.sample(&mut self.rng);
        let zy: f64 = StandardNormal.sample(&mut self.rng);
        let (nx, ny) = match self.last {
            Some((ex, ey)) => {
                let (rho, keep) = (self.correlation, (1.0 - self.correlation.powi(2)).sqrt());
                (rho * ex + keep * zx, rho * ey + keep * zy)
            }
            None => (zx, zy),
        };
        self.last = Some((nx, ny));
        let o = self.outliers;
        // Drawn only when outliers are on, so rate 0 keeps the plain oracle's stream.
        let outlier = o.rate > 0.0 && self.rng.random::<f64>() < o.rate;
        let (nx, ny, var_scale) = if outlier {
            let zx: f64 = StandardNormal.sample(&mut self.rng);
            let zy: f64 = StandardNormal.sample(&mut self.rng);
            (o.scale * zx, o.scale * zy, o.scale * o.scale)
        } else {
            (nx, ny, 1.0)
        };
        let var_scale = if o.flagged {
            var_scale
        } else {
            1.0 - o.rate + o.rate * o.scale * o.scale
        };
        Ok(Some(Measurement {
            x_mm: t.x_mm + self.sd_x_mm * nx,
            yaw_deg: t.yaw_deg + self.sd_yaw_deg * ny,
            var_x_mm2: self.sd_x_mm * self.sd_x_mm * var_scale,
            var_yaw_deg2: self.sd_yaw_deg * self.sd_yaw_deg * var_scale,
        }))
    }
}

/// The oracle's outlier frames (see [`OracleEstimator::with_outliers`]); rate 0 = none.
#[derive(Debug, Clone, Copy)]
struct Outliers {
    rate: f64,
    scale: f64,
    flagged: bool,
}

impl Default for Outliers {
    fn default() -> Self {
        Self {
            rate: 0.0,
            scale: 1.0,
            flagged: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` estimates from `o` (whose truth is set).
    fn draws(o: &mut OracleEstimator, n: usize) -> Result<Vec<Measurement>, EstimateError> {
        let img = GrayImage::new(4, 4);
        (0..n)
            .map(|_| {
                o.estimate(&img)?
                    .ok_or_else(|| EstimateError("none".into()))
            })
            .collect()
    }

    /// The AR(1) option keeps the marginal σ and has the asked lag-1 autocorrelation;
    /// correlation 0 is the i.i.d. noise, draw for draw.
    #[test]
    fn correlated_oracle_noise_is_ar1_with_the_stated_sigma() -> Result<(), EstimateError> {
        let truth = TruthCell::default();
        truth.set(Some(EdgePose::new(0.0, 0.0)));
        let series = |o: &mut OracleEstimator| -> Result<Vec<f64>, EstimateError> {
            Ok(draws(o, 20_000)?.iter().map(|m| m.x_mm).collect())
        };
        let mut ar = OracleEstimator::new(truth.clone(), 0.4, 3.0, 5)?.with_correlation(0.8)?;
        let v = series(&mut ar)?;
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / n;
        let lag1 = v
            .windows(2)
            .map(|w| (w[0] - mean) * (w[1] - mean))
            .sum::<f64>()
            / (n * var);
        assert!((var.sqrt() - 0.4).abs() < 0.03, "σ {}", var.sqrt());
        assert!((lag1 - 0.8).abs() < 0.02, "lag-1 {lag1}");
        let iid = series(&mut OracleEstimator::new(truth.clone(), 0.4, 3.0, 5)?)?;
        let zero =
            series(&mut OracleEstimator::new(truth.clone(), 0.4, 3.0, 5)?.with_correlation(0.0)?)?;
        assert_eq!(iid, zero);
        for bad in [1.0, -0.1, f64::NAN] {
            assert!(OracleEstimator::new(truth.clone(), 0.4, 3.0, 5)?
                .with_correlation(bad)
                .is_err());
        }
        Ok(())
    }

    /// Outlier frames come at the asked rate with the asked σ; flagged, each frame reports
    /// its own variance, unflagged the mixture's; rate 0 is the plain oracle, draw for draw.
    #[test]
    fn oracle_outliers_have_the_stated_rate_and_variance() -> Result<(), EstimateError> {
        let truth = TruthCell::default();
        truth.set(Some(EdgePose::new(0.0, 0.0)));
        let draws = |o: &mut OracleEstimator| draws(o, 20_000);
        let mut flagged =
            OracleEstimator::new(truth.clone(), 0.2, 2.0, 3)?.with_outliers(0.1, 5.0, true)?;
        let m = draws(&mut flagged)?;
        let (bad, good): (Vec<&Measurement>, Vec<&Measurement>) =
            m.iter().partition(|m| m.var_x_mm2 > 0.05);
        let rate = bad.len() as f64 / m.len() as f64;
        assert!((rate - 0.1).abs() < 0.01, "rate {rate}");
        assert!(bad
            .iter()
            .all(|m| (m.var_x_mm2 - 1.0).abs() < 1e-12 && (m.var_yaw_deg2 - 100.0).abs() < 1e-9));
        assert!(good.iter().all(|m| (m.var_x_mm2 - 0.04).abs() < 1e-12));
        let sd = |v: &[&Measurement]| {
            (v.iter().map(|m| m.x_mm * m.x_mm).sum::<f64>() / v.len() as f64).sqrt()
        };
        assert!((sd(&bad) - 1.0).abs() < 0.05, "outlier σ {}", sd(&bad));
        assert!((sd(&good) - 0.2).abs() < 0.01, "inlier σ {}", sd(&good));
        let mut hidden =
            OracleEstimator::new(truth.clone(), 0.2, 2.0, 3)?.with_outliers(0.1, 5.0, false)?;
        let h = draws(&mut hidden)?;
        let mix = 0.04 * (0.9 + 0.1 * 25.0);
        assert!(h.iter().all(|m| (m.var_x_mm2 - mix).abs() < 1e-12));
        let xs = |v: &[Measurement]| v.iter().map(|m| m.x_mm).collect::<Vec<_>>();
        assert_eq!(
            xs(&h),
            xs(&m),
            "flagging changes only the reported variance"
        );
        let plain = draws(&mut OracleEstimator::new(truth.clone(), 0.2, 2.0, 3)?)?;
        let zero = draws(
            &mut OracleEstimator::new(truth.clone(), 0.2, 2.0, 3)?.with_outliers(0.0, 5.0, true)?,
        )?;
        assert_eq!(plain, zero);
        for (rate, scale) in [
            (1.0, 5.0),
            (-0.1, 5.0),
            (f64::NAN, 5.0),
            (0.1, 0.5),
            (0.1, f64::INFINITY),
        ] {
            assert!(OracleEstimator::new(truth.clone(), 0.2, 2.0, 3)?
                .with_outliers(rate, scale, true)
                .is_err());
        }
        Ok(())
    }

    #[test]
    fn oracle_noise_has_the_stated_variance() -> Result<(), EstimateError> {
        let truth = TruthCell::default();
        let mut o = OracleEstimator::new(truth.clone(), 0.5, 4.0, 9)?;
        let img = GrayImage::new(1, 1);
        assert_eq!(o.estimate(&img)?, None);
        truth.set(Some(EdgePose::new(1.0, -10.0)));
        let n = 20_000;
        let (mut sx, mut sxx, mut sy, mut syy) = (0.0, 0.0, 0.0, 0.0);
        for _ in 0..n {
            let m = o
                .estimate(&img)?
                .ok_or_else(|| EstimateError("none".into()))?;
            assert_eq!((m.var_x_mm2, m.var_yaw_deg2), (0.25, 16.0));
            sx += m.x_mm;
            sxx += m.x_mm * m.x_mm;
            sy += m.yaw_deg;
            syy += m.yaw_deg * m.yaw_deg;
        }
        let n = n as f64;
        let (mx, my) = (sx / n, sy / n);
        assert!(
            (mx - 1.0).abs() < 0.02 && (my + 10.0).abs() < 0.15,
            "{mx} {my}"
        );
        let (vx, vy) = (sxx / n - mx * mx, syy / n - my * my);
        assert!(
            (vx - 0.25).abs() < 0.02 && (vy - 16.0).abs() < 1.0,
            "{vx} {vy}"
        );
        Ok(())
    }

    #[test]
    fn oracle_is_seeded_and_validates() -> Result<(), EstimateError> {
        let truth = TruthCell::default();
        truth.set(Some(EdgePose::new(0.0, 0.0)));
        let img = GrayImage::new(1, 1);
        let mut a = OracleEstimator::new(truth.clone(), 0.3, 3.0, 1)?;
        let mut b = OracleEstimator::new(truth.clone(), 0.3, 3.0, 1)?;
        assert_eq!(a.estimate(&img)?, b.estimate(&img)?);
        assert!(OracleEstimator::new(truth, -1.0, 0.0, 0).is_err());
        Ok(())
    }
}

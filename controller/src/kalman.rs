//! The Kalman filter of paper eq. 1: one scalar filter per pose parameter, constant-state
//! model, with the observation noise R supplied per step by the estimator.
//!
//! Symbols as in the literature: `x` the state estimate, `P` its variance, `Q` the process
//! variance added at each predict, `R` the measurement variance, `K` the gain.

use crate::Measurement;

/// A one-dimensional Kalman filter with a constant-state model.
///
/// Predict: `x⁻ = x`, `P⁻ = P + Q`. Update with measurement `z` of variance `R`:
/// `K = P⁻/(P⁻+R)`, `x = x⁻ + K(z − x⁻)`, `P = (1 − K)P⁻`.
/// The first usable measurement initialises the state to `(z, R)`.
#[derive(Debug, Clone, PartialEq)]
pub struct KalmanFilter1d {
    q: f64,
    state: Option<(f64, f64)>,
}

impl KalmanFilter1d {
    /// A filter with process variance `q` per step (units²: mm² or deg²). A negative or
    /// non-finite `q` is treated as 0 (configs validate Q before they get here).
    pub fn new(q: f64) -> Self {
        let q = if q.is_finite() && q >= 0.0 { q } else { 0.0 };
        Self { q, state: None }
    }

    /// The process variance Q in use.
    pub fn q(&self) -> f64 {
        self.q
    }

    /// The current (mean, variance), `None` until the first usable measurement.
    pub fn state(&self) -> Option<(f64, f64)> {
        self.state
    }

    /// Forget the state; the next usable measurement initialises it again.
    pub fn reset(&mut self) {
        self.state = None;
    }

    /// Move the state mean by a known change `dx` (a control input: the state model becomes
    /// `x⁻ = x + dx`). No-op while uninitialised or for a non-finite `dx`.
    pub fn shift(&mut self, dx: f64) {
        if let (Some((x, p)), true) = (self.state, dx.is_finite()) {
            self.state = Some((x + dx, p));
        }
    }

    /// One predict + update cycle. `z` is the measurement and `r` its variance. A `None`
    /// or non-finite `z`, or a non-finite or negative `r`, skips the update (predict only).
    /// Returns the (mean, variance) afterwards, or `None` while uninitialised.
    pub fn step(&mut self, z: Option<f64>, r: f64) -> Option<(f64, f64)> {
        let meas = z.filter(|z| z.is_finite() && r.is_finite() && r >= 0.0);
        self.state = match (self.state, meas) {
            (None, None) => None,
            (None, Some(z)) => Some((z, r)),
            (Some((x, p)), meas) => {
                let p_minus = p + self.q;
                match meas {
                    Some(z) if p_minus + r > 0.0 => {
                        let k = p_minus / (p_minus + r);
                        Some((x + k * (z - x), (1.0 - k) * p_minus))
                    }
                    // No measurement, or both prior and measurement exact (0/0): keep the prior.
                    _ => Some((x, p_minus)),
                }
            }
        };
        self.state
    }
}

/// Two independent [`KalmanFilter1d`]s, one for the edge distance `x` (mm) and one for the
/// edge yaw (deg), fed by the estimator's means and variances — or, in the
/// `kalman-constant-r` variant ([`PoseFilter::with_constant_r`]), by the means and one fixed
/// R per parameter, the closed-loop test of whether the per-step R_k is worth having.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseFilter {
    x: KalmanFilter1d,
    yaw: KalmanFilter1d,
    /// (R_x mm², R_yaw deg²) used instead of the measurement's variances.
    constant_r: Option<(f64, f64)>,
}

impl PoseFilter {
    /// The paper's process variances: Q = 0.1 mm² for x and 1.0 deg² for yaw.
    pub const PAPER_Q_X_MM2: f64 = 0.1;
    pub const PAPER_Q_YAW_DEG2: f64 = 1.0;

    /// A pose filter with process variances `q_x_mm2` (mm²) and `q_yaw_deg2` (deg²).
    pub fn new(q_x_mm2: f64, q_yaw_deg2: f64) -> Self {
        Self {
            x: KalmanFilter1d::new(q_x_mm2),
            yaw: KalmanFilter1d::new(q_yaw_deg2),
            constant_r: None,
        }
    }

    /// The same filter with R fixed at `r_x_mm2` and `r_yaw_deg2` whatever variance the
    /// estimator reports (a measurement is still skipped when its mean is not finite).
    pub fn with_constant_r(self, r_x_mm2: f64, r_yaw_deg2: f64) -> Self {
        Self {
            constant_r: Some((r_x_mm2, r_yaw_deg2)),
            ..self
        }
    }

    /// The fixed (R_x, R_yaw), if this is the constant-R variant.
    pub fn constant_r(&self) -> Option<(f64, f64)> {
        self.constant_r
    }

    /// Forget both states.
    pub fn reset(&mut self) {
        self.x.reset();
        self.yaw.reset();
    }

    /// Move both means by a known change (mm, deg): see [`KalmanFilter1d::shift`].
    pub fn shift(&mut self, dx_mm: f64, dyaw_deg: f64) {
        self.x.shift(dx_mm);
        self.yaw.shift(dyaw_deg);
    }

    /// Filter one measurement (`None` = no usable estimate this step). Each parameter skips
    /// its own update when its mean or variance is not usable. Returns the filtered means
    /// and variances once both parameters are initialised.
    pub fn step(&mut self, m: Option<Measurement>) -> Option<Measurement> {
        let (zx, rx, zy, ry) = match m {
            Some(m) => match self.constant_r {
                Some((rx, ry)) => (Some(m.x_mm), rx, Some(m.yaw_deg), ry),
                None => (Some(m.x_mm), m.var_x_mm2, Some(m.yaw_deg), m.var_yaw_deg2),
            },
            None => (None, f64::NAN, None, f64::NAN),
        };
        let x = self.x.step(zx, rx);
        let yaw = self.yaw.step(zy, ry);
        match (x, yaw) {
            (Some((x_mm, var_x_mm2)), Some((yaw_deg, var_yaw_deg2))) => Some(Measurement {
                x_mm,
                yaw_deg,
                var_x_mm2,
                var_yaw_deg2,
            }),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn first_measurement_initialises() {
        let mut f = KalmanFilter1d::new(0.1);
        assert_eq!(f.step(None, 1.0), None);
        assert_eq!(f.step(Some(2.0), 0.25), Some((2.0, 0.25)));
    }

    #[test]
    fn gain_formula_matches_hand_computation() {
        let (q, r0, r1, z0, z1) = (0.1, 0.5, 0.3, 1.0, 2.0);
        let mut f = KalmanFilter1d::new(q);
        f.step(Some(z0), r0);
        let (x, p) = f.step(Some(z1), r1).unwrap();
        let p_minus = r0 + q; // 0.6
        let k = p_minus / (p_minus + r1); // 2/3
        assert!(close(k, 2.0 / 3.0, 1e-12));
        assert!(close(x, z0 + k * (z1 - z0), 1e-12));
        assert!(close(p, (1.0 - k) * p_minus, 1e-12));
        assert!(close(x, 5.0 / 3.0, 1e-12));
        assert!(close(p, 0.2, 1e-12));
    }

    #[test]
    fn converges_to_a_constant() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let noise = Normal::new(0.0, 1.0).unwrap();
        let mut f = KalmanFilter1d::new(1e-4);
        let truth = 3.0;
        let mut last = None;
        for _ in 0..2000 {
            last = f.step(Some(truth + noise.sample(&mut rng)), 1.0);
        }
        let (x, p) = last.unwrap();
        assert!(close(x, truth, 0.1), "x = {x}");
        // Steady state of P for Q=1e-4, R=1: P ≈ sqrt(QR) ≈ 0.01.
        assert!(p < 0.02 && p > 0.005, "p = {p}");
    }

    #[test]
    fn huge_r_ignores_the_measurement() {
        let mut f = KalmanFilter1d::new(0.1);
        f.step(Some(1.0), 0.2);
        let (x, p) = f.step(Some(100.0), 1e15).unwrap();
        assert!(close(x, 1.0, 1e-9), "x = {x}");
        assert!(close(p, 0.3, 1e-9));
    }

    #[test]
    fn zero_r_takes_the_measurement() {
        let mut f = KalmanFilter1d::new(0.1);
        f.step(Some(1.0), 0.2);
        let (x, p) = f.step(Some(7.5), 0.0).unwrap();
        assert!(close(x, 7.5, 1e-12));
        assert!(close(p, 0.0, 1e-12));
    }

    #[test]
    fn missing_or_non_finite_skips_the_update() {
        let mut f = KalmanFilter1d::new(0.1);
        f.step(Some(1.0), 0.2);
        assert_eq!(f.step(None, 0.2), Some((1.0, 0.2 + 0.1)));
        let (x, p) = f.step(Some(f64::NAN), 0.2).unwrap();
        assert!(close(x, 1.0, 1e-12) && close(p, 0.4, 1e-12));
        let (x, p) = f.step(Some(9.0), f64::INFINITY).unwrap();
        assert!(close(x, 1.0, 1e-12) && close(p, 0.5, 1e-12));
        let (x, p) = f.step(Some(9.0), -1.0).unwrap();
        assert!(close(x, 1.0, 1e-12) && close(p, 0.6, 1e-12));
        // Uninitialised filters stay uninitialised on unusable input.
        let mut g = KalmanFilter1d::new(0.1);
        assert_eq!(g.step(Some(f64::INFINITY), 1.0), None);
        assert_eq!(g.step(Some(1.0), f64::NAN), None);
    }

    #[test]
    fn shift_moves_the_mean_only() {
        let mut f = KalmanFilter1d::new(0.1);
        f.shift(1.0);
        assert_eq!(f.state(), None);
        f.step(Some(1.0), 0.2);
        f.shift(-0.5);
        assert_eq!(f.state(), Some((0.5, 0.2)));
        f.shift(f64::NAN);
        assert_eq!(f.state(), Some((0.5, 0.2)));
    }

    #[test]
    fn reset_forgets() {
        let mut f = KalmanFilter1d::new(0.1);
        f.step(Some(1.0), 0.2);
        f.reset();
        assert_eq!(f.state(), None);
        assert_eq!(f.step(Some(4.0), 1.0), Some((4.0, 1.0)));
    }

    #[test]
    fn pose_filter_filters_each_parameter() {
        let mut f = PoseFilter::new(PoseFilter::PAPER_Q_X_MM2, PoseFilter::PAPER_Q_YAW_DEG2);
        assert_eq!(f.step(None), None);
        let m0 = Measurement {
            x_mm: 1.0,
            yaw_deg: 10.0,
            var_x_mm2: 0.5,
            var_yaw_deg2: 4.0,
        };
        assert_eq!(f.step(Some(m0)), Some(m0));
        let m1 = Measurement {
            x_mm: 2.0,
            yaw_deg: 0.0,
            var_x_mm2: 0.6,
            var_yaw_deg2: 5.0,
        };
        let out = f.step(Some(m1)).unwrap();
        // x: P⁻ = 0.6, K = 0.5 → 1.5, P = 0.3; yaw: P⁻ = 5, K = 0.5 → 5, P = 2.5.
        assert!(close(out.x_mm, 1.5, 1e-12) && close(out.var_x_mm2, 0.3, 1e-12));
        assert!(close(out.yaw_deg, 5.0, 1e-12) && close(out.var_yaw_deg2, 2.5, 1e-12));
        // A NaN yaw skips only the yaw update.
        let m2 = Measurement {
            x_mm: 1.5,
            yaw_deg: f64::NAN,
            var_x_mm2: 0.3,
            var_yaw_deg2: 1.0,
        };
        let out = f.step(Some(m2)).unwrap();
        assert!(close(out.yaw_deg, 5.0, 1e-12) && close(out.var_yaw_deg2, 3.5, 1e-12));
        assert!(close(out.x_mm, 1.5, 1e-12));
    }

    #[test]
    fn pose_filter_waits_for_both_parameters() {
        let mut f = PoseFilter::new(0.1, 1.0);
        let m = Measurement {
            x_mm: 1.0,
            yaw_deg: f64::NAN,
            var_x_mm2: 0.5,
            var_yaw_deg2: 4.0,
        };
        assert_eq!(f.step(Some(m)), None);
    }

    #[test]
    fn constant_r_ignores_the_reported_variance() {
        let q = (0.1, 1.0);
        let mut per_step = PoseFilter::new(q.0, q.1);
        let mut fixed = PoseFilter::new(q.0, q.1).with_constant_r(0.5, 4.0);
        assert_eq!(fixed.constant_r(), Some((0.5, 4.0)));
        let m = |x: f64, vx: f64| Measurement {
            x_mm: x,
            yaw_deg: -x,
            var_x_mm2: vx,
            var_yaw_deg2: 100.0 * vx,
        };
        // The first measurement initialises with the constant R, not the reported one.
        let out = fixed.step(Some(m(1.0, 9.0))).unwrap();
        assert!(close(out.var_x_mm2, 0.5, 1e-12) && close(out.var_yaw_deg2, 4.0, 1e-12));
        // Then the same gains as a per-step filter fed R = (0.5, 4.0) every time.
        per_step.step(Some(Measurement {
            var_x_mm2: 0.5,
            var_yaw_deg2: 4.0,
            ..m(1.0, 9.0)
        }));
        for (x, vx) in [(2.0, 0.01), (0.5, 50.0), (1.5, 1.0)] {
            let a = fixed.step(Some(m(x, vx))).unwrap();
            let b = per_step
                .step(Some(Measurement {
                    var_x_mm2: 0.5,
                    var_yaw_deg2: 4.0,
                    ..m(x, vx)
                }))
                .unwrap();
            assert_eq!(a, b);
        }
        // By hand for the second step: P⁻ = 0.5 + 0.1, K = 0.6 / 1.1.
        let mut f = PoseFilter::new(0.1, 1.0).with_constant_r(0.5, 4.0);
        f.step(Some(m(1.0, 1e-9)));
        let out = f.step(Some(m(2.0, 1e-9))).unwrap();
        let k = 0.6 / 1.1;
        assert!(close(out.x_mm, 1.0 + k, 1e-12), "{}", out.x_mm);
        // A non-finite mean is still skipped.
        let out = f
            .step(Some(Measurement {
                x_mm: f64::NAN,
                ..m(2.0, 1.0)
            }))
            .unwrap();
        assert!(close(out.x_mm, 1.0 + k, 1e-12));
    }
}

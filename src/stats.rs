//! The series statistics the stages share, each named for what it computes: the
//! population and the sample standard deviation differ (divided by n or by n − 1), and a
//! report, a study and a bias bin each use the one they always used.

/// Mean and population standard deviation (divided by n) of a series; 0 and 0 for an empty
/// one. The report's spreads along a lap or a slide.
pub fn mean_population_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    (
        m,
        (v.iter().map(|a| (a - m).powi(2)).sum::<f64>() / n).sqrt(),
    )
}

/// Mean and sample variance (divided by n − 1; 0 for fewer than two values) of a series;
/// the mean of an empty one is NaN.
pub fn mean_sample_var(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, var)
}

/// Mean and sample standard deviation (see [`mean_sample_var`]): the spread over seeds of
/// a study's condition.
pub fn mean_sample_sd(v: &[f64]) -> (f64, f64) {
    let (m, var) = mean_sample_var(v);
    (m, var.sqrt())
}

/// Lag-1 autocorrelation of a series (its mean removed); 0 for a constant or a too-short one.
pub fn lag1_autocorrelation(v: &[f64]) -> f64 {
    let n = v.len();
    if n < 3 {
        return 0.0;
    }
    let mean = v.iter().sum::<f64>() / n as f64;
    let var: f64 = v.iter().map(|a| (a - mean).powi(2)).sum();
    if var <= 0.0 {
        return 0.0;
    }
    v.windows(2)
        .map(|w| (w[0] - mean) * (w[1] - mean))
        .sum::<f64>()
        / var
}

/// Kurtosis E[(v − mean)⁴] / var²; 0 for a constant or an empty series.
pub fn kurtosis(v: &[f64]) -> f64 {
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    let m2 = v.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / n;
    let m4 = v.iter().map(|a| (a - mean).powi(4)).sum::<f64>() / n;
    if m2 > 0.0 {
        m4 / (m2 * m2)
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The series statistics the report prints: lag-1 autocorrelation of an alternating and
    /// a slowly varying series, kurtosis of a two-point (1), a uniform (1.8) and a
    /// heavy-tailed series, and the degenerate cases.
    #[test]
    fn series_statistics() {
        let alternating: Vec<f64> = (0..1000)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        assert!((lag1_autocorrelation(&alternating) + 1.0).abs() < 0.01);
        let slow: Vec<f64> = (0..1000).map(|i| (i as f64 / 50.0).sin()).collect();
        assert!(lag1_autocorrelation(&slow) > 0.99);
        assert_eq!(lag1_autocorrelation(&[1.0, 1.0, 1.0]), 0.0);
        assert!((kurtosis(&alternating) - 1.0).abs() < 1e-9);
        let uniform: Vec<f64> = (0..10_000).map(|i| i as f64).collect();
        assert!((kurtosis(&uniform) - 1.8).abs() < 0.01);
        let mut tails = vec![0.1; 90];
        tails.extend([-0.1; 90]);
        tails.extend([2.0, -2.0]);
        assert!(kurtosis(&tails) > 10.0, "{}", kurtosis(&tails));
        assert_eq!(kurtosis(&[2.0; 4]), 0.0);
        assert_eq!(kurtosis(&[]), 0.0);
    }

    /// The two standard deviations of [1, 3]: population 1, sample √2; the degenerate cases.
    #[test]
    fn population_and_sample_sd_differ_by_their_divisor() {
        assert_eq!(mean_population_sd(&[1.0, 3.0]), (2.0, 1.0));
        let (m, s) = mean_sample_sd(&[1.0, 3.0]);
        assert_eq!(m, 2.0);
        assert!((s - 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(mean_population_sd(&[]), (0.0, 0.0));
        assert_eq!(mean_sample_sd(&[5.0]), (5.0, 0.0));
        assert!(mean_sample_sd(&[]).0.is_nan());
    }
}

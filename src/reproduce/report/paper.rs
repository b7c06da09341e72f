//! The paper's figures we compare against (Vázquez & Lepora), quoted from its text.

pub const MAE_X_MM: f64 = 0.325;
pub const MAE_YAW_DEG: f64 = 3.17;
/// The paper's deterministic network (no dropout at inference).
pub const MAE_X_MM_DETERMINISTIC: f64 = 0.16;
pub const MAE_YAW_DEG_DETERMINISTIC: f64 = 1.54;
pub const MAE_X_MM_FILTERED: f64 = 0.13;
pub const MAE_YAW_DEG_FILTERED: f64 = 1.39;
pub const SIGMA_CENTRE: (f64, f64) = (0.3, 1.0);
pub const SIGMA_EXTREMES: (f64, f64) = (0.75, 2.5);
pub const P_MC: f64 = 0.11;
pub const N_MC: usize = 13;
pub const DISK_MAE_MM: (f64, f64) = (0.24, 0.14);
pub const DISK_S100: (f64, f64) = (93.0, 98.0);
pub const DET_LATENCY_MS: f64 = 160.0;
pub const PROB_LATENCY_MS: f64 = 400.0;

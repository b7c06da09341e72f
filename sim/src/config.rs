//! The sensor's constants: one serde struct per concern, every field with its unit and default.
//!
//! A TOML file names the tables of [`SimConfig`]: `[sensor.geometry]`, `[sensor.contact]`,
//! `[sensor.skin]`, `[sensor.friction]`, `[sensor.settle]`, `[sensor.render]`,
//! `[sensor.noise]` and `[dataset]`; any table or field left out takes its default, and an
//! unknown one is an error (`deny_unknown_fields`). `configs/sim-default.toml` lists them all.
//!
//! Units: lengths in mm, angles in degrees, forces in N, stiffnesses in N/mm. The pin mass,
//! time step and damping are *relaxation* parameters: each tap is quasi-static (the world is
//! stepped until it settles), so simulated time has no physical meaning; they are chosen so
//! that every vibration mode of the pin lattice decays by about half per step.

use crate::dataset::DatasetConfig;
use crate::error::SimError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Dome and pin-lattice geometry (TacTip, 40 mm tip).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GeometryConfig {
    /// Radius of the hemispherical dome, mm. Default 20.
    pub dome_radius_mm: f64,
    /// Rings of pins around the centre pin on the hexagonal grid; `1 + 3·n·(n+1)` pins
    /// (6 rings → 127 pins). Default 6.
    pub pin_rings: usize,
    /// Projected distance between neighbouring pins, mm. Default 2.8.
    pub pin_spacing_mm: f64,
}

impl Default for GeometryConfig {
    fn default() -> Self {
        Self {
            dome_radius_mm: 20.0,
            pin_rings: 6,
            pin_spacing_mm: 2.8,
        }
    }
}

/// How the dome meets the object (design.md §3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContactConfig {
    /// Press depth `h` of the dome apex below the object surface, mm; must be below the
    /// dome radius. The indentation at dome radius `r` over the object is
    /// `δ = max(0, h − (R − sqrt(R² − r²)))`. Default 3 (contact radius ≈ 10.5 mm).
    pub depth_mm: f64,
    /// Width over which the indentation falls from full to zero across the object's edge
    /// (a smoothstep of the contour's signed distance, centred on the edge), mm. Default 1.
    pub edge_width_mm: f64,
    /// In-plane force pushing a pin down the slope of the indentation field, per unit slope
    /// (`F = −push_n · ∇δ`), N. This spreads pins away from the pressed region. Default 0.45.
    pub push_n: f64,
    /// Half-width of the window across the edge over which the edge slope is averaged for
    /// the push (anti-aliasing against the lattice; 0 = the slope at the pin), mm. Default 1.4
    /// (half the pin spacing).
    pub push_window_mm: f64,
    /// Pressing many steps: the depth is reached in this many equal increments, each
    /// settled, so that pins join the contact in order, as a real tap does. Default 2.
    pub press_increments: usize,
}

impl Default for ContactConfig {
    fn default() -> Self {
        Self {
            depth_mm: 3.0,
            edge_width_mm: 1.0,
            push_n: 0.45,
            push_window_mm: 1.4,
            press_increments: 2,
        }
    }
}

/// The elastic skin: springs from each pin to its rest anchor on the sensor base and to its
/// hex neighbours, and the relaxation parameters of the dynamics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SkinConfig {
    /// Spring from a pin to its rest anchor, N/mm. Default 1.
    pub anchor_stiffness_n_per_mm: f64,
    /// Spring between hex neighbours, N/mm. Default 0.1.
    pub neighbour_stiffness_n_per_mm: f64,
    /// Pin mass, in N·s²/mm (relaxation parameter). Default 1.
    pub pin_mass: f64,
    /// Linear damping of a pin, 1/s (rapier's `linear_damping`; relaxation parameter).
    /// Default 6: with `dt_s` 0.5 the velocity keeps 1/(1 + 6·0.5) = 1/4 per step, and every
    /// mode with stiffness in (1, 9) N/mm decays by a factor 1/2 per step.
    pub damping_per_s: f64,
    /// Time step, s (relaxation parameter). Default 0.5.
    pub dt_s: f64,
}

impl Default for SkinConfig {
    fn default() -> Self {
        Self {
            anchor_stiffness_n_per_mm: 1.0,
            neighbour_stiffness_n_per_mm: 0.1,
            pin_mass: 1.0,
            damping_per_s: 6.0,
            dt_s: 0.5,
        }
    }
}

/// Coulomb friction between pins in contact and the object.
///
/// Each pin in contact holds a stick point on the object, joined to the pin by a tangential
/// spring; the spring's force is capped at `μ·N` with `N = normal_stiffness · δ`, and when the
/// cap is exceeded the stick point is dragged along (slip). Stick, then slip: the shear left in
/// the skin depends on how the sensor got where it is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrictionConfig {
    /// Friction coefficient μ (dimensionless, ≥ 0). Default 0.5.
    pub mu: f64,
    /// Normal load per mm of indentation, N/mm. Default 0.5.
    pub normal_stiffness_n_per_mm: f64,
    /// Tangential (stick) stiffness between a pin and its stick point, N/mm. Default 2.
    pub tangential_stiffness_n_per_mm: f64,
}

impl Default for FrictionConfig {
    fn default() -> Self {
        Self {
            mu: 0.5,
            normal_stiffness_n_per_mm: 0.5,
            tangential_stiffness_n_per_mm: 2.0,
        }
    }
}

/// When to stop stepping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SettleConfig {
    /// Settled when the pins' total kinetic energy falls below this, N·mm. Default 1e-8.
    pub kinetic_energy_tolerance: f64,
    /// Step cap of one settle (after a press, at the end of a slide, a lift). Default 300.
    pub max_steps: usize,
    /// Longest base motion in one slide sub-step, mm (rotation counts at the outer ring's
    /// radius). Default 0.25.
    pub substep_mm: f64,
    /// Step cap within one slide sub-step (the slide ends with a full settle). Default 8.
    pub substep_max_steps: usize,
}

impl Default for SettleConfig {
    fn default() -> Self {
        Self {
            kinetic_energy_tolerance: 1e-8,
            max_steps: 300,
            substep_mm: 0.25,
            substep_max_steps: 8,
        }
    }
}

/// The camera: pins as white discs on black inside a circular mask.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderConfig {
    /// Image side, px. Default 128.
    pub image_size_px: u32,
    /// Radius of the field of view (the circular mask fills the image), mm. Default 19.
    pub field_radius_mm: f64,
    /// Drawn radius of a pin at rest, mm. Default 0.85.
    pub pin_radius_mm: f64,
    /// Relative growth of a pin's drawn radius per mm of indentation (closer to the lens),
    /// 1/mm. Default 0.2.
    pub pin_growth_per_mm: f64,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            image_size_px: 128,
            field_radius_mm: 19.0,
            pin_radius_mm: 0.85,
            pin_growth_per_mm: 0.2,
        }
    }
}

/// Sensor noise, applied only when an image is rendered with a seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// Probability that a pixel inside the mask is flipped. Default 0.002.
    pub pixel_flip_probability: f64,
    /// Standard deviation of a pin's relative radius jitter. Default 0.05.
    pub pin_radius_jitter: f64,
    /// Largest image shift in x and y, as a fraction of the image side (uniform). Default 0.025.
    pub max_shift_fraction: f64,
    /// Probability that a pin is not drawn. Default 0.01.
    pub pin_drop_probability: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            pixel_flip_probability: 0.002,
            pin_radius_jitter: 0.05,
            max_shift_fraction: 0.025,
            pin_drop_probability: 0.01,
        }
    }
}

/// Every constant of the simulated TacTip. `Default` is the documented sensor.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    pub geometry: GeometryConfig,
    pub contact: ContactConfig,
    pub skin: SkinConfig,
    pub friction: FrictionConfig,
    pub settle: SettleConfig,
    pub render: RenderConfig,
    pub noise: NoiseConfig,
}

fn positive(field: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(SimError::invalid(
            field,
            format!("must be finite and > 0, got {v}"),
        ))
    }
}

fn non_negative(field: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(SimError::invalid(
            field,
            format!("must be finite and ≥ 0, got {v}"),
        ))
    }
}

fn probability(field: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() && (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(SimError::invalid(
            field,
            format!("must be in [0, 1], got {v}"),
        ))
    }
}

impl SensorConfig {
    /// Check every field; the error names the first bad one (`contact.depth_mm`, ...).
    pub fn validate(&self) -> Result<(), SimError> {
        let g = &self.geometry;
        positive("geometry.dome_radius_mm", g.dome_radius_mm)?;
        positive("geometry.pin_spacing_mm", g.pin_spacing_mm)?;
        let outer = g.pin_rings as f64 * g.pin_spacing_mm;
        if outer >= g.dome_radius_mm {
            return Err(SimError::invalid(
                "geometry.pin_rings",
                format!(
                    "the outer ring ({} rings × {} mm = {outer} mm) must lie inside the dome radius {} mm",
                    g.pin_rings, g.pin_spacing_mm, g.dome_radius_mm
                ),
            ));
        }
        if g.pin_rings > 40 {
            return Err(SimError::invalid(
                "geometry.pin_rings",
                format!("at most 40 rings, got {}", g.pin_rings),
            ));
        }
        let c = &self.contact;
        positive("contact.depth_mm", c.depth_mm)?;
        if c.depth_mm >= g.dome_radius_mm {
            return Err(SimError::invalid(
                "contact.depth_mm",
                format!(
                    "must be below the dome radius {} mm, got {}",
                    g.dome_radius_mm, c.depth_mm
                ),
            ));
        }
        positive("contact.edge_width_mm", c.edge_width_mm)?;
        non_negative("contact.push_n", c.push_n)?;
        non_negative("contact.push_window_mm", c.push_window_mm)?;
        if c.press_increments == 0 {
            return Err(SimError::invalid(
                "contact.press_increments",
                "must be ≥ 1, got 0",
            ));
        }
        let s = &self.skin;
        positive(
            "skin.anchor_stiffness_n_per_mm",
            s.anchor_stiffness_n_per_mm,
        )?;
        non_negative(
            "skin.neighbour_stiffness_n_per_mm",
            s.neighbour_stiffness_n_per_mm,
        )?;
        positive("skin.pin_mass", s.pin_mass)?;
        non_negative("skin.damping_per_s", s.damping_per_s)?;
        positive("skin.dt_s", s.dt_s)?;
        let f = &self.friction;
        non_negative("friction.mu", f.mu)?;
        non_negative(
            "friction.normal_stiffness_n_per_mm",
            f.normal_stiffness_n_per_mm,
        )?;
        positive(
            "friction.tangential_stiffness_n_per_mm",
            f.tangential_stiffness_n_per_mm,
        )?;
        let st = &self.settle;
        positive(
            "settle.kinetic_energy_tolerance",
            st.kinetic_energy_tolerance,
        )?;
        if st.max_steps == 0 {
            return Err(SimError::invalid("settle.max_steps", "must be ≥ 1, got 0"));
        }
        positive("settle.substep_mm", st.substep_mm)?;
        if st.substep_max_steps == 0 {
            return Err(SimError::invalid(
                "settle.substep_max_steps",
                "must be ≥ 1, got 0",
            ));
        }
        let r = &self.render;
        if !(8..=4096).contains(&r.image_size_px) {
            return Err(SimError::invalid(
                "render.image_size_px",
                format!("must be in [8, 4096], got {}", r.image_size_px),
            ));
        }
        positive("render.field_radius_mm", r.field_radius_mm)?;
        positive("render.pin_radius_mm", r.pin_radius_mm)?;
        non_negative("render.pin_growth_per_mm", r.pin_growth_per_mm)?;
        let n = &self.noise;
        probability("noise.pixel_flip_probability", n.pixel_flip_probability)?;
        non_negative("noise.pin_radius_jitter", n.pin_radius_jitter)?;
        if !(n.max_shift_fraction.is_finite() && (0.0..0.5).contains(&n.max_shift_fraction)) {
            return Err(SimError::invalid(
                "noise.max_shift_fraction",
                format!("must be in [0, 0.5), got {}", n.max_shift_fraction),
            ));
        }
        probability("noise.pin_drop_probability", n.pin_drop_probability)?;
        Ok(())
    }

    /// Number of pins on the lattice.
    pub fn pin_count(&self) -> usize {
        let n = self.geometry.pin_rings;
        1 + 3 * n * (n + 1)
    }
}

/// The whole simulator config file: the sensor and the dataset ranges.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub sensor: SensorConfig,
    pub dataset: DatasetConfig,
}

impl SimConfig {
    /// Parse TOML text; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, SimError> {
        let cfg: SimConfig = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
            SimError::ConfigParse {
                path: origin.to_string(),
                line,
                message: e.message().trim().replace('\n', " "),
            }
        })?;
        cfg.validate().map_err(|e| SimError::InConfigFile {
            path: origin.to_string(),
            source: Box::new(e),
        })?;
        Ok(cfg)
    }

    /// Read and validate a TOML config file.
    pub fn from_toml_file(path: &Path) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimError::Io {
            path: path.display().to_string(),
            source: e,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Validate the sensor and the dataset ranges.
    pub fn validate(&self) -> Result<(), SimError> {
        self.sensor.validate()?;
        self.dataset.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_has_127_pins() {
        let c = SensorConfig::default();
        c.validate().unwrap();
        assert_eq!(c.pin_count(), 127);
    }

    #[test]
    fn shipped_default_file_equals_default() {
        let text = include_str!("../../configs/sim-default.toml");
        let cfg = SimConfig::from_toml_str(text, "configs/sim-default.toml").unwrap();
        assert_eq!(cfg, SimConfig::default());
    }

    #[test]
    fn unknown_field_is_named() {
        let e = SimConfig::from_toml_str("[sensor.contact]\ndepht_mm = 2.0\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("depht_mm") && e.contains("x.toml"), "{e}");
        assert!(!e.contains('\n'));
    }

    #[test]
    fn depth_beyond_dome_is_named() {
        let e = SimConfig::from_toml_str("[sensor.contact]\ndepth_mm = 20.0\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("contact.depth_mm"), "{e}");
    }

    #[test]
    fn negative_size_is_named() {
        let e = SimConfig::from_toml_str("[sensor.render]\npin_radius_mm = -1.0\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("render.pin_radius_mm"), "{e}");
    }
}

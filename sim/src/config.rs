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
    /// Length `L` of a pin from the membrane to its white tip (the marker the camera sees),
    /// along the membrane's inward normal, mm. Tilting pins turn the membrane's bending into
    /// marker motion. Default 3.
    pub pin_length_mm: f64,
}

impl Default for GeometryConfig {
    fn default() -> Self {
        Self {
            dome_radius_mm: 20.0,
            pin_rings: 6,
            pin_spacing_mm: 2.8,
            pin_length_mm: 3.0,
        }
    }
}

/// How the dome meets the object: the membrane's shape under the press.
///
/// The membrane is the dome `z_s(r) = sqrt(R² − r²)` (sensor-base frame, z towards the
/// object) flattened to the object's top `z = R − h` wherever the dome would pass through
/// it, and draped back to the free dome across the object's edge over `bending_length_mm`.
/// Its indentation `δ = z_s − z_m` is `max(0, h − (R − z_s))` over the object, falling to 0
/// over the bending length on the free side (a smoothstep of the contour's signed distance).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContactConfig {
    /// Nominal press depth `h` of the dome apex below the object surface, mm; must be below
    /// the dome radius. Servo runs press to it; datasets draw theirs from
    /// `dataset.depth_range_mm`. Default 3 (contact radius ≈ 10.5 mm).
    pub depth_mm: f64,
    /// Distance beyond the object's edge over which the membrane bends back from the object's
    /// top to the free dome (the drape), mm. Default 3.
    pub bending_length_mm: f64,
    /// In-plane force pushing a pin down the slope of the indentation field, per unit slope
    /// (`F = −push_n · ∇δ`), N. This spreads pins away from the pressed region. Default 0.45.
    pub push_n: f64,
    /// Half-width of the window over which the membrane's slopes are averaged, for the push
    /// and the pins' tilt (anti-aliasing against the 2.8 mm lattice, and the membrane's own
    /// stiffness at the rim of the contact; 0 = the slope at the pin), mm. Default 0.7 (a
    /// quarter of the pin spacing).
    pub slope_window_mm: f64,
    /// Pressing many steps: the depth is reached in this many equal increments, each
    /// settled, so that pins join the contact in order, as a real tap does. Default 2.
    pub press_increments: usize,
}

impl Default for ContactConfig {
    fn default() -> Self {
        Self {
            depth_mm: 3.0,
            bending_length_mm: 3.0,
            push_n: 0.45,
            slope_window_mm: 0.7,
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

/// Coulomb friction between pins in contact and the object, with static and kinetic
/// coefficients.
///
/// Each pin in contact holds a stick point on the object, joined to the pin by a tangential
/// spring of force `f`; `N = normal_stiffness · δ`. A **stuck** pin holds while `|f| ≤ μ_s·N`;
/// past that it breaks loose (a *release*) and **slides**: the stick point is dragged so the
/// force sits at `μ_k·N`, a drop of `(μ_s − μ_k)·N` that the neighbour springs pass on. A
/// sliding pin sticks again as soon as the spring no longer pulls past `μ_k·N` (its slip has
/// stopped: at the latest when the motion pauses and the skin settles). With
/// `mu_static` unset, `μ_s = μ_k = mu`: steady partial slip and never a release, the
/// simulator's behaviour before the split (same images, byte for byte).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrictionConfig {
    /// Kinetic friction coefficient μ_k (dimensionless, ≥ 0), and the static one too when
    /// `mu_static` is unset. Default 0.5.
    pub mu: f64,
    /// Static friction coefficient μ_s ≥ `mu` (dimensionless). Unset (the default): equal
    /// to `mu`, no stick-slip.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mu_static: Option<f64>,
    /// A *release event* is a motion in which more than this share of the pins in contact
    /// broke static friction (stuck → sliding with μ_s > μ_k), in (0, 1]. Default 0.1.
    /// Bookkeeping only: it changes no image.
    #[serde(skip_serializing_if = "FrictionConfig::is_default_share")]
    pub release_share: f64,
    /// Normal load per mm of indentation, N/mm. Default 0.5.
    pub normal_stiffness_n_per_mm: f64,
    /// Tangential (stick) stiffness between a pin and its stick point, N/mm. Default 2.
    pub tangential_stiffness_n_per_mm: f64,
}

impl FrictionConfig {
    /// The default `release_share`.
    pub const DEFAULT_RELEASE_SHARE: f64 = 0.1;

    fn is_default_share(v: &f64) -> bool {
        *v == Self::DEFAULT_RELEASE_SHARE
    }

    /// μ_s: `mu_static`, or `mu` when unset.
    pub fn mu_static(&self) -> f64 {
        self.mu_static.unwrap_or(self.mu)
    }

    /// Whether μ_s > μ_k (releases can happen).
    pub fn has_stick_slip(&self) -> bool {
        self.mu_static() > self.mu
    }
}

impl Default for FrictionConfig {
    fn default() -> Self {
        Self {
            mu: 0.5,
            mu_static: None,
            release_share: Self::DEFAULT_RELEASE_SHARE,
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

/// The camera: a pinhole on the dome's axis below the sensor base, looking at the pin tips;
/// markers drawn as white discs on black inside a circular mask.
///
/// A tip at height `t_z` above the base images at `K · t_xy / (t_z + camera_distance_mm)`,
/// with `K` chosen so the outer ring at rest images at its projected radius (the rest image
/// keeps the lattice's extent), and with radius
/// `pin_radius_mm · (t_z⁰ + camera_distance_mm) / (t_z + camera_distance_mm)`, where `t_z⁰`
/// is the centre tip's rest height: the centre marker at rest has `pin_radius_mm`, a marker
/// pressed towards the camera looks larger.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderConfig {
    /// Image side, px. Default 128.
    pub image_size_px: u32,
    /// Radius of the field of view (the circular mask fills the image), mm. Default 19.
    pub field_radius_mm: f64,
    /// Drawn radius of the centre marker at rest, mm. Default 0.85.
    pub pin_radius_mm: f64,
    /// Distance of the pinhole below the sensor base (the dome's flat side), mm. Smaller is
    /// a wider-angle view: stronger perspective, more growth of pressed markers. Default 40.
    pub camera_distance_mm: f64,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            image_size_px: 128,
            field_radius_mm: 19.0,
            pin_radius_mm: 0.85,
            camera_distance_mm: 40.0,
        }
    }
}

/// Sensor noise, split by where it comes from.
///
/// - **Per sensor** (manufacture): every marker's image position and size differ a little
///   from the ideal lattice, drawn once from `sensor_seed` when the sensor is built; every
///   image of one dataset, and of one servo run, comes from the same sensor. Always applied.
/// - **Per frame** (the camera): Gaussian noise on the image before the threshold, so pixels
///   on a marker's boundary flicker, and rare flipped pixels. Applied to seeded renders only.
/// - **Slow drift** (set `drift_mm = 0` to turn it off): the whole marker pattern wanders by
///   up to `drift_mm` with a period of `drift_period_frames` frames (the camera mount
///   settling, the gel warming), a smooth function of the frame index (a servo run's step, a
///   dataset's sample index). Applied to seeded renders only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// Seed of this sensor instance's manufacturing variation. Default 0.
    pub sensor_seed: u64,
    /// Standard deviation of a marker's fixed offset from its ideal image position, mm
    /// (image plane). Default 0.08.
    pub marker_position_sd_mm: f64,
    /// Standard deviation of a marker's fixed relative size variation. Default 0.05.
    pub marker_radius_sd: f64,
    /// Standard deviation of the camera noise before the threshold, expressed as a shift of
    /// a marker's boundary, px. Default 0.03.
    pub camera_noise_px: f64,
    /// Probability that a pixel inside the mask is flipped (per frame). Default 0.0002.
    pub pixel_flip_probability: f64,
    /// Amplitude of the slow drift of the whole pattern, mm (0 = none). Default 0.15.
    pub drift_mm: f64,
    /// Period of the slow drift, frames. Default 400 (200 mm of sliding at 0.5 mm steps).
    pub drift_period_frames: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            sensor_seed: 0,
            marker_position_sd_mm: 0.08,
            marker_radius_sd: 0.05,
            camera_noise_px: 0.03,
            pixel_flip_probability: 0.0002,
            drift_mm: 0.15,
            drift_period_frames: 400.0,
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
    /// The stimulus' top surface (a property of the object, kept with the sensor so every
    /// path that builds one sees it). Absent from serialised configs while flat.
    #[serde(skip_serializing_if = "SurfaceConfig::is_flat")]
    pub surface: SurfaceConfig,
}

/// The object's top surface under the sensor: a tilt and a height profile along the contour.
/// The robot's height stays fixed (as on the lab's arm), so the press depth at a pose is the
/// commanded depth plus the surface's height there, `h = h₀ + z(p)`, with
/// `z(p) = tan(tilt)·(p − c)·(cos az, sin az) + A_w·sin(2π s/λ_w) + A_r·sin(2π s/λ_r)`:
/// `c` the centre of the object's bounding box, `s` the arc length of the contour point
/// closest to `p`. The height is taken at the sensor's centre and sets the depth of the whole
/// contact (the patch is not tilted or ridged under the dome; see `docs/scenarios.md`). Every
/// field 0 (a flat, level object, today's behaviour) by default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SurfaceConfig {
    /// Tilt of the top face against the sensor's base plane, degrees, in [0, 10]. Default 0.
    pub tilt_deg: f64,
    /// Direction (work frame, degrees from +x) in which the tilted face rises. Default 0.
    pub tilt_azimuth_deg: f64,
    /// Low-frequency waviness along the contour: amplitude (half the peak-to-valley), mm,
    /// in [0, 1]. Default 0.
    pub waviness_amplitude_mm: f64,
    /// Waviness wavelength along the contour, mm (> 0). Default 40.
    pub waviness_wavelength_mm: f64,
    /// Print ridges along the contour: amplitude (half the peak-to-valley), mm, in [0, 0.5].
    /// Default 0.
    pub ridge_amplitude_mm: f64,
    /// Ridge spacing along the contour, mm (> 0; a printer's layer height is 0.1–0.3 mm).
    /// Default 0.2.
    pub ridge_spacing_mm: f64,
}

impl Default for SurfaceConfig {
    fn default() -> Self {
        Self {
            tilt_deg: 0.0,
            tilt_azimuth_deg: 0.0,
            waviness_amplitude_mm: 0.0,
            waviness_wavelength_mm: 40.0,
            ridge_amplitude_mm: 0.0,
            ridge_spacing_mm: 0.2,
        }
    }
}

impl SurfaceConfig {
    /// Flat and level: every height 0 (the default).
    pub fn is_flat(&self) -> bool {
        self.tilt_deg == 0.0 && self.waviness_amplitude_mm == 0.0 && self.ridge_amplitude_mm == 0.0
    }

    pub fn validate(&self) -> Result<(), SimError> {
        let range = |field: &str, v: f64, hi: f64| {
            if v.is_finite() && (0.0..=hi).contains(&v) {
                Ok(())
            } else {
                Err(SimError::invalid(
                    field,
                    format!("must be in [0, {hi}], got {v}"),
                ))
            }
        };
        range("surface.tilt_deg", self.tilt_deg, 10.0)?;
        if !self.tilt_azimuth_deg.is_finite() {
            return Err(SimError::invalid(
                "surface.tilt_azimuth_deg",
                format!("must be finite, got {}", self.tilt_azimuth_deg),
            ));
        }
        range(
            "surface.waviness_amplitude_mm",
            self.waviness_amplitude_mm,
            1.0,
        )?;
        positive(
            "surface.waviness_wavelength_mm",
            self.waviness_wavelength_mm,
        )?;
        range("surface.ridge_amplitude_mm", self.ridge_amplitude_mm, 0.5)?;
        positive("surface.ridge_spacing_mm", self.ridge_spacing_mm)
    }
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
        non_negative("geometry.pin_length_mm", g.pin_length_mm)?;
        if g.pin_length_mm >= 0.5 * g.dome_radius_mm {
            return Err(SimError::invalid(
                "geometry.pin_length_mm",
                format!(
                    "must be below half the dome radius {} mm, got {}",
                    g.dome_radius_mm, g.pin_length_mm
                ),
            ));
        }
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
        positive("contact.bending_length_mm", c.bending_length_mm)?;
        non_negative("contact.push_n", c.push_n)?;
        non_negative("contact.slope_window_mm", c.slope_window_mm)?;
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
        if let Some(ms) = f.mu_static {
            if !(ms.is_finite() && ms >= f.mu) {
                return Err(SimError::invalid(
                    "friction.mu_static",
                    format!(
                        "must be finite and ≥ friction.mu ({}) (static ≥ kinetic), got {ms}",
                        f.mu
                    ),
                ));
            }
        }
        if !(f.release_share.is_finite() && f.release_share > 0.0 && f.release_share <= 1.0) {
            return Err(SimError::invalid(
                "friction.release_share",
                format!("must be in (0, 1], got {}", f.release_share),
            ));
        }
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
        positive("render.camera_distance_mm", r.camera_distance_mm)?;
        let n = &self.noise;
        non_negative("noise.marker_position_sd_mm", n.marker_position_sd_mm)?;
        non_negative("noise.marker_radius_sd", n.marker_radius_sd)?;
        if n.marker_radius_sd > 0.3 {
            return Err(SimError::invalid(
                "noise.marker_radius_sd",
                format!("must be ≤ 0.3, got {}", n.marker_radius_sd),
            ));
        }
        non_negative("noise.camera_noise_px", n.camera_noise_px)?;
        probability("noise.pixel_flip_probability", n.pixel_flip_probability)?;
        non_negative("noise.drift_mm", n.drift_mm)?;
        positive("noise.drift_period_frames", n.drift_period_frames)?;
        self.surface.validate()
    }

    /// Number of pins on the lattice.
    pub fn pin_count(&self) -> usize {
        let n = self.geometry.pin_rings;
        1 + 3 * n * (n + 1)
    }
}

/// Sampling ranges of a dataset (each `[low, high]`, drawn uniformly), the unlabelled
/// nuisances of data collection (shear perturbation, press depth) and opt-in augmentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DatasetConfig {
    /// Labelled edge distance x, mm. Default [−5, 5].
    pub x_range_mm: [f64; 2],
    /// Labelled edge yaw, degrees. Default [−45, 45].
    pub yaw_range_deg: [f64; 2],
    /// Shear perturbation along the sensor's x, mm (unlabelled). Default [−5, 5].
    pub shear_x_range_mm: [f64; 2],
    /// Shear perturbation along the sensor's y, mm (unlabelled). Default [−5, 5].
    pub shear_y_range_mm: [f64; 2],
    /// Shear perturbation of yaw, degrees (unlabelled). Default [−5, 5].
    pub shear_yaw_range_deg: [f64; 2],
    /// Press depth of each sample, mm (unlabelled: recorded in `targets.csv`, not a training
    /// target), as a lab rig's tap depth varies around the nominal 3 mm with the object's
    /// height and registration. The light taps (below ≈ 1.5 mm only 7–20 markers move) are
    /// the genuinely ambiguous images, where a network should be unsure. Each end must lie
    /// in (0, dome radius). Default [0.5, 4.5].
    pub depth_range_mm: [f64; 2],
    /// Render dataset images with the per-frame camera noise of `[sensor.noise]` (the
    /// per-sensor variation is always there). Default true.
    pub noise: bool,
    /// Opt-in training augmentation (off by default; never applied to servo images).
    pub augment: AugmentConfig,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        Self {
            x_range_mm: [-5.0, 5.0],
            yaw_range_deg: [-45.0, 45.0],
            shear_x_range_mm: [-5.0, 5.0],
            shear_y_range_mm: [-5.0, 5.0],
            shear_yaw_range_deg: [-5.0, 5.0],
            depth_range_mm: [0.5, 4.5],
            noise: true,
            augment: AugmentConfig::default(),
        }
    }
}

/// Image augmentation for training data: perturbations no real sensor makes, available to
/// make a network robust to them. Every field 0 (off) by default; drawn per image from the
/// image's seed.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AugmentConfig {
    /// Largest whole-image shift in x and y, as a fraction of the image side (uniform),
    /// in [0, 0.5). Default 0.
    pub max_shift_fraction: f64,
    /// Probability that a marker is not drawn. Default 0.
    pub pin_drop_probability: f64,
    /// Standard deviation of a per-image relative jitter of each marker's radius. Default 0.
    pub pin_radius_jitter: f64,
}

impl AugmentConfig {
    /// Whether any augmentation is on.
    pub fn is_active(&self) -> bool {
        self.max_shift_fraction > 0.0
            || self.pin_drop_probability > 0.0
            || self.pin_radius_jitter > 0.0
    }

    pub fn validate(&self) -> Result<(), SimError> {
        if !(self.max_shift_fraction.is_finite() && (0.0..0.5).contains(&self.max_shift_fraction)) {
            return Err(SimError::invalid(
                "dataset.augment.max_shift_fraction",
                format!("must be in [0, 0.5), got {}", self.max_shift_fraction),
            ));
        }
        probability(
            "dataset.augment.pin_drop_probability",
            self.pin_drop_probability,
        )?;
        non_negative("dataset.augment.pin_radius_jitter", self.pin_radius_jitter)
    }
}

impl DatasetConfig {
    /// Check the ranges and the augmentation; `dome_radius_mm` bounds the press depths.
    pub fn validate(&self, dome_radius_mm: f64) -> Result<(), SimError> {
        for (name, [lo, hi]) in [
            ("dataset.x_range_mm", self.x_range_mm),
            ("dataset.yaw_range_deg", self.yaw_range_deg),
            ("dataset.shear_x_range_mm", self.shear_x_range_mm),
            ("dataset.shear_y_range_mm", self.shear_y_range_mm),
            ("dataset.shear_yaw_range_deg", self.shear_yaw_range_deg),
            ("dataset.depth_range_mm", self.depth_range_mm),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(SimError::invalid(
                    name,
                    format!("must be finite [low, high] with low ≤ high, got [{lo}, {hi}]"),
                ));
            }
        }
        let [lo, hi] = self.depth_range_mm;
        if !(lo > 0.0 && hi < dome_radius_mm) {
            return Err(SimError::invalid(
                "dataset.depth_range_mm",
                format!("must lie in (0, {dome_radius_mm}) mm (the dome radius), got [{lo}, {hi}]"),
            ));
        }
        self.augment.validate()
    }
}

/// The whole simulator config file: the sensor and the dataset ranges.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// The scenario laid under `[sensor]` (`configs/scenarios.toml`). A file that names
    /// none is read as [`crate::Scenario::DEFAULT`] (`lab`); `SimConfig::default()` is the
    /// library's plain defaults (`ideal`'s values) with no scenario recorded.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scenario: Option<crate::Scenario>,
    pub sensor: SensorConfig,
    pub dataset: DatasetConfig,
}

impl SimConfig {
    /// Parse TOML text; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, SimError> {
        Self::from_toml_str_in(text, origin, None)
    }

    /// [`Self::from_toml_str`] with `scenario` (a `--scenario` flag) replacing the file's
    /// `scenario` key; the scenario's values are laid under the file's `[sensor]` keys.
    pub fn from_toml_str_in(
        text: &str,
        origin: &str,
        scenario: Option<crate::Scenario>,
    ) -> Result<Self, SimError> {
        if let Ok(mut table) = toml::from_str::<toml::Table>(text) {
            if let Some(s) = scenario {
                table.insert("scenario".into(), toml::Value::String(s.as_str().into()));
            }
            let in_file = |e: SimError| SimError::InConfigFile {
                path: origin.to_string(),
                source: Box::new(e),
            };
            crate::scenario::resolve_in(&mut table).map_err(in_file)?;
            let laid = toml::Value::Table(table).try_into::<SimConfig>();
            match laid {
                Ok(cfg) => {
                    cfg.validate().map_err(in_file)?;
                    return Ok(cfg);
                }
                // The text alone parses: the error is in what the scenario laid under it.
                Err(e) if toml::from_str::<SimConfig>(text).is_ok() => {
                    return Err(SimError::ConfigParse {
                        path: origin.to_string(),
                        line: None,
                        message: e.message().trim().replace('\n', " "),
                    })
                }
                Err(_) => {}
            }
        }
        // Not valid TOML, or not a valid config: parse the text itself for an error that
        // names the line and key.
        let cfg: SimConfig = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
            let message = e.message().trim().replace('\n', " ");
            SimError::ConfigParse {
                path: origin.to_string(),
                line,
                message: match line.and_then(|l| key_at_line(text, l)) {
                    Some(key) => format!("{key}: {message}"),
                    None => message,
                },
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
        Self::from_toml_file_in(path, None)
    }

    /// [`Self::from_toml_file`] with a scenario replacing the file's (see
    /// [`Self::from_toml_str_in`]).
    pub fn from_toml_file_in(
        path: &Path,
        scenario: Option<crate::Scenario>,
    ) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimError::Io {
            path: path.display().to_string(),
            source: e,
        })?;
        Self::from_toml_str_in(&text, &path.display().to_string(), scenario)
    }

    /// The defaults with `scenario` laid under them.
    pub fn for_scenario(scenario: crate::Scenario) -> Result<Self, SimError> {
        Self::from_toml_str_in("", &format!("scenario {scenario}"), Some(scenario))
    }

    /// Validate the sensor and the dataset ranges.
    pub fn validate(&self) -> Result<(), SimError> {
        self.sensor.validate()?;
        self.dataset.validate(self.sensor.geometry.dome_radius_mm)
    }
}

/// The `table.key` that line `line` (1-based) of a TOML text sets: its key under the
/// nearest `[table]` header above it (or the header itself, on a header line). None for a
/// line with neither (a continuation of a multi-line value, say).
fn key_at_line(text: &str, line: usize) -> Option<String> {
    let mut header = String::new();
    for (i, l) in text.lines().enumerate().take(line) {
        let l = l.split('#').next().unwrap_or("").trim();
        let on_it = i + 1 == line;
        if l.starts_with('[') {
            header = l.trim_matches(|c| c == '[' || c == ']').trim().to_string();
            if on_it {
                return (!header.is_empty()).then(|| header.clone());
            }
        } else if on_it {
            let key = l.split_once('=')?.0.trim().trim_matches('"');
            if key.is_empty() {
                return None;
            }
            return Some(if header.is_empty() {
                key.to_string()
            } else {
                format!("{header}.{key}")
            });
        }
    }
    None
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
        assert_eq!(cfg.scenario, Some(crate::Scenario::Ideal));
        assert_eq!(cfg.sensor, SimConfig::default().sensor);
        assert_eq!(cfg.dataset, SimConfig::default().dataset);
    }

    #[test]
    fn a_file_that_names_no_scenario_is_read_under_the_default_one() {
        let cfg = SimConfig::from_toml_str("[sensor.contact]\ndepth_mm = 2.0\n", "x.toml").unwrap();
        assert_eq!(cfg.scenario, Some(crate::Scenario::DEFAULT));
        assert_eq!(cfg.sensor.contact.depth_mm, 2.0);
        let lab = SimConfig::for_scenario(crate::Scenario::DEFAULT).unwrap();
        assert_eq!(cfg.sensor.friction, lab.sensor.friction);
        assert_eq!(cfg.sensor.surface, lab.sensor.surface);
        assert_ne!(cfg.sensor.friction, SensorConfig::default().friction);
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
    fn toml_errors_name_the_table_key_and_line() {
        let bad = |text: &str| {
            SimConfig::from_toml_str(text, "sim.toml")
                .unwrap_err()
                .to_string()
        };
        let e = bad("[dataset]\nx_range_mm = \"a\"\n");
        assert!(
            e.contains("line 2") && e.contains("dataset.x_range_mm"),
            "{e}"
        );
        let e = bad("# comment\n[sensor.contact]\ndepth_mm = 3.0\nfoo = 1\n");
        assert!(
            e.contains("line 4") && e.contains("sensor.contact.foo"),
            "{e}"
        );
        assert!(!e.contains('\n'), "{e}");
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

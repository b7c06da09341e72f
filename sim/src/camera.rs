//! The transduction: from the membrane and its pins to the markers the camera sees.
//!
//! The markers are the white tips of pins on the inside of the membrane. A pin stands on the
//! membrane along its inward normal, so its tip is `t = p + u − L·n`: the membrane point `p`
//! (height `z_m` from [`crate::contact`]), the skin's in-plane shear `u` (the rapier pin's
//! displacement), and the pin length `L` times the unit outward normal
//! `n = normalize(−∇z_m, 1)`. Where the membrane flattens on the object its pins stand
//! upright (at rest they lean out with the dome), so a pin under the contact moves outwards
//! by about `L·r/R`; in the drape across the object's edge the membrane is steep and its pins
//! lean over the edge, drawing the edge as a line of strongly displaced markers. That tilt is
//! how a TacTip turns a sub-millimetre deformation into a visible marker shift.
//!
//! A pinhole camera on the dome's axis, `camera_distance_mm` below the base, images a tip at
//! `K·t_xy / (t_z + h_c)` with apparent radius `∝ 1 / (t_z + h_c)` (see
//! [`crate::RenderConfig`]): pressed markers come closer to the camera and look larger.

use crate::config::SensorConfig;
use crate::world::SimWorld;
use nalgebra::{Point2, Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// One marker as the camera sees it: image-plane position (sensor frame, mm at the image's
/// scale: `field_radius_mm` is half the image side) and drawn radius (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Marker {
    pub position_mm: Point2<f64>,
    pub radius_mm: f64,
}

/// The pinhole camera's constants, derived from the sensor config.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Image-plane scale `K`, mm.
    scale: f64,
    /// `pin_radius_mm · (t_z⁰ + h_c)`: the drawn radius times the depth, mm².
    size: f64,
    distance: f64,
    pin_length: f64,
    dome_radius: f64,
}

impl Camera {
    /// The camera for `cfg`, with `K` set so that the outer ring at rest (radius `r_out`)
    /// images at `r_out`.
    pub fn new(cfg: &SensorConfig) -> Self {
        let r = cfg.geometry.dome_radius_mm;
        let l = cfg.geometry.pin_length_mm;
        let hc = cfg.render.camera_distance_mm;
        let r_out = cfg.geometry.pin_rings as f64 * cfg.geometry.pin_spacing_mm;
        let z_out = (r * r - r_out * r_out).sqrt();
        // A rest tip lies on the sphere of radius R − L: t = p·(1 − L/R).
        let shrink = 1.0 - l / r;
        Self {
            scale: (z_out * shrink + hc) / shrink,
            size: cfg.render.pin_radius_mm * (r - l + hc),
            distance: hc,
            pin_length: l,
            dome_radius: r,
        }
    }

    /// The tip of a pin whose rest anchor (projected) is `rest`, displaced in the plane to
    /// `position`, on a membrane indented by `indentation` with slope `slope` (= ∇δ).
    pub fn tip(
        &self,
        rest: Point2<f64>,
        position: Point2<f64>,
        indentation: f64,
        slope: Vector2<f64>,
    ) -> Vector3<f64> {
        let r2 = rest.coords.norm_squared();
        let z_s = (self.dome_radius * self.dome_radius - r2).max(1e-9).sqrt();
        // ∇z_m = ∇z_s − ∇δ, with ∇z_s = −q / z_s.
        let grad = -rest.coords / z_s - slope;
        let n = Vector3::new(-grad.x, -grad.y, 1.0).normalize();
        Vector3::new(
            position.x - self.pin_length * n.x,
            position.y - self.pin_length * n.y,
            z_s - indentation - self.pin_length * n.z,
        )
    }

    /// Where the camera images `tip`, and its drawn radius.
    pub fn project(&self, tip: Vector3<f64>) -> Marker {
        let depth = (tip.z + self.distance).max(1e-6);
        Marker {
            position_mm: Point2::new(self.scale * tip.x / depth, self.scale * tip.y / depth),
            radius_mm: self.size / depth,
        }
    }
}

/// One sensor instance's manufacturing variation: a fixed image-plane offset and relative
/// size per marker, drawn from `noise.sensor_seed`.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorInstance {
    pub offsets_mm: Vec<Vector2<f64>>,
    pub scales: Vec<f64>,
}

impl SensorInstance {
    /// The variation of `pins` markers for `cfg` (one ChaCha8 stream, three normal draws per
    /// marker in lattice order).
    pub fn draw(cfg: &SensorConfig, pins: usize) -> Self {
        let n = &cfg.noise;
        let mut rng = ChaCha8Rng::seed_from_u64(n.sensor_seed);
        let mut offsets_mm = Vec::with_capacity(pins);
        let mut scales = Vec::with_capacity(pins);
        for _ in 0..pins {
            let (a, b, c): (f64, f64, f64) = (
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
            );
            offsets_mm.push(Vector2::new(a, b) * n.marker_position_sd_mm);
            scales.push((1.0 + n.marker_radius_sd * c).clamp(0.5, 1.5));
        }
        Self { offsets_mm, scales }
    }
}

/// The markers of `world` as the camera sees them now, in lattice order, with this sensor's
/// manufacturing variation.
pub fn markers(world: &SimWorld) -> Vec<Marker> {
    world
        .positions()
        .into_iter()
        .enumerate()
        .map(|(i, p)| {
            let c = &world.contact[i];
            let tip = world
                .camera
                .tip(world.rest[i], p, c.indentation_mm, c.slope);
            let m = world.camera.project(tip);
            Marker {
                position_mm: m.position_mm + world.instance.offsets_mm[i],
                radius_mm: m.radius_mm * world.instance.scales[i],
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ideal() -> SensorConfig {
        let mut c = SensorConfig::default();
        c.noise.marker_position_sd_mm = 0.0;
        c.noise.marker_radius_sd = 0.0;
        c
    }

    #[test]
    fn rest_markers_keep_the_lattice_extent_and_the_centre_size() {
        let cfg = ideal();
        let cam = Camera::new(&cfg);
        let (rest, _) = crate::world::hex_lattice(6, 2.8);
        let at_rest = |q: Point2<f64>| cam.project(cam.tip(q, q, 0.0, Vector2::zeros()));
        let centre = at_rest(rest[0]);
        assert!(centre.position_mm.coords.norm() < 1e-12);
        assert!((centre.radius_mm - 0.85).abs() < 1e-12);
        let outer = rest.last().copied().unwrap();
        let m = at_rest(outer);
        assert!((m.position_mm.coords.norm() - outer.coords.norm()).abs() < 1e-9);
        // The rim is nearer the camera than the apex: it looks larger.
        assert!(m.radius_mm > centre.radius_mm);
        // Images of rest tips are radial: same direction as the anchor.
        let q = rest[40];
        let p = at_rest(q).position_mm;
        assert!((p.coords.normalize() - q.coords.normalize()).norm() < 1e-12);
    }

    #[test]
    fn a_flattened_pin_stands_upright_and_moves_out_by_about_l_r_over_r() {
        let cfg = ideal();
        let cam = Camera::new(&cfg);
        let q = Point2::new(6.0, 0.0);
        let r = 20.0f64;
        let z_s = (r * r - 36.0).sqrt();
        // Flat membrane: ∇δ = ∇z_s, so ∇z_m = 0 and n = (0, 0, 1).
        let slope = -q.coords / z_s;
        let rest_tip = cam.tip(q, q, 0.0, Vector2::zeros());
        let flat_tip = cam.tip(q, q, 1.0, slope);
        assert!((flat_tip.x - 6.0).abs() < 1e-12 && flat_tip.y.abs() < 1e-12);
        let shift = flat_tip.x - rest_tip.x;
        assert!((shift - 3.0 * 6.0 / 20.0).abs() < 1e-9, "{shift}");
        // Pressed 1 mm towards the camera: the marker looks larger.
        assert!(cam.project(flat_tip).radius_mm > cam.project(rest_tip).radius_mm);
    }

    #[test]
    fn one_sensor_instance_per_seed() {
        let mut cfg = SensorConfig::default();
        let a = SensorInstance::draw(&cfg, 127);
        assert_eq!(a, SensorInstance::draw(&cfg, 127));
        cfg.noise.sensor_seed = 1;
        let b = SensorInstance::draw(&cfg, 127);
        assert_ne!(a, b);
        let sd = (a.offsets_mm.iter().map(|o| o.norm_squared()).sum::<f64>() / 254.0).sqrt();
        assert!((sd - 0.08).abs() < 0.02, "{sd}");
    }
}

//! The contact field: where the dome presses the object, how deep, and which way that pushes
//! each pin; plus carrying the object (and the pins' stick points on it) through the base's
//! frame when the base moves.
//!
//! The indentation is evaluated at each pin's *rest anchor* (its point on the skin), not at
//! the pin's displaced position: the displacements (< 1 mm) are small against the contact
//! radius (≈ 10 mm), and it means the contour is queried once per base motion instead of
//! once per physics step — the cost that decides the simulator's speed.

use crate::world::SimWorld;
use nalgebra::{Isometry2, Point2, Vector2};
use shapes::Pose2;

/// Smoothstep edge weight across the contour: 1 well inside (sd ≤ −w/2), 0 well outside
/// (sd ≥ w/2). Returns `(g, dg/dsd)`.
pub fn edge_weight(sd: f64, width: f64) -> (f64, f64) {
    let t = (0.5 - sd / width).clamp(0.0, 1.0);
    let g = t * t * (3.0 - 2.0 * t);
    let dg = if t > 0.0 && t < 1.0 {
        -6.0 * t * (1.0 - t) / width
    } else {
        0.0
    };
    (g, dg)
}

/// Dome indentation at radius `r` from the apex pressed to depth `h` (mm), with its radial
/// derivative `dδ/dr`; zero outside the contact cap.
pub fn dome_indentation(r: f64, h: f64, radius: f64) -> (f64, f64) {
    if h <= 0.0 || r >= radius {
        return (0.0, 0.0);
    }
    let s = (radius * radius - r * r).sqrt();
    let d = h - (radius - s);
    if d > 0.0 {
        (d, -r / s)
    } else {
        (0.0, 0.0)
    }
}

/// Recompute every pin's indentation and push force for the world's current base pose and
/// depth; start a stick point (at the pin's current position) for a pin that has just come
/// into contact, and drop it for one that has left.
pub fn update_contact(world: &mut SimWorld) {
    let radius = world.config.geometry.dome_radius_mm;
    let width = world.config.contact.edge_width_mm;
    let push_n = world.config.contact.push_n;
    let window = world.config.contact.push_window_mm;
    let band = 0.5 * width + window;
    let h = world.depth_mm;
    let iso = world.base.isometry();
    let rot_inv = iso.rotation.inverse();
    for i in 0..world.rest.len() {
        let q = world.rest[i];
        let r = q.coords.norm();
        let (dome, ddome) = dome_indentation(r, h, radius);
        let c = &mut world.contact[i];
        if dome <= 0.0 {
            c.indentation_mm = 0.0;
            c.push = Vector2::zeros();
            c.stick = None;
            continue;
        }
        // Signed distance of the anchor from the edge, queried only when it may lie in the
        // edge band; otherwise the cached value still decides g ∈ {0, 1} exactly.
        let (sd, fresh) = match c.cached_sd {
            Some((sd, slack)) if sd.abs() - slack >= band => (sd, false),
            _ => {
                let sd = world.object.signed_distance(iso * q);
                c.cached_sd = Some((sd, 0.0));
                (sd, true)
            }
        };
        let (g, dg_point) = edge_weight(sd, width);
        let delta = dome * g;
        // The push uses the edge slope averaged over ±window across the edge (a box
        // filter): a 1 mm band is narrower than the 2.8 mm lattice, and without this the
        // push would hinge on whether a pin happens to sit inside the band.
        let dg = if window > 0.0 {
            (edge_weight(sd + window, width).0 - edge_weight(sd - window, width).0) / (2.0 * window)
        } else {
            dg_point
        };
        let mut grad = if r > 0.0 {
            q.coords * (g * ddome / r)
        } else {
            Vector2::zeros()
        };
        if dg != 0.0 {
            debug_assert!(fresh);
            let n_world = world.object.closest(iso * q).normal;
            grad += (rot_inv * n_world) * (dome * dg);
        }
        c.indentation_mm = delta;
        c.push = -grad * push_n;
        if delta > 0.0 {
            if c.stick.is_none() {
                let t = world.bodies[world.handles[i]].translation();
                c.stick = Some(Point2::new(t.x as f64, t.y as f64));
            }
        } else {
            c.stick = None;
        }
    }
}

/// Move the base to `to` (world pose). Rest anchors and pins stay put in the base's frame;
/// the object, and with it every stick point, moves by the inverse motion.
pub fn move_base(world: &mut SimWorld, to: Pose2) {
    let from = world.base;
    // Object-fixed points: sensor(from) coordinates → sensor(to) coordinates.
    let t: Isometry2<f64> = to.isometry().inverse() * from.isometry();
    let dt = (to.position() - from.position()).norm();
    let dyaw = shapes::wrap_deg(to.yaw_deg - from.yaw_deg)
        .to_radians()
        .abs();
    for (c, q) in world.contact.iter_mut().zip(&world.rest) {
        if let Some(s) = c.stick.as_mut() {
            *s = t * *s;
        }
        if let Some((_, slack)) = c.cached_sd.as_mut() {
            *slack += dt + dyaw * q.coords.norm() + 1e-12;
        }
    }
    world.base = to;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SensorConfig;
    use shapes::{Contour, EdgePose};
    use std::sync::Arc;

    /// The signed-distance cache must be transparent: after many small base motions the
    /// indentation and push of every pin equal those computed from scratch at the final pose.
    #[test]
    fn cached_contact_field_equals_a_fresh_one() {
        let object: Arc<dyn Contour> = shapes::builtin("clover").expect("clover");
        let b = object.point_at(30.0);
        let start = Pose2::from_edge(&b, EdgePose::new(-2.0, 10.0));
        let mut w = SimWorld::new(SensorConfig::default(), object.clone(), start);
        w.depth_mm = 3.0;
        update_contact(&mut w);
        let mut pose = start;
        for k in 0..40 {
            pose = pose.compose(&Pose2::new(0.05 * (k % 3) as f64, 0.2, 0.3));
            move_base(&mut w, pose);
            update_contact(&mut w);
        }
        let mut fresh = SimWorld::new(SensorConfig::default(), object, pose);
        fresh.depth_mm = 3.0;
        update_contact(&mut fresh);
        let queried = w.contact.iter().filter(|c| c.cached_sd.is_some()).count();
        assert!(queried > 20);
        for (a, f) in w.contact.iter().zip(&fresh.contact) {
            assert_eq!(a.indentation_mm, f.indentation_mm);
            assert!(
                (a.push - f.push).norm() < 1e-12,
                "{:?} vs {:?}",
                a.push,
                f.push
            );
        }
    }

    #[test]
    fn edge_weight_is_a_smoothstep_across_the_band() {
        assert_eq!(edge_weight(-0.5, 1.0), (1.0, 0.0));
        assert_eq!(edge_weight(0.5, 1.0), (0.0, 0.0));
        let (g, dg) = edge_weight(0.0, 1.0);
        assert!((g - 0.5).abs() < 1e-12 && (dg + 1.5).abs() < 1e-12);
        let (d, dd) = dome_indentation(0.0, 3.0, 20.0);
        assert!((d - 3.0).abs() < 1e-12 && dd == 0.0);
        // Contact radius sqrt(R² − (R − h)²) ≈ 10.54 mm for R = 20, h = 3.
        assert!(dome_indentation(10.5, 3.0, 20.0).0 > 0.0);
        assert_eq!(dome_indentation(10.6, 3.0, 20.0).0, 0.0);
    }
}

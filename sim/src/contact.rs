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

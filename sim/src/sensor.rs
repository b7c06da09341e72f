//! The sensor API that the servo loop and data generation both drive: place, press, slide in
//! contact, lift, render; plus the pins' states and the true edge-relative pose.

use crate::camera::{markers, Marker};
use crate::config::{AugmentConfig, SensorConfig};
use crate::contact::{move_base, update_contact};
use crate::error::SimError;
use crate::render::{render_markers, Frame};
use crate::step::{settle, SettleReport};
use crate::surface::SurfaceHeight;
use crate::world::{Releases, SimWorld};
use image::GrayImage;
use nalgebra::{Point2, Vector2};
use shapes::{Contour, EdgePose, Pose2};
use std::sync::Arc;

/// One pin's state, in the sensor frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinState {
    /// Rest anchor on the sensor base, mm.
    pub rest_mm: Point2<f64>,
    /// Current position, mm.
    pub position_mm: Point2<f64>,
    /// Current velocity, mm/s (relaxation time).
    pub velocity_mm_per_s: Vector2<f64>,
    /// Indentation of the membrane at the pin, mm (0 off the contact and beyond the drape).
    pub indentation_mm: f64,
    /// Depth of the pin's contact with the object, mm (0 in the drape and off the contact).
    pub load_mm: f64,
    /// The pin's stick point on the object while in contact, mm.
    pub stick_mm: Option<Point2<f64>>,
}

impl PinState {
    /// Displacement from rest, mm.
    pub fn displacement_mm(&self) -> Vector2<f64> {
        self.position_mm - self.rest_mm
    }
}

/// A simulated TacTip over one object.
#[derive(Debug)]
pub struct TactileSensor {
    world: SimWorld,
    pressed: bool,
    /// The surface height the robot's height is set from, mm (0: the nominal plane; see
    /// [`Self::set_height_datum`]).
    datum_mm: f64,
}

fn check_pose(what: &'static str, p: &Pose2) -> Result<(), SimError> {
    if p.is_finite() {
        Ok(())
    } else {
        Err(SimError::NonFinitePose {
            what,
            x: p.x_mm,
            y: p.y_mm,
            yaw: p.yaw_deg,
        })
    }
}

impl TactileSensor {
    /// A sensor over `object`, lifted, at the world origin.
    pub fn new(config: &SensorConfig, object: Arc<dyn Contour>) -> Result<Self, SimError> {
        config.validate()?;
        Ok(Self {
            world: SimWorld::new(config.clone(), object, Pose2::new(0.0, 0.0, 0.0)),
            pressed: false,
            datum_mm: 0.0,
        })
    }

    pub fn config(&self) -> &SensorConfig {
        &self.world.config
    }

    pub fn object(&self) -> &Arc<dyn Contour> {
        &self.world.object
    }

    /// The plain-data world (read-only), for inspection and benchmarks.
    pub fn world(&self) -> &SimWorld {
        &self.world
    }

    /// Move the lifted sensor to `pose` (world frame): pins at rest, no contact. A
    /// non-finite pose is ignored (the sensor stays where it was); use [`Self::try_place`]
    /// to get the error.
    pub fn place(&mut self, pose: Pose2) {
        let _ = self.try_place(pose);
    }

    /// [`Self::place`], reporting a non-finite pose.
    pub fn try_place(&mut self, pose: Pose2) -> Result<(), SimError> {
        check_pose("place", &pose)?;
        self.world.base = pose;
        self.world.reset_pins();
        self.pressed = false;
        Ok(())
    }

    /// Press the dome down to the configured nominal depth `contact.depth_mm`.
    pub fn press(&mut self) -> Result<SettleReport, SimError> {
        self.press_to(self.world.config.contact.depth_mm)
    }

    /// Press the dome to `depth_mm` (in `contact.press_increments` settled increments from
    /// the current depth) at the current pose. The depth must be in (0, dome radius).
    pub fn press_to(&mut self, depth_mm: f64) -> Result<SettleReport, SimError> {
        let radius = self.world.config.geometry.dome_radius_mm;
        if !(depth_mm.is_finite() && depth_mm > 0.0 && depth_mm < radius) {
            return Err(SimError::invalid(
                "press depth",
                format!("must lie in (0, {radius}) mm, got {depth_mm}"),
            ));
        }
        let n = self.world.config.contact.press_increments;
        let cap = self.world.config.settle.max_steps;
        let from = if self.pressed {
            self.world.press_mm
        } else {
            0.0
        };
        let start = if self.pressed && from == depth_mm {
            n
        } else {
            1
        };
        let mut report = SettleReport::default();
        for k in start..=n {
            self.world.press_mm = from + (depth_mm - from) * k as f64 / n as f64;
            self.follow_surface();
            update_contact(&mut self.world);
            report = report.then(settle(&mut self.world, cap)?);
        }
        self.world.restick();
        self.pressed = true;
        Ok(report)
    }

    /// Set the robot's height from the face at height `z_mm` above the nominal plane (a
    /// tap's spot, as a rig levelled to where it collects does): a commanded depth is then
    /// measured from that height, and the press depth is the commanded one plus the surface's
    /// height minus `z_mm`. 0 (the default): from the nominal plane, as a servo run is. Kept
    /// until set again; takes effect at the next press or motion.
    pub fn set_height_datum(&mut self, z_mm: f64) -> Result<(), SimError> {
        if !z_mm.is_finite() {
            return Err(SimError::invalid(
                "height datum",
                format!("must be finite, got {z_mm}"),
            ));
        }
        self.datum_mm = z_mm;
        Ok(())
    }

    /// Set the press depth from the commanded one and the surface's height under the sensor
    /// now, above the height datum (the robot's height is fixed; the face rises and falls
    /// under it).
    fn follow_surface(&mut self) {
        let w = &mut self.world;
        if w.surface.is_flat() {
            w.depth_mm = w.press_mm;
            return;
        }
        let z = w
            .surface
            .height(w.object.as_ref(), w.base.position())
            .total_mm()
            - self.datum_mm;
        let cap = 0.9 * w.config.geometry.dome_radius_mm;
        w.depth_mm = crate::surface::pressed_depth(w.press_mm, z, cap);
    }

    /// Slide to `pose` (world frame) keeping the current depth, in sub-steps of at most
    /// `settle.substep_mm` (rotation measured at the outer ring), each relaxed for up to
    /// `settle.substep_max_steps` steps, then a full settle. `hit_cap` reports the final
    /// settle. Lifted, this is a plain move (nothing touches).
    pub fn slide_to(&mut self, pose: Pose2) -> Result<SettleReport, SimError> {
        check_pose("slide target", &pose)?;
        let from = self.world.base;
        let dx = pose.x_mm - from.x_mm;
        let dy = pose.y_mm - from.y_mm;
        let dyaw = shapes::wrap_deg(pose.yaw_deg - from.yaw_deg);
        let outer = self
            .world
            .rest
            .iter()
            .map(|q| q.coords.norm())
            .fold(0.0, f64::max);
        let travel = (dx * dx + dy * dy).sqrt() + dyaw.to_radians().abs() * outer;
        let sub = self.world.config.settle.substep_mm;
        let n = ((travel / sub).ceil() as usize).max(1);
        let sub_cap = self.world.config.settle.substep_max_steps;
        let mut report = SettleReport::default();
        for k in 1..=n {
            let f = k as f64 / n as f64;
            let p = if k == n {
                pose
            } else {
                Pose2::new(
                    from.x_mm + f * dx,
                    from.y_mm + f * dy,
                    from.yaw_deg + f * dyaw,
                )
            };
            move_base(&mut self.world, p);
            if self.pressed {
                self.follow_surface();
                update_contact(&mut self.world);
                if k < n {
                    let r = settle(&mut self.world, sub_cap)?;
                    report.steps += r.steps;
                }
            }
        }
        let cap = self.world.config.settle.max_steps;
        let last = settle(&mut self.world, cap)?;
        // The motion pauses here (for an image): the skin has settled, every pin sticks.
        self.world.restick();
        Ok(SettleReport {
            steps: report.steps + last.steps,
            hit_cap: last.hit_cap,
            kinetic_energy: last.kinetic_energy,
        })
    }

    /// Lift off: contact ends and the skin relaxes back to rest.
    pub fn lift(&mut self) -> Result<SettleReport, SimError> {
        self.world.depth_mm = 0.0;
        self.world.press_mm = 0.0;
        update_contact(&mut self.world);
        self.pressed = false;
        let cap = self.world.config.settle.max_steps;
        settle(&mut self.world, cap)
    }

    /// The press depth now: the dome apex below the object's top face under the sensor, mm
    /// (the commanded depth plus the surface's height; 0 when lifted).
    pub fn press_depth_mm(&self) -> f64 {
        self.world.depth_mm
    }

    /// The object's surface height under the sensor now, by source.
    pub fn surface_height(&self) -> SurfaceHeight {
        self.world
            .surface
            .height(self.world.object.as_ref(), self.world.base.position())
    }

    /// Pins that broke static friction since the last call (or since the sensor was
    /// placed), and the pins in contact now. Release events need μ_s > μ_k.
    pub fn take_releases(&mut self) -> Releases {
        self.world.take_releases()
    }

    /// Whether the sensor is pressed.
    pub fn is_pressed(&self) -> bool {
        self.pressed
    }

    /// The tactile image (128×128 by default, 0/255) of this sensor instance. `Some(seed)`
    /// adds the camera's per-frame noise drawn from `seed` (frame 0 of the drift).
    pub fn render(&self, noise_seed: Option<u64>) -> GrayImage {
        self.render_frame(noise_seed, 0, None)
    }

    /// The tactile image with the per-frame noise of `seed` at frame `index` of a sequence
    /// (the slow drift's clock), and optional training augmentation; `None` is the noiseless
    /// image (the per-sensor variation is part of the sensor and always present).
    pub fn render_frame(
        &self,
        seed: Option<u64>,
        index: u64,
        augment: Option<&AugmentConfig>,
    ) -> GrayImage {
        let frame = seed.map(|seed| Frame {
            noise: &self.world.config.noise,
            seed,
            index,
            augment,
        });
        render_markers(&self.markers(), &self.world.config.render, frame)
    }

    /// The markers as the camera sees them now (image plane, mm), in lattice order.
    pub fn markers(&self) -> Vec<Marker> {
        markers(&self.world)
    }

    /// World pose of the sensor.
    pub fn pose(&self) -> Pose2 {
        self.world.base
    }

    /// The true edge-relative pose (the label).
    pub fn edge_pose(&self) -> EdgePose {
        EdgePose::of(self.world.object.as_ref(), &self.world.base)
    }

    /// Pins with positive indentation.
    pub fn pressed_pin_count(&self) -> usize {
        self.world
            .contact
            .iter()
            .filter(|c| c.indentation_mm > 0.0)
            .count()
    }

    /// Every pin's state, in lattice order (centre first, then ring by ring).
    pub fn pins(&self) -> Vec<PinState> {
        let pos = self.world.positions();
        let vel = self.world.velocities();
        (0..pos.len())
            .map(|i| PinState {
                rest_mm: self.world.rest[i],
                position_mm: pos[i],
                velocity_mm_per_s: vel[i],
                indentation_mm: self.world.contact[i].indentation_mm,
                load_mm: self.world.contact[i].load_mm,
                stick_mm: self.world.contact[i].stick,
            })
            .collect()
    }
}

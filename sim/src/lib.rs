//! A simulated TacTip: a rapier2d pin-array tip pressed on and slid along the edge of a 2D
//! object, with friction that leaves shear in the skin, a renderer that turns the pins into
//! binary tactile images, and a dataset generator (design.md §3).
//!
//! Why it is built this way:
//! - **Data, steps, pixels apart** (after rapier and tacto): [`SimWorld`] is plain data (the
//!   rapier sets, the pin lattice, per-pin contact state, the object); [`step()`]/[`settle()`]
//!   advance it; [`render`] reads pins and returns an image. [`TactileSensor`] is the thin API
//!   the servo loop and the data generator drive: place, press, slide, lift, render.
//! - **Physics where it matters, cheap where it does not**: each of the 127 pins is a rapier
//!   dynamic body (no colliders: pins never touch one another). Springs (pin to its rest
//!   anchor on the base, pin to its hex neighbours) and friction are forces computed here and
//!   applied each step; rapier integrates. The object contact is a field — the dome's
//!   indentation `δ = max(0, h − (R − sqrt(R² − r²)))` over the object, smoothed across the
//!   edge with the contour's signed distance — that pushes pins down its slope (away from the
//!   pressed region) and makes them render larger.
//! - **Shear from the dynamics**: a pin in contact holds a stick point on the object, tied by
//!   a tangential spring whose force is capped at `μ·N` (`N ∝ δ`); past the cap the stick point
//!   is dragged (slip). Sliding in contact therefore leaves the pressed pins lagging behind
//!   the motion by an amount that grows, then saturates, with slide length, and that depends
//!   on the direction of approach; with μ = 0 the history disappears.
//! - **Quasi-static and deterministic**: after each motion the world is stepped until the pins'
//!   kinetic energy is below a tolerance or a step cap ([`SettleReport::hit_cap`] says which);
//!   slides are sub-stepped so stick-slip can develop. No wall clock, no global RNG: image
//!   noise is seeded per image.
//!
//! What is simplified, and why:
//! - The skin is a 2D spring network in the image plane (no out-of-plane dynamics, no dome
//!   curvature in the projection: pins sit on a flat hex grid). The camera sees in-plane pin
//!   motion and apparent size, and that is what the estimator learns from.
//! - The contact is a field, not contact mechanics: the indentation is geometric (dome depth
//!   over the object region), evaluated at each pin's rest anchor rather than its displaced
//!   position (displacements < 1 mm against a ≈ 10 mm contact radius), the normal load is
//!   linear in it, and the in-plane push is its slope, with the edge part averaged over a
//!   window of ±`contact.push_window_mm` across the edge so the 2.8 mm lattice samples the
//!   1 mm edge band evenly (without it the field aliased badly under yaw).
//! - Friction is one elastoplastic stick point per pin (a spring-slider: one μ, no separate
//!   static and kinetic coefficients, no rate dependence).
//! - Time is fictional: pin mass, step and damping are relaxation parameters chosen so every
//!   lattice mode decays by half per step; slide sub-steps are relaxed for at most
//!   `settle.substep_max_steps` steps each, then fully settled at the end.
//! - The dataset generator skips the relaxation after the lift: the next sample's `place`
//!   resets the pins, so it could not change any output.

pub mod config;
pub mod contact;
pub mod dataset;
mod error;
pub mod render;
mod sensor;
pub mod step;
pub mod world;

pub use config::{
    ContactConfig, FrictionConfig, GeometryConfig, NoiseConfig, RenderConfig, SensorConfig,
    SettleConfig, SimConfig, SkinConfig,
};
pub use error::SimError;
pub use render::{encode_png, render_pins, PinView};
pub use sensor::{PinState, TactileSensor};
pub use step::{settle, step, SettleReport};
pub use world::SimWorld;

/// Re-exported so that users name the same image type.
pub use image::GrayImage;

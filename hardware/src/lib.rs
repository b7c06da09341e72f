//! The hardware backend: an ABB arm over TCP and a TacTip camera behind the same
//! [`controller::Robot`] trait the simulator implements, so the servo loop and the estimator
//! do not change when the simulator is swapped for a real arm.
//!
//! - [`protocol`]: the lab's RAPID-server wire format (cri `abb_server.mod`) as pure
//!   functions; golden byte tests pin it down.
//! - [`client`]: a blocking TCP client that reads every reply by its known length against a
//!   deadline and turns every failure into a typed [`client::AbbError`].
//! - [`frames`]: planar sensor poses ↔ 6-DoF arm poses in the work frame.
//! - [`config`]: the hardware config file (`configs/hardware-abb.toml`), checked on load.
//! - [`robot`]: [`robot::AbbRobot`], the `Robot` implementation (the `tactile-bench` package
//!   opens it from a config and wraps it in the controller's limiter); every arm move it
//!   sends, the approach included, passes [`motion_check`] first.
//! - [`sensor`], `camera` (Linux): camera frames the lab's way ([`preprocess`], re-exported
//!   from the `preprocess` crate), a replay sensor for recorded datasets.
//! - [`emulator`]: a RAPID-server emulator that drives any `Robot` (the `tactile-bench
//!   abb-emulator` command gives it the simulator), for loopback tests.
//!
//! Dependencies: `controller`, `shapes` and `preprocess` (not the estimator: no candle).
//! The emulator is generic over
//! [`controller::Robot`], so it needs no simulator and no feature of its own. The crate
//! builds from crates.io alone (no system libraries; the V4L2 camera is compiled on Linux
//! only), which is why the `tactile-bench` package turns it on by default (feature
//! `hardware`).

#[cfg(target_os = "linux")]
pub mod camera;
pub mod client;
pub mod config;
pub mod emulator;
pub mod frames;
pub mod motion_check;
/// The camera preprocessing (its own crate: the estimator's dataset loader applies it to
/// recorded images of other sizes too).
pub use preprocess;
pub mod protocol;
pub mod robot;
pub mod sensor;

pub use client::{AbbClient, AbbError, Timeouts};
pub use config::HardwareConfig;
pub use robot::{AbbRobot, HardwareError, ImageSource};

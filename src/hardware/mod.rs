//! The hardware backend (feature `hardware`): an ABB arm over TCP and a TacTip camera behind
//! the same [`controller::Robot`] trait the simulator implements, so the servo loop and the
//! estimator do not change when the simulator is swapped for a real arm.
//!
//! - [`protocol`]: the lab's RAPID-server wire format (cri `abb_server.mod`) as pure
//!   functions; golden byte tests pin it down.
//! - [`client`]: a blocking TCP client that reads every reply by its known length against a
//!   deadline and turns every failure into a typed [`client::AbbError`].
//! - [`frames`]: planar sensor poses ↔ 6-DoF arm poses in the work frame.
//! - [`robot`]: [`robot::AbbRobot`], the `Robot` implementation; [`open_abb_robot`] wraps it
//!   in the controller's limiter.
//! - [`preprocess`], [`sensor`], `camera` (Linux): camera frames the lab's way, a replay
//!   sensor for recorded datasets.
//! - [`emulator`]: a RAPID-server emulator driven by the simulator, for loopback tests and
//!   `tactile-bench abb-emulator`.
//!
//! Why a feature: the backend opens sockets and devices, which a pure simulation run never
//! needs; it is on by default because it builds from crates.io alone (no system libraries).

#[cfg(target_os = "linux")]
pub mod camera;
pub mod client;
pub mod config;
pub mod emulator;
pub mod frames;
pub mod preprocess;
pub mod protocol;
pub mod robot;
pub mod sensor;

pub use client::{AbbClient, AbbError, Timeouts};
pub use config::HardwareConfig;
pub use robot::{AbbRobot, HardwareError, ImageSource};

use crate::estimate::TruthCell;
use anyhow::Context;
use std::path::Path;

/// Connect to the RAPID server (or the emulator) at `addr` with the hardware config at
/// `config` (`None`: the built-in defaults, which suit the loopback emulator), send the
/// set-up commands, and return the arm as a [`controller::Robot`] — behind
/// [`controller::Limiter`] when the config has `[limits]`.
pub fn open_abb_robot(
    addr: &str,
    config: Option<&Path>,
) -> anyhow::Result<Box<dyn controller::Robot>> {
    open_abb_robot_with_truth(addr, config).map(|(robot, _)| robot)
}

/// [`open_abb_robot`], also returning the cell where the emulator's true edge pose is
/// published after every move (`None` on real hardware), for an oracle estimator.
pub fn open_abb_robot_with_truth(
    addr: &str,
    config: Option<&Path>,
) -> anyhow::Result<(Box<dyn controller::Robot>, Option<TruthCell>)> {
    let cfg = match config {
        Some(p) => HardwareConfig::load(p)?,
        None => HardwareConfig::default(),
    };
    let limits = cfg.limits;
    let mut robot = AbbRobot::connect(addr, cfg).with_context(|| format!("ABB robot at {addr}"))?;
    let truth = robot.truth_cell();
    let robot: Box<dyn controller::Robot> = match limits {
        Some(l) => Box::new(controller::Limiter::new(robot, l)),
        None => Box::new(robot),
    };
    Ok((robot, truth))
}

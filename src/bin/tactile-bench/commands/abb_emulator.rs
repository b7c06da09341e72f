//! `tactile-bench abb-emulator`: a loopback ABB RAPID-server emulator driven by the
//! simulator, so `tactile-bench servo --backend abb --robot ADDR` runs the whole servo loop
//! through the real TCP client (protocol: `hardware/src/protocol.rs`).
//!
//! Every connection starts from a fresh simulated sensor and arm state (a second run of the
//! same client gives the same result). A client idle for `--idle-timeout-ms` is
//! disconnected; a contact move farther than 50 mm from the last one, or 1000 mm from the
//! work frame's origin, fails (nack, or silence with `--silent-failures`, as the real RAPID
//! server, whose program stops and never replies).

use std::path::PathBuf;

/// Arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address to listen on (host:port). Keep it on loopback unless you mean otherwise.
    #[arg(long, default_value = "127.0.0.1:5000")]
    pub addr: String,
    /// The object under the sensor: disk, clover, teardrop, or a polygon CSV path.
    #[arg(long, default_value = "disk")]
    pub shape: String,
    /// Seed of the simulated sensor's image noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Render images without sensor noise.
    #[arg(long)]
    pub no_noise: bool,
    /// Simulator config (TOML, `sim::SimConfig`; its [sensor] part is used). Default: the
    /// documented TacTip.
    #[arg(long)]
    pub sim_config: Option<PathBuf>,
    /// Hardware config (TOML) whose [frame] section maps arm poses to planar poses — the
    /// same file the client uses. Default: built-in defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Stop after serving this many clients, in [1, 1000000000] (default: serve until
    /// killed).
    #[arg(long, value_parser = tactile_bench::args::int_in(1usize, 1_000_000_000))]
    pub clients: Option<usize>,
    /// Misbehave on purpose (to test a client's error handling): on the `--fault-on-move`-th
    /// move_linear, drop the connection, nack, send a short reply, stall `--stall-ms`, or go
    /// silent for good (`silent`: the real RAPID server's behaviour on a failed move).
    #[arg(long, value_enum)]
    pub fault: Option<FaultArg>,
    /// Answer a failed move with silence for the rest of the connection, as the real RAPID
    /// server does, instead of a nack.
    #[arg(long)]
    pub silent_failures: bool,
    /// Disconnect a client that sends nothing for this long, ms (1 to 3 600 000; 0: never).
    #[arg(long, default_value_t = 10_000, value_parser = tactile_bench::args::int_in(0u64, 3_600_000))]
    pub idle_timeout_ms: u64,
    /// Which move_linear (from 1) the fault hits, in [1, 1000000000].
    #[arg(long, default_value_t = 1, value_parser = tactile_bench::args::int_in(1usize, 1_000_000_000))]
    pub fault_on_move: usize,
    /// How long a `stall` fault waits before the ack, ms, in [0, 600000].
    #[arg(long, default_value_t = 5000, value_parser = tactile_bench::args::int_in(0u64, 600_000))]
    pub stall_ms: u64,
}

/// `--fault` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FaultArg {
    Drop,
    Nack,
    ShortReply,
    Stall,
    Silent,
}

#[cfg(feature = "hardware")]
pub fn run(args: Args) -> anyhow::Result<()> {
    use anyhow::Context;
    use hardware::emulator::{serve_fresh, EmulatorConfig, Fault, FaultKind};
    use hardware::HardwareConfig;
    use tactile_bench::backend::{SimRobot, SimRobotOptions};

    let object =
        shapes::load_shape(&args.shape).with_context(|| format!("--shape {}", args.shape))?;
    let sensor = match &args.sim_config {
        Some(p) => sim::SimConfig::from_toml_file(p)?.sensor,
        None => sim::SimConfig::for_scenario(sim::Scenario::DEFAULT)?.sensor,
    };
    let hw = match &args.config {
        Some(p) => HardwareConfig::load(p)?,
        None => HardwareConfig::default(),
    };
    let options = SimRobotOptions {
        image_noise: !args.no_noise,
        seed: args.seed,
        ..SimRobotOptions::default()
    };
    // Built once here so a bad sensor config fails before listening.
    SimRobot::new(&sensor, std::sync::Arc::clone(&object), options)?;
    let listener = std::net::TcpListener::bind(&args.addr)
        .with_context(|| format!("cannot listen on {}", args.addr))?;
    let local = listener.local_addr()?;
    // Status lines go to stderr and must not fail the server if nobody reads them.
    use std::io::Write;
    let mut err = std::io::stderr();
    let _ = writeln!(
        err,
        "abb-emulator: listening on {local} (shape {}, seed {}, noise {}); Ctrl-C to stop",
        args.shape,
        args.seed,
        if args.no_noise { "off" } else { "on" }
    );
    let fault = args.fault.map(|f| Fault {
        on_move: args.fault_on_move,
        kind: match f {
            FaultArg::Drop => FaultKind::Drop,
            FaultArg::Nack => FaultKind::Nack,
            FaultArg::ShortReply => FaultKind::ShortReply,
            FaultArg::Stall => FaultKind::Stall(std::time::Duration::from_millis(args.stall_ms)),
            FaultArg::Silent => FaultKind::Silent,
        },
    });
    let config = EmulatorConfig {
        frame: hw.frame,
        fault,
        silent_failures: args.silent_failures,
        idle_timeout: (args.idle_timeout_ms > 0)
            .then(|| std::time::Duration::from_millis(args.idle_timeout_ms)),
        ..EmulatorConfig::default()
    };
    let last = serve_fresh(&listener, args.clients, &config, || {
        SimRobot::new(&sensor, std::sync::Arc::clone(&object), options)
    })
    .with_context(|| format!("serving on {local}"))?;
    if let Some(emu) = last {
        let s = emu.state();
        let _ = writeln!(
            err,
            "abb-emulator: done (last client: {} requests, {} moves)",
            s.requests, s.moves
        );
    }
    Ok(())
}

#[cfg(not(feature = "hardware"))]
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!(
        "'abb-emulator' needs the 'hardware' feature: rebuild with `cargo build --features hardware`"
    )
}

//! `tactile-bench abb-emulator`: a loopback ABB RAPID-server emulator driven by the
//! simulator, so `tactile-bench servo --backend abb --robot ADDR` runs the whole servo loop
//! through the real TCP client (protocol: `hardware/src/protocol.rs`).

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
    /// Stop after serving this many clients (default: serve until killed).
    #[arg(long)]
    pub clients: Option<usize>,
    /// Misbehave on purpose (to test a client's error handling): on the `--fault-on-move`-th
    /// move_linear, drop the connection, nack, send a short reply, or stall `--stall-ms`.
    #[arg(long, value_enum)]
    pub fault: Option<FaultArg>,
    /// Which move_linear (from 1) the fault hits.
    #[arg(long, default_value_t = 1)]
    pub fault_on_move: usize,
    /// How long a `stall` fault waits before the ack, ms.
    #[arg(long, default_value_t = 5000)]
    pub stall_ms: u64,
}

/// `--fault` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FaultArg {
    Drop,
    Nack,
    ShortReply,
    Stall,
}

#[cfg(feature = "hardware")]
pub fn run(args: Args) -> anyhow::Result<()> {
    use anyhow::Context;
    use hardware::emulator::{Emulator, EmulatorConfig, Fault, FaultKind};
    use hardware::HardwareConfig;
    use tactile_bench::backend::{SimRobot, SimRobotOptions};

    let object =
        shapes::load_shape(&args.shape).with_context(|| format!("--shape {}", args.shape))?;
    let sensor = match &args.sim_config {
        Some(p) => sim::SimConfig::from_toml_file(p)?.sensor,
        None => sim::SensorConfig::default(),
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
    let robot = SimRobot::new(&sensor, object, options)?;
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
    if args.fault.is_some() && args.fault_on_move == 0 {
        anyhow::bail!("--fault-on-move counts from 1, got 0");
    }
    let fault = args.fault.map(|f| Fault {
        on_move: args.fault_on_move,
        kind: match f {
            FaultArg::Drop => FaultKind::Drop,
            FaultArg::Nack => FaultKind::Nack,
            FaultArg::ShortReply => FaultKind::ShortReply,
            FaultArg::Stall => FaultKind::Stall(std::time::Duration::from_millis(args.stall_ms)),
        },
    });
    let mut emu = Emulator::new(
        robot,
        EmulatorConfig {
            frame: hw.frame,
            fault,
            ..EmulatorConfig::default()
        },
    );
    emu.serve(&listener, args.clients)
        .with_context(|| format!("serving on {local}"))?;
    let s = emu.state();
    let _ = writeln!(
        err,
        "abb-emulator: done ({} requests, {} moves)",
        s.requests, s.moves
    );
    Ok(())
}

#[cfg(not(feature = "hardware"))]
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!(
        "'abb-emulator' needs the 'hardware' feature: rebuild with `cargo build --features hardware`"
    )
}

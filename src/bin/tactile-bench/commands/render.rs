//! `tactile-bench render --x MM --yaw DEG [--shear-x MM --shear-y MM --shear-yaw DEG]
//! [--depth MM] [--s MM] [--shape …] [--config FILE] [--noise-seed N] --out FILE.png`: one
//! tactile image, taken the way a dataset sample is (press at the sheared pose, slide to the
//! labelled pose).

use anyhow::{Context, Result};
use shapes::{EdgePose, Pose2};
use sim::{SensorConfig, TactileSensor};
use std::path::PathBuf;
use tactile_bench::args::finite_in;
use tactile_bench::generate::{load_config, load_shape};
use tactile_bench::io::write_atomic;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Edge distance of the sensor centre, mm (positive off the object), in [-20, 20] (the
    /// dome's radius).
    #[arg(long, allow_hyphen_values = true, value_parser = finite_in(-20.0, 20.0))]
    pub x: f64,
    /// Sensor yaw relative to the edge normal, degrees, in [-180, 180].
    #[arg(long, allow_hyphen_values = true, value_parser = finite_in(-180.0, 180.0))]
    pub yaw: f64,
    /// Shear perturbation along the sensor's x, mm (start pose in the labelled pose's frame),
    /// in [-20, 20].
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = finite_in(-20.0, 20.0))]
    pub shear_x: f64,
    /// Shear perturbation along the sensor's y, mm, in [-20, 20].
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = finite_in(-20.0, 20.0))]
    pub shear_y: f64,
    /// Shear perturbation of yaw, degrees, in [-90, 90].
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = finite_in(-90.0, 90.0))]
    pub shear_yaw: f64,
    /// Press depth, mm, in [0, 10] (default: the config's nominal `sensor.contact.depth_mm`).
    #[arg(long, value_parser = finite_in(0.0, 10.0))]
    pub depth: Option<f64>,
    /// Arc length of the contour point, mm, in [-1e6, 1e6] (taken modulo the perimeter).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = finite_in(-1e6, 1e6))]
    pub s: f64,
    /// Object: disk, clover, teardrop, or an x_mm,y_mm CSV path.
    #[arg(long, default_value = "disk")]
    pub shape: String,
    /// Simulator config (TOML).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Add the config's sensor noise with this seed (clean image when omitted).
    #[arg(long)]
    pub noise_seed: Option<u64>,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
}

/// Take one image: press at `target ∘ shear`, slide to `target`, render.
pub fn take_image(
    sensor: &mut TactileSensor,
    s_mm: f64,
    edge: EdgePose,
    shear: Pose2,
    depth_mm: Option<f64>,
    noise_seed: Option<u64>,
) -> Result<sim::GrayImage> {
    let b = sensor.object().point_at(s_mm);
    let target = Pose2::from_edge(&b, edge);
    sensor.try_place(target.compose(&shear))?;
    match depth_mm {
        Some(d) => sensor.press_to(d)?,
        None => sensor.press()?,
    };
    let report = sensor.slide_to(target)?;
    if report.hit_cap {
        eprintln!("warning: the settle stopped at the step cap (settle.max_steps)");
    }
    Ok(sensor.render(noise_seed))
}

/// Check the pose flags are finite.
pub fn check_finite(name: &str, v: f64) -> Result<()> {
    if v.is_finite() {
        Ok(())
    } else {
        anyhow::bail!("--{name} must be finite, got {v}")
    }
}

pub fn run(args: Args) -> Result<()> {
    for (n, v) in [
        ("x", args.x),
        ("yaw", args.yaw),
        ("shear-x", args.shear_x),
        ("shear-y", args.shear_y),
        ("shear-yaw", args.shear_yaw),
        ("s", args.s),
    ] {
        check_finite(n, v)?;
    }
    let config = load_config(args.config.as_deref())?;
    let shape = load_shape(&args.shape)?;
    let sensor_cfg: SensorConfig = config.sensor;
    let mut sensor = TactileSensor::new(&sensor_cfg, shape)?;
    let img = take_image(
        &mut sensor,
        args.s,
        EdgePose::new(args.x, args.yaw),
        Pose2::new(args.shear_x, args.shear_y, args.shear_yaw),
        args.depth,
        args.noise_seed,
    )?;
    let png = sim::encode_png(&img).context("encoding PNG")?;
    write_atomic(&args.out, &png)?;
    let e = sensor.edge_pose();
    println!(
        "wrote {} (true edge pose x = {:.3} mm, yaw = {:.2}°, {} pins pressed)",
        args.out.display(),
        e.x_mm,
        e.yaw_deg,
        sensor.pressed_pin_count()
    );
    Ok(())
}

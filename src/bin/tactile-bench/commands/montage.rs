//! `tactile-bench montage --out FILE.png [--xs …] [--yaws …] [--shape …] [--config FILE]`:
//! a grid of clean tactile images so a person can see what the sensor sees. Columns are the
//! `--xs` values (edge distance, mm) left to right, rows the `--yaws` values (degrees) top to
//! bottom; tiles are separated by a 4 px mid-grey border. The layout is also printed.

use super::render::take_image;
use anyhow::{Context, Result};
use image::{GrayImage, Luma};
use shapes::{EdgePose, Pose2};
use sim::TactileSensor;
use std::path::PathBuf;
use tactile_bench::generate::{load_config, load_shape};
use tactile_bench::io::write_atomic;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Edge distances, mm (columns), each in [-20, 20].
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        value_parser = tactile_bench::args::finite_in(-20.0, 20.0),
        default_value = "-5,-2.5,0,2.5,5"
    )]
    pub xs: Vec<f64>,
    /// Yaws, degrees (rows), each in [-180, 180].
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        value_parser = tactile_bench::args::finite_in(-180.0, 180.0),
        default_value = "-45,-20,0,20,45"
    )]
    pub yaws: Vec<f64>,
    /// Object: disk, clover, teardrop, or an x_mm,y_mm CSV path.
    #[arg(long, default_value = "disk")]
    pub shape: String,
    /// Simulator config (TOML).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

const GAP: u32 = 4;

pub fn run(args: Args) -> Result<()> {
    if args.xs.is_empty() || args.yaws.is_empty() {
        anyhow::bail!("--xs and --yaws need at least one value each");
    }
    for v in args.xs.iter().chain(&args.yaws) {
        super::render::check_finite("xs/--yaws", *v)?;
    }
    let config = load_config(args.config.as_deref())?;
    let shape = load_shape(&args.shape)?;
    let mut sensor = TactileSensor::new(&config.sensor, shape)?;
    let tile = config.sensor.render.image_size_px;
    let (cols, rows) = (args.xs.len() as u32, args.yaws.len() as u32);
    let mut out = GrayImage::from_pixel(
        cols * tile + (cols + 1) * GAP,
        rows * tile + (rows + 1) * GAP,
        Luma([128]),
    );
    for (r, &yaw) in args.yaws.iter().enumerate() {
        for (c, &x) in args.xs.iter().enumerate() {
            let img = take_image(
                &mut sensor,
                0.0,
                EdgePose::new(x, yaw),
                Pose2::new(0.0, 0.0, 0.0),
                None,
                None,
            )?;
            let (ox, oy) = (GAP + c as u32 * (tile + GAP), GAP + r as u32 * (tile + GAP));
            for (u, v, p) in img.enumerate_pixels() {
                out.put_pixel(ox + u, oy + v, *p);
            }
        }
    }
    let png = sim::encode_png(&out).context("encoding PNG")?;
    write_atomic(&args.out, &png)?;
    println!(
        "wrote {} ({} × {} tiles of {tile} px): columns x = {:?} mm, rows yaw = {:?}°",
        args.out.display(),
        cols,
        rows,
        args.xs,
        args.yaws
    );
    Ok(())
}

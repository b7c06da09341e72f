//! Synthetic datasets (paper §III-A): for each sample, a random contour point, a labelled edge
//! pose, and two unlabelled nuisances of a real rig — a shear perturbation and a press depth;
//! the sensor is pressed at the perturbed pose to that depth, slid in contact to the labelled
//! pose, rendered (with the camera's noise) and lifted.
//!
//! Folder format (also how users bring real TacTip data in):
//! - `DIR/images/000000.png …` — 8-bit grayscale PNGs, 0/255;
//! - `DIR/targets.csv` — header
//!   `sensor_image,pose_x_mm,pose_yaw_deg,shear_x_mm,shear_y_mm,shear_yaw_deg,press_depth_mm,contour_s_mm,shape,seed`,
//!   one row per image, `sensor_image` relative to `DIR/images`; on an object whose surface is
//!   not flat (`[sensor.surface]`, e.g. the `lab` scenario) `surface_height_mm` is appended
//!   (the face's height at the image pose; the rig taps relative to it, so `press_depth_mm`
//!   is the depth at the image pose either way). The labels are `pose_x_mm`
//!   (signed distance of the sensor centre from the edge along the outward normal, positive
//!   off the object) and `pose_yaw_deg` (the sensor's heading relative to the edge normal,
//!   wrapped to (−180, 180]); the other columns record the unlabelled nuisances;
//! - `DIR/meta.json` — generator, crate version, master seed, count, shape and the full config.
//!
//! Determinism: sample `i` draws everything from its own ChaCha8 stream seeded by
//! [`sample_seed`]`(master, i)`, and the labels are pure functions of those draws and the
//! contour, so a dataset is byte-identical whatever the thread count, and `targets.csv` can be
//! rebuilt on resume without re-simulating finished samples. Images are written to a temporary
//! name and renamed, and `targets.csv` is written last, so an interrupted run leaves only
//! complete files (a dataset without `targets.csv` is unfinished; `resume` completes it).

use crate::config::{DatasetConfig, SimConfig};
use crate::error::SimError;
use crate::render::encode_png;
use crate::sensor::TactileSensor;
use crate::step::SettleReport;
use crate::surface::Surface;
use image::GrayImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use shapes::{Contour, EdgePose, Pose2};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

/// The header of `targets.csv`.
pub const TARGETS_HEADER: &str =
    "sensor_image,pose_x_mm,pose_yaw_deg,shear_x_mm,shear_y_mm,shear_yaw_deg,press_depth_mm,contour_s_mm,shape,seed";

/// A whole generation run: how many samples, the master seed, and the config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerateConfig {
    pub samples: usize,
    pub seed: u64,
    pub config: SimConfig,
}

/// What to do with an output folder that already holds files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ExistingOutput {
    /// Refuse a non-empty folder.
    #[default]
    Refuse,
    /// Delete this generator's files (`images/*.png`, `targets.csv`, `meta.json`) and start over.
    Overwrite,
    /// Complete an interrupted run with the same config, seed, count and shape.
    Resume,
}

/// How to run a generation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GenerateOptions {
    /// Worker threads (a local rayon pool); the output does not depend on it.
    pub threads: usize,
    pub existing: ExistingOutput,
}

impl Default for GenerateOptions {
    fn default() -> Self {
        Self {
            threads: 1,
            existing: ExistingOutput::Refuse,
        }
    }
}

/// What a generation run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerateSummary {
    /// Samples simulated and written by this run.
    pub written: usize,
    /// Samples found complete (resume) and skipped.
    pub skipped: usize,
    /// Samples whose final settle stopped at the step cap.
    pub cap_hits: usize,
    /// Mean physics steps per simulated sample.
    pub mean_steps: f64,
}

/// Everything drawn for one sample, and its labels.
#[derive(Debug, Clone, PartialEq)]
pub struct SamplePlan {
    pub index: usize,
    /// The sample's own seed (the `seed` column).
    pub seed: u64,
    /// Arc length of the drawn contour point, mm.
    pub contour_point_s_mm: f64,
    /// The drawn (target) edge pose.
    pub drawn: EdgePose,
    /// The perturbation: the start pose expressed in the labelled pose's frame
    /// (mm, mm, degrees); the sensor is pressed there and slid back to the labelled pose.
    pub shear: Pose2,
    /// World pose where the sensor is pressed.
    pub start: Pose2,
    /// World pose where the image is taken.
    pub target: Pose2,
    /// True edge pose at `target` (the label; equals `drawn` unless another part of the
    /// contour is closer).
    pub label: EdgePose,
    /// Arc length of the boundary point closest to `target`, mm (the `contour_s_mm` column).
    pub contour_s_mm: f64,
    /// Press depth at the image pose, mm (unlabelled; the `press_depth_mm` column): the rig
    /// taps relative to the face there.
    pub depth_mm: f64,
    /// The object's surface height at the image pose, mm, where the surface is not flat
    /// (`None` on a flat one): the height the rig sets its depth from, and the
    /// `surface_height_mm` column.
    pub surface_mm: Option<f64>,
    /// Seed of the image noise.
    pub noise_seed: u64,
}

/// The seed of sample `index` under `master` (SplitMix64 of a Weyl sequence step).
pub fn sample_seed(master: u64, index: u64) -> u64 {
    let mut z = master.wrapping_add(0x9E37_79B9_7F4A_7C15u64.wrapping_mul(index.wrapping_add(1)));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn uniform(rng: &mut ChaCha8Rng, [lo, hi]: [f64; 2]) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// Draw sample `index` of a run with master seed `master`.
pub fn plan_sample(
    contour: &dyn Contour,
    ranges: &DatasetConfig,
    master: u64,
    index: usize,
) -> SamplePlan {
    let seed = sample_seed(master, index as u64);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let s = rng.random_range(0.0..contour.perimeter());
    let drawn = EdgePose::new(
        uniform(&mut rng, ranges.x_range_mm),
        uniform(&mut rng, ranges.yaw_range_deg),
    );
    let shear = Pose2::new(
        uniform(&mut rng, ranges.shear_x_range_mm),
        uniform(&mut rng, ranges.shear_y_range_mm),
        uniform(&mut rng, ranges.shear_yaw_range_deg),
    );
    let depth_mm = uniform(&mut rng, ranges.depth_range_mm);
    let noise_seed: u64 = rng.random();
    let b = contour.point_at(s);
    let target = Pose2::from_edge(&b, drawn);
    let start = target.compose(&shear);
    SamplePlan {
        index,
        seed,
        contour_point_s_mm: s,
        drawn,
        shear,
        start,
        target,
        label: EdgePose::of(contour, &target),
        contour_s_mm: contour.closest(target.position()).s,
        depth_mm,
        surface_mm: None,
        noise_seed,
    }
}

/// [`plan_sample`] on the object's surface of `config`: the plan records the surface's
/// height at the image pose (`None` while the surface is flat).
pub fn plan_sample_on(
    contour: &dyn Contour,
    surface: &Surface,
    config: &SimConfig,
    master: u64,
    index: usize,
) -> SamplePlan {
    let mut plan = plan_sample(contour, &config.dataset, master, index);
    if !surface.is_flat() {
        plan.surface_mm = Some(surface.height(contour, plan.target.position()).total_mm());
    }
    plan
}

/// Run one sample on `sensor`: place at the start pose, press to the sample's depth, slide
/// to the target, render (with the per-frame noise when `ranges.noise`, and the opt-in
/// augmentation), lift. Returns the image and the slide's settle report (the one before the
/// image).
pub fn simulate_sample(
    sensor: &mut TactileSensor,
    plan: &SamplePlan,
    ranges: &DatasetConfig,
) -> Result<(GrayImage, SettleReport), SimError> {
    sensor.try_place(plan.start)?;
    // The rig taps relative to the face where it collects: at the image pose the press depth
    // is the drawn one; along the shear slide it follows the surface's local slope.
    sensor.set_height_datum(plan.surface_mm.unwrap_or(0.0))?;
    let pressed = sensor.press_to(plan.depth_mm)?;
    let slid = sensor.slide_to(plan.target)?;
    let img = sensor.render_frame(
        ranges.noise.then_some(plan.noise_seed),
        plan.index as u64,
        Some(&ranges.augment),
    );
    // The lift leaves the sensor at rest for the next sample; `place` resets it anyway, so
    // the generator skips the relaxation (it cannot change any output).
    Ok((
        img,
        SettleReport {
            steps: pressed.steps + slid.steps,
            hit_cap: pressed.hit_cap || slid.hit_cap,
            kinetic_energy: slid.kinetic_energy,
        },
    ))
}

/// File name of image `index` (relative to `DIR/images`).
pub fn image_name(index: usize) -> String {
    format!("{index:06}.png")
}

/// The `targets.csv` header for a dataset on a surface that is flat (`false`: the header
/// of every dataset before surfaces existed) or not (`true`: `surface_height_mm` appended).
pub fn targets_header(surface: bool) -> String {
    if surface {
        format!("{TARGETS_HEADER},surface_height_mm")
    } else {
        TARGETS_HEADER.to_string()
    }
}

/// The `targets.csv` row of a plan: `press_depth_mm` is the depth at the image pose (the
/// drawn one: the rig taps relative to the face there); on a surface that is not flat the
/// face's height there, `surface_height_mm`, is appended.
pub fn targets_row(plan: &SamplePlan, shape: &str) -> String {
    let row = targets_row_flat(plan, shape, plan.depth_mm);
    match plan.surface_mm {
        None => row,
        Some(z) => format!("{row},{z:.6}"),
    }
}

fn targets_row_flat(plan: &SamplePlan, shape: &str, depth_mm: f64) -> String {
    format!(
        "{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{},{}",
        image_name(plan.index),
        plan.label.x_mm,
        plan.label.yaw_deg,
        plan.shear.x_mm,
        plan.shear.y_mm,
        plan.shear.yaw_deg,
        depth_mm,
        plan.contour_s_mm,
        csv_field(shape),
        plan.seed
    )
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Write `bytes` to `path` through the workspace's one atomic write (a temporary beside it,
/// `.NAME.tmp`, then a rename). No fsync per image: a crash can lose recent files, never
/// leave a partial one under the final name.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SimError> {
    atomic_file::write(path, bytes, atomic_file::Durability::Unsynced)
        .map_err(|e| SimError::io(&e.path, e.source))
}

fn meta_json(cfg: &GenerateConfig, shape: &str) -> serde_json::Value {
    serde_json::json!({
        "generator": "tactile-bench sim",
        "crate_version": env!("CARGO_PKG_VERSION"),
        "master_seed": cfg.seed,
        "count": cfg.samples,
        "shape": shape,
        "image_format": "8-bit grayscale PNG, 0/255, white pins on black",
        "config": cfg.config,
    })
}

fn is_empty_dir(dir: &Path) -> Result<bool, SimError> {
    match std::fs::read_dir(dir) {
        Ok(mut it) => Ok(it.next().is_none()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(true),
        Err(e) => Err(SimError::io(dir, e)),
    }
}

fn remove_generated(dir: &Path) -> Result<(), SimError> {
    for f in ["targets.csv", "meta.json"] {
        let p = dir.join(f);
        if p.exists() {
            std::fs::remove_file(&p).map_err(|e| SimError::io(&p, e))?;
        }
    }
    let images = dir.join("images");
    if images.is_dir() {
        for entry in std::fs::read_dir(&images).map_err(|e| SimError::io(&images, e))? {
            let entry = entry.map_err(|e| SimError::io(&images, e))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.ends_with(".png") || name.ends_with(".png.tmp") {
                std::fs::remove_file(entry.path()).map_err(|e| SimError::io(&entry.path(), e))?;
            }
        }
    }
    Ok(())
}

fn check_resume(dir: &Path, expected: &serde_json::Value) -> Result<(), SimError> {
    let path = dir.join("meta.json");
    let mismatch = |message: String| SimError::ResumeMismatch {
        path: dir.display().to_string(),
        message,
    };
    let text = std::fs::read_to_string(&path)
        .map_err(|e| mismatch(format!("reading {}: {e}", path.display())))?;
    let found: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| mismatch(format!("{} is not valid JSON: {e}", path.display())))?;
    for key in ["master_seed", "count", "shape", "config", "crate_version"] {
        if found.get(key) != expected.get(key) {
            // Name the first differing leaf (`config.render.noise_sd`), not two whole configs.
            let (at, a, b) = first_difference(key, found.get(key), expected.get(key));
            return Err(mismatch(format!(
                "meta.json `{at}` differs from this run ({a} vs {b})"
            )));
        }
    }
    Ok(())
}

/// The dotted path of the first leaf where `a` and `b` differ, with both values as text
/// (`missing` for an absent one).
fn first_difference(
    at: &str,
    a: Option<&serde_json::Value>,
    b: Option<&serde_json::Value>,
) -> (String, String, String) {
    if let (Some(serde_json::Value::Object(x)), Some(serde_json::Value::Object(y))) = (a, b) {
        for k in x.keys().chain(y.keys()) {
            if x.get(k) != y.get(k) {
                return first_difference(&format!("{at}.{k}"), x.get(k), y.get(k));
            }
        }
    }
    let text = |v: Option<&serde_json::Value>| v.map_or("missing".into(), |v| v.to_string());
    (at.to_string(), text(a), text(b))
}

/// Generate (or complete) a dataset in `out`. `progress` is called once per finished
/// sample, skipped ones included.
pub fn generate(
    cfg: &GenerateConfig,
    shape: Arc<dyn Contour>,
    out: &Path,
    opts: &GenerateOptions,
    progress: &(dyn Fn() + Sync),
) -> Result<GenerateSummary, SimError> {
    if cfg.samples == 0 {
        return Err(SimError::InvalidArgument {
            name: "samples",
            message: "must be ≥ 1, got 0".into(),
        });
    }
    if opts.threads == 0 {
        return Err(SimError::InvalidArgument {
            name: "threads",
            message: "must be ≥ 1, got 0".into(),
        });
    }
    cfg.config.validate()?;
    let shape_name = shape.name().to_string();
    let meta = meta_json(cfg, &shape_name);
    // The folder is locked while it is written (a second generate on it is refused).
    let _lock = match opts.existing {
        ExistingOutput::Refuse => {
            if !is_empty_dir(out)? {
                return Err(SimError::NotEmpty {
                    path: out.display().to_string(),
                });
            }
            crate::lock::acquire(out)?
        }
        ExistingOutput::Overwrite => {
            let lock = crate::lock::acquire(out)?;
            remove_generated(out)?;
            lock
        }
        ExistingOutput::Resume => {
            let lock = crate::lock::acquire(out)?;
            check_resume(out, &meta)?;
            lock
        }
    };
    let images = out.join("images");
    std::fs::create_dir_all(&images).map_err(|e| SimError::io(&images, e))?;
    if opts.existing != ExistingOutput::Resume {
        let text = serde_json::to_string_pretty(&meta).map_err(|e| SimError::Json {
            path: out.join("meta.json").display().to_string(),
            message: e.to_string(),
        })?;
        write_atomic(&out.join("meta.json"), text.as_bytes())?;
    }
    let surface = Surface::new(&cfg.config.sensor.surface, shape.as_ref());
    let plans: Vec<SamplePlan> = (0..cfg.samples)
        .map(|i| plan_sample_on(shape.as_ref(), &surface, &cfg.config, cfg.seed, i))
        .collect();
    let path_of = |i: usize| -> PathBuf { images.join(image_name(i)) };
    let todo: Vec<&SamplePlan> = plans
        .iter()
        .filter(|p| {
            // A kept image must decode in full as 8-bit gray of the rendered size (a
            // truncated, foreign or wrongly sized file is made again).
            let path = path_of(p.index);
            let side = cfg.config.sensor.render.image_size_px;
            let done = std::fs::metadata(&path)
                .map(|m| m.is_file() && m.len() > 0)
                .unwrap_or(false)
                && image::open(&path).is_ok_and(|i| {
                    i.color() == image::ColorType::L8 && i.width() == side && i.height() == side
                });
            if done {
                progress();
            }
            !done
        })
        .collect();
    let skipped = plans.len() - todo.len();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.threads)
        .build()
        .map_err(|e| SimError::InvalidArgument {
            name: "threads",
            message: e.to_string(),
        })?;
    let steps = AtomicUsize::new(0);
    let cap_hits = AtomicUsize::new(0);
    pool.install(|| {
        todo.par_iter().try_for_each_init(
            || TactileSensor::new(&cfg.config.sensor, shape.clone()).ok(),
            |sensor, plan| -> Result<(), SimError> {
                let sensor = sensor.as_mut().ok_or_else(|| SimError::InvalidArgument {
                    name: "config",
                    message: "sensor construction failed".into(),
                })?;
                let (img, report) = simulate_sample(sensor, plan, &cfg.config.dataset)?;
                steps.fetch_add(report.steps, Ordering::Relaxed);
                if report.hit_cap {
                    cap_hits.fetch_add(1, Ordering::Relaxed);
                }
                let path = path_of(plan.index);
                let png = encode_png(&img).map_err(|e| SimError::Image {
                    path: path.display().to_string(),
                    message: e.to_string(),
                })?;
                write_atomic(&path, &png)?;
                progress();
                Ok(())
            },
        )
    })?;
    // Leftover temporaries from an interrupted run are never valid images.
    if let Ok(entries) = std::fs::read_dir(&images) {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().ends_with(".png.tmp") {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    let header = targets_header(!surface.is_flat());
    let mut csv = String::with_capacity(plans.len() * 110 + header.len() + 1);
    csv.push_str(&header);
    csv.push('\n');
    for p in &plans {
        csv.push_str(&targets_row(p, &shape_name));
        csv.push('\n');
    }
    write_atomic(&out.join("targets.csv"), csv.as_bytes())?;
    let written = todo.len();
    Ok(GenerateSummary {
        written,
        skipped,
        cap_hits: cap_hits.into_inner(),
        mean_steps: if written > 0 {
            steps.into_inner() as f64 / written as f64
        } else {
            0.0
        },
    })
}

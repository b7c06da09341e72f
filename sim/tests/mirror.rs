//! The sensor's mirror symmetry: reflecting a tap across the edge normal (yaw → −yaw, the
//! tangential shear and the shear yaw negated) reflects its image across the image axis of
//! the sensor's normal direction. The hex lattice, the dome and the disk are symmetric under
//! that mirror, so the simulator should be too (a premise of mirror augmentation).

use shapes::{Contour, Disk, EdgePose, Pose2};
use sim::{SensorConfig, TactileSensor};
use std::sync::Arc;

/// The noiseless image of a tap at edge pose (x, yaw) on the disk after a shear slide of
/// `shear` (in the target's frame), with the per-sensor marker variation off.
fn tap(cfg: &SensorConfig, x: f64, yaw: f64, shear: Pose2) -> image::GrayImage {
    let d: Arc<dyn Contour> = Arc::new(Disk::default());
    let target = Pose2::from_edge(&d.point_at(40.0), EdgePose::new(x, yaw));
    let mut s = TactileSensor::new(cfg, d).expect("valid config");
    s.place(target.compose(&shear));
    s.press_to(2.5).expect("press");
    s.slide_to(target).expect("slide");
    s.render(None)
}

fn symmetric_config() -> SensorConfig {
    let mut cfg = SensorConfig::default();
    cfg.noise.marker_position_sd_mm = 0.0;
    cfg.noise.marker_radius_sd = 0.0;
    cfg
}

fn mismatch(a: &image::GrayImage, b: &image::GrayImage) -> usize {
    a.pixels().zip(b.pixels()).filter(|(p, q)| p != q).count()
}

const CASES: [(f64, f64, (f64, f64, f64)); 4] = [
    (0.0, 0.0, (0.0, 0.0, 0.0)),
    (1.0, 10.0, (0.0, 0.0, 0.0)),
    (1.0, 10.0, (1.0, 2.0, 3.0)),
    (-2.0, -25.0, (-1.5, -3.0, 4.0)),
];

/// Every case's pixels that differ between the mirrored tap and the flipped image.
fn mirror_mismatches(cfg: &SensorConfig) -> Vec<(usize, usize)> {
    CASES
        .iter()
        .map(|&(x, yaw, (sx, sy, syaw))| {
            let a = tap(cfg, x, yaw, Pose2::new(sx, sy, syaw));
            let b = tap(cfg, x, -yaw, Pose2::new(sx, -sy, -syaw));
            (
                mismatch(&image::imageops::flip_vertical(&a), &b),
                mismatch(&a, &b),
            )
        })
        .collect()
}

/// With the per-sensor marker variation off, the mirrored tap is the image flipped top to
/// bottom, bit for bit: with one friction coefficient and with `lab`'s stick-slip (the
/// surface left flat: a tilt is not mirror-symmetric about every normal). Without the flip
/// the images differ (the test could fail).
#[test]
fn a_mirrored_tap_is_the_flipped_image_exactly() {
    let mut lab = sim::SimConfig::for_scenario(sim::Scenario::Lab)
        .expect("lab")
        .sensor;
    lab.surface = sim::SurfaceConfig::default();
    lab.noise = symmetric_config().noise;
    for cfg in [symmetric_config(), lab] {
        let m = mirror_mismatches(&cfg);
        assert!(m.iter().all(|&(flipped, _)| flipped == 0), "{m:?}");
        assert!(m[1..].iter().all(|&(_, plain)| plain > 100), "{m:?}");
    }
}

/// Not a check: how far the default sensor's own marker variation (a fixed pattern, part of
/// the sensor) breaks the symmetry (`cargo test -p sim --test mirror -- --ignored
/// --nocapture`).
#[test]
#[ignore]
fn print_mirror_mismatch_of_the_default_sensor() {
    let cfg = SensorConfig::default();
    let white = tap(&cfg, 0.0, 0.0, Pose2::new(0.0, 0.0, 0.0))
        .pixels()
        .filter(|p| p.0[0] > 0)
        .count();
    println!(
        "white pixels {white}; (flipped, unflipped) mismatches per case: {:?}",
        mirror_mismatches(&cfg)
    );
}

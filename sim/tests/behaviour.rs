//! Behaviour of the simulated TacTip: contact, edge locality, monotone pressed area, yaw
//! equivariance, stick-slip shear, history dependence, lift, determinism, and the
//! transduction (pin tilt, camera) and the noise split by source.
//! All on the paper's 50 mm disk with the default sensor unless stated.

use shapes::{Contour, Disk, EdgePose, Point2, Pose2, Vector2};
use sim::{GrayImage, PinState, SensorConfig, TactileSensor};
use std::sync::Arc;

type R = Result<(), Box<dyn std::error::Error>>;

fn disk() -> Arc<dyn Contour> {
    Arc::new(Disk::default())
}

fn sensor(cfg: &SensorConfig) -> TactileSensor {
    TactileSensor::new(cfg, disk()).expect("valid default config")
}

/// World pose with edge pose (x, yaw) at the disk's +x point.
fn at(x: f64, yaw: f64) -> Pose2 {
    Pose2::from_edge(&Disk::default().point_at(0.0), EdgePose::new(x, yaw))
}

fn rest_image(cfg: &SensorConfig) -> GrayImage {
    sensor(cfg).render(None)
}

fn max_displacement(pins: &[PinState]) -> f64 {
    pins.iter()
        .map(|p| p.displacement_mm().norm())
        .fold(0.0, f64::max)
}

fn differing_pixels(a: &GrayImage, b: &GrayImage) -> usize {
    a.as_raw()
        .iter()
        .zip(b.as_raw())
        .filter(|(x, y)| x != y)
        .count()
}

#[test]
fn no_contact_leaves_every_pin_at_rest_and_the_rest_image() -> R {
    let cfg = SensorConfig::default();
    let rest = rest_image(&cfg);
    let mut s = sensor(&cfg);
    // Placed but not pressed, over the object.
    s.place(at(-3.0, 10.0));
    assert_eq!(max_displacement(&s.pins()), 0.0);
    assert_eq!(s.render(None), rest);
    // Pressed over free space: 25 mm off the edge, beyond the ≈10.5 mm contact radius.
    s.place(at(25.0, 0.0));
    let report = s.press()?;
    assert!(!report.hit_cap);
    assert_eq!(s.pressed_pin_count(), 0);
    assert!(max_displacement(&s.pins()) < 1e-9);
    assert_eq!(s.render(None), rest);
    // And the rest image does show 127 pins' worth of white.
    let white = rest.as_raw().iter().filter(|&&p| p == 255).count();
    assert!(white > 127 * 20, "rest image has only {white} white pixels");
    Ok(())
}

/// The skin moves only where the membrane is deformed: over the object and in the drape
/// (`bending_length_mm` + `slope_window_mm` = 4.4 mm past the edge); pins beyond stay put.
#[test]
fn pressing_over_the_edge_moves_only_pins_on_or_near_the_object() -> R {
    let cfg = SensorConfig::default();
    let mut s = sensor(&cfg);
    let pose = at(-1.0, 15.0);
    s.place(pose);
    s.press()?;
    let object = disk();
    let iso = pose.isometry();
    let mut moved_pressed = 0.0f64;
    let mut far_outside = 0usize;
    for p in s.pins() {
        let sd = object.signed_distance(iso * p.rest_mm);
        let d = p.displacement_mm().norm();
        if p.indentation_mm > 0.0 {
            moved_pressed = moved_pressed.max(d);
        }
        if sd > 4.5 {
            far_outside += 1;
            assert!(
                d < 0.05,
                "pin at {:?}, {sd:.2} mm past the edge, moved {d:.4} mm",
                p.rest_mm
            );
        }
    }
    assert!(
        far_outside > 15,
        "only {far_outside} pins > 4.5 mm past the edge"
    );
    assert!(
        moved_pressed > 0.1,
        "pins on the membrane's deformed part moved at most {moved_pressed:.4} mm"
    );
    Ok(())
}

/// "Monotonically": the pressed-pin count and the total indentation never decrease as x goes
/// from +4 to −4 mm in 0.5 mm steps, and both strictly grow over every 2 mm (over a single
/// 0.5 mm step the edge band may cross no pin of the lattice, leaving both unchanged).
#[test]
fn moving_onto_the_object_increases_the_pressed_area_monotonically() -> R {
    let cfg = SensorConfig::default();
    let mut s = sensor(&cfg);
    for yaw in [0.0, 30.0] {
        let mut series: Vec<(f64, usize, f64)> = Vec::new();
        for k in 0..=16 {
            let x = 4.0 - 0.5 * k as f64;
            s.place(at(x, yaw));
            s.press()?;
            let count = s.pressed_pin_count();
            let total: f64 = s.pins().iter().map(|p| p.indentation_mm).sum();
            series.push((x, count, total));
        }
        for w in series.windows(2) {
            let ((x0, c0, t0), (x1, c1, t1)) = (w[0], w[1]);
            assert!(
                c1 >= c0,
                "yaw {yaw}: x {x0} → {x1}: pressed pins {c0} → {c1}"
            );
            assert!(t1 >= t0, "yaw {yaw}: x {x0} → {x1}: Σδ {t0} → {t1}");
        }
        for w in series.windows(5) {
            let ((x0, c0, t0), (x1, c1, t1)) = (w[0], w[4]);
            assert!(
                c1 > c0,
                "yaw {yaw}: x {x0} → {x1}: pressed pins {c0} → {c1}"
            );
            assert!(t1 > t0, "yaw {yaw}: x {x0} → {x1}: Σδ {t0} → {t1}");
        }
        assert!(
            series[0].1 > 0,
            "yaw {yaw}: x = +4 mm should still touch the object"
        );
        assert!(
            series[16].1 > 30,
            "yaw {yaw}: only {} pins pressed at x = −4 mm",
            series[16].1
        );
    }
    Ok(())
}

/// Gaussian-kernel interpolation of the pins' displacement field at `q` (sensor frame).
fn field_at(pins: &[PinState], q: Point2<f64>, sigma: f64) -> Vector2<f64> {
    let mut acc = Vector2::zeros();
    let mut wsum = 0.0;
    for p in pins {
        let w = (-(p.rest_mm - q).norm_squared() / (2.0 * sigma * sigma)).exp();
        acc += p.displacement_mm() * w;
        wsum += w;
    }
    acc / wsum
}

fn rot(deg: f64) -> nalgebra::Rotation2<f64> {
    nalgebra::Rotation2::new(deg.to_radians())
}

/// Tolerance. The hex lattice maps onto itself under a 60° turn, so there the field must match
/// pin for pin (relative RMS < 1e-4, f32 round-off). At other angles the lattice samples the
/// edge differently, so we compare Gaussian-kernel interpolations of the displacement field
/// (σ = 2.8 mm, one pin spacing, on a 1 mm grid within 12 mm of the centre): the field at
/// yaw θ must match the yaw-0 field rotated by −θ within 25 % relative RMS, and be at most
/// 0.6 × as far from it as from the unrotated yaw-0 field.
#[test]
fn displacement_field_is_yaw_equivariant() -> R {
    let cfg = SensorConfig::default();
    let mut s = sensor(&cfg);
    let sigma = 2.8;
    s.place(at(-1.0, 0.0));
    s.press()?;
    let base = s.pins();
    for theta in [20.0, 30.0, 45.0, 60.0] {
        s.place(at(-1.0, theta));
        s.press()?;
        let turned = s.pins();
        let (mut err, mut err_unrotated, mut norm) = (0.0, 0.0, 0.0);
        for i in -12..=12 {
            for j in -12..=12 {
                let q = Point2::new(i as f64, j as f64);
                if q.coords.norm() > 12.0 {
                    continue;
                }
                let f = field_at(&turned, q, sigma);
                let expected = rot(-theta) * field_at(&base, rot(theta) * q, sigma);
                let unrotated = field_at(&base, q, sigma);
                err += (f - expected).norm_squared();
                err_unrotated += (f - unrotated).norm_squared();
                norm += expected.norm_squared();
            }
        }
        let rel = (err / norm).sqrt();
        let rel_unrotated = (err_unrotated / norm).sqrt();
        if theta == 60.0 {
            assert!(
                rel < 1e-4,
                "θ = 60°: lattice-exact field differs by {rel:.2e}"
            );
        }
        assert!(rel < 0.25, "θ = {theta}°: relative RMS error {rel:.3}");
        assert!(
            rel < 0.6 * rel_unrotated,
            "θ = {theta}°: rotated {rel:.3} vs unrotated {rel_unrotated:.3}"
        );
        // The total indentation is equivariant up to lattice sampling.
        let t0: f64 = base.iter().map(|p| p.indentation_mm).sum();
        let t1: f64 = turned.iter().map(|p| p.indentation_mm).sum();
        assert!((t1 - t0).abs() < 0.1 * t0, "θ = {theta}°: Σδ {t1} vs {t0}");
    }
    Ok(())
}

/// Mean displacement of the well-pressed pins (δ > 1 mm) along −y (the lag behind a slide in +y).
fn lag_after_slide(s: &mut TactileSensor, length: f64) -> Result<f64, sim::SimError> {
    let target = at(-2.0, 0.0);
    s.place(target.compose(&Pose2::new(0.0, -length, 0.0)));
    s.press()?;
    let r = s.slide_to(target)?;
    assert!(!r.hit_cap, "slide of {length} mm hit the step cap");
    let pins: Vec<f64> = s
        .pins()
        .iter()
        .filter(|p| p.indentation_mm > 1.0)
        .map(|p| -p.displacement_mm().y)
        .collect();
    assert!(pins.len() > 10);
    Ok(pins.iter().sum::<f64>() / pins.len() as f64)
}

#[test]
fn pressed_pins_lag_a_slide_and_the_lag_saturates() -> R {
    let cfg = SensorConfig::default();
    let mut s = sensor(&cfg);
    let lags: Vec<f64> = [0.25, 0.5, 1.0, 3.0, 6.0]
        .iter()
        .map(|&l| lag_after_slide(&mut s, l))
        .collect::<Result<_, _>>()?;
    // Stick: the lag grows with slide length at first...
    assert!(lags[0] > 0.02, "lags {lags:?}");
    assert!(lags[0] < lags[1] && lags[1] < lags[2], "lags {lags:?}");
    // ...then slip: it saturates.
    assert!(lags[3] > 0.2, "lags {lags:?}");
    assert!((lags[4] - lags[3]).abs() < 0.05 * lags[3], "lags {lags:?}");
    // The saturated lag is the friction cap over the skin stiffness: it scales with μ.
    let mut low = cfg.clone();
    low.friction.mu = 0.25;
    let lag_low = lag_after_slide(&mut sensor(&low), 6.0)?;
    assert!(
        lag_low < 0.7 * lags[4],
        "μ = 0.25 lag {lag_low} vs μ = 0.5 lag {}",
        lags[4]
    );
    Ok(())
}

fn approach(cfg: &SensorConfig, dy: f64) -> Result<(GrayImage, Vec<PinState>), sim::SimError> {
    let mut s = sensor(cfg);
    let target = at(-1.5, 10.0);
    s.place(target.compose(&Pose2::new(0.0, dy, 2.0_f64.copysign(dy))));
    s.press()?;
    s.slide_to(target)?;
    Ok((s.render(None), s.pins()))
}

#[test]
fn opposite_approaches_give_different_images_unless_frictionless() -> R {
    let cfg = SensorConfig::default();
    let (a, pa) = approach(&cfg, 3.0)?;
    let (b, pb) = approach(&cfg, -3.0)?;
    let diff = differing_pixels(&a, &b);
    let max_gap = pa
        .iter()
        .zip(&pb)
        .map(|(p, q)| (p.position_mm - q.position_mm).norm())
        .fold(0.0, f64::max);
    assert!(diff > 100, "only {diff} pixels differ with friction");
    assert!(max_gap > 0.3, "pins differ by at most {max_gap} mm");

    let mut frictionless = cfg.clone();
    frictionless.friction.mu = 0.0;
    let (a0, pa0) = approach(&frictionless, 3.0)?;
    let (b0, pb0) = approach(&frictionless, -3.0)?;
    let gap0 = pa0
        .iter()
        .zip(&pb0)
        .map(|(p, q)| (p.position_mm - q.position_mm).norm())
        .fold(0.0, f64::max);
    let diff0 = differing_pixels(&a0, &b0);
    assert!(gap0 < 2e-3, "μ = 0: pins still differ by {gap0} mm");
    assert!(diff0 <= 4, "μ = 0: {diff0} pixels differ");
    Ok(())
}

#[test]
fn lifting_returns_every_pin_to_rest() -> R {
    let cfg = SensorConfig::default();
    let rest = rest_image(&cfg);
    let mut s = sensor(&cfg);
    let target = at(-2.0, -20.0);
    s.place(target.compose(&Pose2::new(2.0, -4.0, 5.0)));
    s.press()?;
    s.slide_to(target)?;
    assert!(max_displacement(&s.pins()) > 0.2);
    let report = s.lift()?;
    assert!(!report.hit_cap);
    let pins = s.pins();
    assert!(
        max_displacement(&pins) < 1e-3,
        "{}",
        max_displacement(&pins)
    );
    assert!(pins
        .iter()
        .all(|p| p.indentation_mm == 0.0 && p.stick_mm.is_none()));
    assert_eq!(s.pressed_pin_count(), 0);
    assert_eq!(s.render(None), rest);
    Ok(())
}

#[test]
fn same_seed_gives_identical_image_bytes() -> R {
    let cfg = SensorConfig::default();
    let take = |seed: u64| -> Result<Vec<u8>, Box<dyn std::error::Error>> {
        let mut s = sensor(&cfg);
        let target = at(0.5, 25.0);
        s.place(target.compose(&Pose2::new(-2.0, 3.0, -4.0)));
        s.press()?;
        s.slide_to(target)?;
        Ok(sim::encode_png(&s.render(Some(seed)))?)
    };
    let a = take(42)?;
    assert_eq!(a, take(42)?);
    assert_ne!(a, take(43)?);
    Ok(())
}

#[test]
fn noise_is_off_without_a_seed_and_on_with_one() -> R {
    let cfg = SensorConfig::default();
    let mut s = sensor(&cfg);
    s.place(at(-1.0, 0.0));
    s.press()?;
    let clean = s.render(None);
    assert_eq!(clean, s.render(None));
    let noisy = s.render(Some(7));
    assert!(differing_pixels(&clean, &noisy) > 30);
    assert!(noisy.as_raw().iter().all(|&p| p == 0 || p == 255));
    assert_eq!((noisy.width(), noisy.height()), (128, 128));
    // With every noise source off, a seeded render is the clean one.
    let mut quiet = cfg.clone();
    quiet.noise = sim::NoiseConfig {
        camera_noise_px: 0.0,
        pixel_flip_probability: 0.0,
        drift_mm: 0.0,
        ..cfg.noise.clone()
    };
    let mut q = sensor(&quiet);
    q.place(at(-1.0, 0.0));
    q.press()?;
    assert_eq!(q.render(Some(7)), clean);
    Ok(())
}

#[test]
fn the_step_cap_is_reported() -> R {
    let mut cfg = SensorConfig::default();
    cfg.settle.max_steps = 2;
    let mut s = sensor(&cfg);
    s.place(at(-2.0, 0.0));
    let r = s.press()?;
    assert!(r.hit_cap, "{r:?}");
    let mut ok = sensor(&SensorConfig::default());
    ok.place(at(-2.0, 0.0));
    let r = ok.press()?;
    assert!(!r.hit_cap && r.kinetic_energy < 1e-8, "{r:?}");
    Ok(())
}

#[test]
fn the_label_is_the_true_edge_pose() -> R {
    let mut s = sensor(&SensorConfig::default());
    s.place(at(-2.5, 30.0));
    let e = s.edge_pose();
    assert!((e.x_mm + 2.5).abs() < 1e-9 && (e.yaw_deg - 30.0).abs() < 1e-9);
    assert!(s.try_place(Pose2::new(f64::NAN, 0.0, 0.0)).is_err());
    assert!(s.slide_to(Pose2::new(0.0, f64::INFINITY, 0.0)).is_err());
    Ok(())
}

/// Image-plane displacement of every marker from the same sensor at rest (lattice order).
fn marker_shifts(s: &TactileSensor, rest: &[sim::Marker]) -> Vec<Vector2<f64>> {
    s.markers()
        .iter()
        .zip(rest)
        .map(|(m, r)| m.position_mm - r.position_mm)
        .collect()
}

/// The pins in the drape (just past the edge, where the membrane bends back to the free
/// dome) lean across the edge: their markers move out along the edge normal, far more than
/// the skin itself moves there, and far more than markers beyond the drape (which do not
/// move). This line of displaced markers is the edge cue of a real TacTip.
#[test]
fn markers_in_the_drape_lean_out_across_the_edge() -> R {
    let cfg = SensorConfig::default();
    let mut s = sensor(&cfg);
    let rest = s.markers();
    let pose = at(-1.0, 20.0);
    s.place(pose);
    s.press()?;
    let shifts = marker_shifts(&s, &rest);
    let object = disk();
    let iso = pose.isometry();
    let (mut drape, mut drape_skin, mut beyond) = (Vec::new(), Vec::new(), Vec::new());
    for (p, d) in s.pins().iter().zip(&shifts) {
        let w = iso * p.rest_mm;
        let sd = object.signed_distance(w);
        // The outward edge normal in the sensor frame.
        let n = iso.rotation.inverse() * object.closest(w).normal;
        if sd > 0.5 && sd < 2.5 && p.rest_mm.coords.norm() < 9.0 {
            drape.push(d.dot(&n));
            drape_skin.push(p.displacement_mm().norm());
        } else if sd > 5.0 {
            beyond.push(d.norm());
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    assert!(drape.len() >= 3, "{} pins in the drape", drape.len());
    assert!(
        mean(&drape) > 0.8,
        "drape markers move out by {:.3} mm",
        mean(&drape)
    );
    assert!(mean(&drape) > 3.0 * mean(&drape_skin));
    assert!(
        beyond.len() > 15 && beyond.iter().all(|&d| d < 0.05),
        "{beyond:?}"
    );
    Ok(())
}

/// Under a flat contact (deep inside the object) the pins stand upright: each marker moves
/// radially outwards, by more the farther it is from the centre, and looks larger (closer
/// to the camera).
#[test]
fn markers_under_a_flat_contact_move_out_and_grow() -> R {
    let cfg = SensorConfig::default();
    let mut s = sensor(&cfg);
    let rest = s.markers();
    s.place(at(-15.0, 0.0));
    s.press()?;
    let now = s.markers();
    let pins = s.pins();
    let mut rows = Vec::new();
    for ((p, m), r) in pins.iter().zip(&now).zip(&rest) {
        let q = p.rest_mm.coords.norm();
        if p.load_mm > 0.5 && q > 1.0 {
            let radial = (m.position_mm - r.position_mm).dot(&p.rest_mm.coords.normalize());
            rows.push((q, radial, m.radius_mm / r.radius_mm));
        }
    }
    assert!(rows.len() > 20);
    for &(q, radial, grow) in &rows {
        assert!(
            radial > 0.0 && grow > 1.0,
            "pin at r = {q:.1}: {radial:.3} mm, ×{grow:.3}"
        );
    }
    let inner: Vec<f64> = rows.iter().filter(|r| r.0 < 4.0).map(|r| r.1).collect();
    let outer: Vec<f64> = rows.iter().filter(|r| r.0 > 7.0).map(|r| r.1).collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert!(
        mean(&outer) > 2.0 * mean(&inner),
        "{} vs {}",
        mean(&outer),
        mean(&inner)
    );
    Ok(())
}

/// A slide of 0.5 mm along the edge at a fixed edge pose changes the markers a little and
/// smoothly (no marker jumps), so consecutive frames are nearly the same image, as on a
/// real sensor sliding along an edge.
#[test]
fn markers_change_smoothly_along_a_slide() -> R {
    let cfg = SensorConfig::default();
    let mut s = sensor(&cfg);
    let disk = Disk::default();
    let pose_at = |arc: f64| Pose2::from_edge(&disk.point_at(arc), EdgePose::new(1.0, 10.0));
    s.place(pose_at(0.0));
    s.press()?;
    let mut prev = s.markers();
    let mut worst = 0.0f64;
    for k in 1..=20 {
        s.slide_to(pose_at(0.5 * k as f64))?;
        let now = s.markers();
        for (a, b) in now.iter().zip(&prev) {
            worst = worst.max((a.position_mm - b.position_mm).norm());
        }
        prev = now;
    }
    assert!(
        worst < 0.6,
        "a marker jumped {worst:.3} mm in one 0.5 mm step"
    );
    Ok(())
}

/// The per-sensor variation is fixed for a sensor instance (same seed: same image; another
/// seed: another sensor), and it is there without any per-frame noise.
#[test]
fn each_sensor_seed_is_one_fixed_sensor() -> R {
    let cfg = SensorConfig::default();
    let mut other = cfg.clone();
    other.noise.sensor_seed = 9;
    let mut ideal = cfg.clone();
    ideal.noise.marker_position_sd_mm = 0.0;
    ideal.noise.marker_radius_sd = 0.0;
    let image = |c: &SensorConfig| -> Result<GrayImage, sim::SimError> {
        let mut s = sensor(c);
        s.place(at(-1.0, 5.0));
        s.press()?;
        Ok(s.render(None))
    };
    let a = image(&cfg)?;
    assert_eq!(a, image(&cfg)?);
    assert!(differing_pixels(&a, &image(&other)?) > 50);
    assert!(differing_pixels(&a, &image(&ideal)?) > 50);
    Ok(())
}

/// Press depth is a nuisance the images show: deeper presses widen the contact.
#[test]
fn a_deeper_press_widens_the_contact() -> R {
    let mut s = sensor(&SensorConfig::default());
    let mut counts = Vec::new();
    for depth in [2.5, 3.0, 3.5] {
        s.place(at(-3.0, 0.0));
        s.press_to(depth)?;
        counts.push(s.pins().iter().filter(|p| p.load_mm > 0.0).count());
    }
    assert!(counts[0] < counts[1] && counts[1] < counts[2], "{counts:?}");
    assert!(s.press_to(25.0).is_err() && s.press_to(f64::NAN).is_err());
    Ok(())
}

/// Whole-image shifts, dropped markers and size jitter are not sensor noise: they exist only
/// as opt-in augmentation, off by default; turned on, they change the frame.
#[test]
fn augmentation_is_opt_in_and_off_by_default() -> R {
    let dataset = sim::DatasetConfig::default();
    assert!(!dataset.augment.is_active());
    let mut s = sensor(&SensorConfig::default());
    s.place(at(-1.0, 0.0));
    s.press()?;
    let plain = s.render_frame(Some(3), 0, None);
    assert_eq!(plain, s.render_frame(Some(3), 0, Some(&dataset.augment)));
    let on = sim::AugmentConfig {
        max_shift_fraction: 0.02,
        pin_drop_probability: 0.05,
        pin_radius_jitter: 0.05,
    };
    assert!(differing_pixels(&plain, &s.render_frame(Some(3), 0, Some(&on))) > 100);
    Ok(())
}

/// The slow drift moves the whole pattern smoothly with the frame index: neighbouring frames
/// nearly agree, frames half a period apart do not; with `drift_mm = 0` the index is moot.
#[test]
fn the_slow_drift_is_smooth_in_the_frame_index() -> R {
    let mut cfg = SensorConfig::default();
    cfg.noise.camera_noise_px = 0.0;
    cfg.noise.pixel_flip_probability = 0.0;
    cfg.noise.drift_mm = 0.3;
    let mut s = sensor(&cfg);
    s.place(at(-1.0, 0.0));
    s.press()?;
    let f = |i: u64| s.render_frame(Some(1), i, None);
    let near = differing_pixels(&f(100), &f(101));
    let far = differing_pixels(&f(100), &f(300));
    assert!(near * 10 < far, "near {near}, far {far}");
    let d = sim::render::drift_mm(&cfg.noise, 7);
    assert!(d.0.abs() <= 0.3 && d.1.abs() <= 0.3);
    cfg.noise.drift_mm = 0.0;
    let mut still = sensor(&cfg);
    still.place(at(-1.0, 0.0));
    still.press()?;
    assert_eq!(
        still.render_frame(Some(1), 100, None),
        still.render_frame(Some(1), 300, None)
    );
    Ok(())
}

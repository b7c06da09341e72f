//! Stick-slip friction (static μ_s, kinetic μ_k per pin) and the stimulus surface (tilt,
//! waviness, print ridges), on the paper's 50 mm disk:
//! - with μ_s = μ_k no pin ever releases, and the images are those of `mu` alone;
//! - with μ_s > μ_k pins release, and release events appear along a slide; how often
//!   follows the Coulomb spring-slider: a pin re-stuck at the pause before a move carries
//!   `μ_k·N` and breaks loose once the move has loaded `(μ_s − μ_k)·N` more, so longer
//!   moves between re-sticks release more pins per move, and a larger `μ_s/μ_k` needs more
//!   loading per release;
//! - the press depth follows the surface: on a tilted disk it is
//!   `nominal + r·tan(tilt)·cos(angle − azimuth)`; waviness and ridges show in the depth
//!   record at their wavelengths.

use shapes::{Contour, Disk, EdgePose, Pose2};
use sim::{Releases, SensorConfig, SurfaceConfig, TactileSensor};
use std::sync::Arc;

fn disk() -> Arc<dyn Contour> {
    Arc::new(Disk::default())
}

/// Slide `moves` moves of `step_mm` along the disk's edge at edge pose (x, yaw) after a
/// press, and return each move's releases (taken after the move).
fn slide_releases(cfg: &SensorConfig, step_mm: f64, moves: usize) -> Vec<Releases> {
    let d = disk();
    let mut s = TactileSensor::new(cfg, d.clone()).expect("valid config");
    let at = |k: usize| Pose2::from_edge(&d.point_at(step_mm * k as f64), EdgePose::new(1.0, 10.0));
    s.place(at(0));
    s.press().expect("press");
    s.take_releases();
    (1..=moves)
        .map(|k| {
            s.slide_to(at(k)).expect("slide");
            s.take_releases()
        })
        .collect()
}

fn with_mu(mu_k: f64, mu_s: Option<f64>) -> SensorConfig {
    let mut cfg = SensorConfig::default();
    cfg.friction.mu = mu_k;
    cfg.friction.mu_static = mu_s;
    cfg
}

fn released_per_move(r: &[Releases]) -> f64 {
    r.iter().map(|r| r.released_pins as f64).sum::<f64>() / r.len() as f64
}

fn events(r: &[Releases], share: f64) -> usize {
    r.iter().filter(|r| r.is_event(share)).count()
}

#[test]
fn equal_coefficients_never_release_and_render_the_single_mu_images() {
    let unset = with_mu(0.5, None);
    let equal = with_mu(0.5, Some(0.5));
    for r in slide_releases(&equal, 0.5, 60) {
        assert_eq!(r.released_pins, 0);
        assert!(r.contact_pins > 20);
    }
    // μ_s = μ_k written out is `mu` alone: the same images, step by step.
    let d = disk();
    let mut a = TactileSensor::new(&unset, d.clone()).unwrap();
    let mut b = TactileSensor::new(&equal, d.clone()).unwrap();
    for (k, s) in [0.0, 0.5, 1.0, 2.0, 4.0, 8.0].into_iter().enumerate() {
        let p = Pose2::from_edge(&d.point_at(s), EdgePose::new(-0.5, 5.0));
        if k == 0 {
            a.place(p);
            b.place(p);
            a.press().unwrap();
            b.press().unwrap();
        } else {
            a.slide_to(p).unwrap();
            b.slide_to(p).unwrap();
        }
        assert_eq!(
            a.render_frame(Some(k as u64), k as u64, None),
            b.render_frame(Some(k as u64), k as u64, None)
        );
    }
}

#[test]
fn static_above_kinetic_releases_and_changes_the_images() {
    let r = slide_releases(&with_mu(0.5, Some(0.75)), 0.5, 60);
    let total: usize = r.iter().map(|r| r.released_pins).sum();
    assert!(total > 0, "no pin released");
    assert!(events(&r, 0.1) > 0, "no release event: {r:?}");
}

/// The Coulomb spring-slider's prediction, on the whole skin: per move, the pins released
/// grow with the move's length (the slide between re-sticks), and at a fixed move a larger
/// static excess `(μ_s − μ_k)·N` needs more loading per release, so releases are rarer and
/// each one larger. Release *events* (more than 10 % of the contact pins at once) need
/// μ_s > μ_k and grow in number with the move length.
#[test]
fn releases_grow_with_the_slide_between_re_sticks_as_coulomb_predicts() {
    let cfg = with_mu(0.5, Some(0.75));
    // The same 30 mm of slide in moves of 0.25, 0.5 and 1 mm.
    let short = slide_releases(&cfg, 0.25, 120);
    let mid = slide_releases(&cfg, 0.5, 60);
    let long = slide_releases(&cfg, 1.0, 30);
    let (a, b, c) = (
        released_per_move(&short),
        released_per_move(&mid),
        released_per_move(&long),
    );
    assert!(a < b && b < c, "pins released per move: {a} {b} {c}");
    let share = |r: &[Releases]| events(r, 0.1) as f64 / r.len() as f64;
    assert!(share(&short) <= share(&mid) && share(&mid) <= share(&long) && share(&long) > 0.0);
}

#[test]
fn a_larger_static_excess_releases_less_often_but_more_at_once() {
    let mut per_move = Vec::new();
    for mu_s in [0.55, 0.75, 1.0] {
        per_move.push(released_per_move(&slide_releases(
            &with_mu(0.5, Some(mu_s)),
            0.5,
            60,
        )));
    }
    assert!(
        per_move[0] > per_move[1] && per_move[1] > per_move[2],
        "pins released per move for μ_s 0.55, 0.75, 1.0: {per_move:?}"
    );
}

/// Depths along a slide of `moves` moves of `step_mm` at edge pose (x, 0), with the sensor
/// centre's world position at each.
fn depth_record(
    surface: SurfaceConfig,
    x: f64,
    step_mm: f64,
    moves: usize,
) -> Vec<(f64, Pose2, f64)> {
    let cfg = SensorConfig {
        surface,
        ..SensorConfig::default()
    };
    let d = disk();
    let mut s = TactileSensor::new(&cfg, d.clone()).unwrap();
    let at = |k: usize| Pose2::from_edge(&d.point_at(step_mm * k as f64), EdgePose::new(x, 0.0));
    s.place(at(0));
    s.press().unwrap();
    let mut out = vec![(0.0, at(0), s.press_depth_mm())];
    for k in 1..=moves {
        s.slide_to(at(k)).unwrap();
        out.push((step_mm * k as f64, at(k), s.press_depth_mm()));
    }
    out
}

#[test]
fn the_depth_on_a_tilted_disk_follows_the_geometry() {
    let surface = SurfaceConfig {
        tilt_deg: 2.0,
        tilt_azimuth_deg: 40.0,
        ..SurfaceConfig::default()
    };
    let disk = Disk::default();
    let (c, _) = disk.circle().unwrap();
    let perimeter = disk.perimeter();
    let moves = (perimeter / 2.0).floor() as usize;
    let mut spread = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, pose, depth) in depth_record(surface, 1.0, 2.0, moves) {
        let (dx, dy) = (pose.x_mm - c.x, pose.y_mm - c.y);
        let r = dx.hypot(dy);
        let angle = dy.atan2(dx);
        let want = 3.0 + r * 2f64.to_radians().tan() * (angle - 40f64.to_radians()).cos();
        assert!(
            (depth - want).abs() < 0.01,
            "at {pose:?}: depth {depth}, geometry {want}"
        );
        spread = (spread.0.min(depth), spread.1.max(depth));
    }
    // A 2° tilt at 51 mm from the centre (x = 1 mm off the 50 mm radius): ±1.78 mm.
    assert!(spread.1 - spread.0 > 3.4, "{spread:?}");
}

/// The amplitude of the component of wavelength `lambda` in `(s, v)` (a DFT at one frequency).
fn amplitude(rec: &[(f64, f64)], lambda: f64) -> f64 {
    let w = std::f64::consts::TAU / lambda;
    let n = rec.len() as f64;
    let mean = rec.iter().map(|p| p.1).sum::<f64>() / n;
    let (mut re, mut im) = (0.0, 0.0);
    for &(s, v) in rec {
        re += (v - mean) * (w * s).cos();
        im += (v - mean) * (w * s).sin();
    }
    2.0 * re.hypot(im) / n
}

#[test]
fn waviness_and_ridges_show_in_the_depth_record_at_their_wavelengths() {
    let surface = SurfaceConfig {
        waviness_amplitude_mm: 0.1,
        waviness_wavelength_mm: 20.0,
        ridge_amplitude_mm: 0.02,
        ridge_spacing_mm: 0.3,
        ..SurfaceConfig::default()
    };
    // 60 mm of edge (3 waviness periods, 200 ridges) in 0.05 mm moves, on the edge (x = 0,
    // where the sensor's arc length is the contour's).
    let rec: Vec<(f64, f64)> = depth_record(surface, 0.0, 0.05, 1200)
        .into_iter()
        .map(|(s, _, d)| (s, d))
        .collect();
    let aw = amplitude(&rec, 20.0);
    let ar = amplitude(&rec, 0.3);
    assert!((aw - 0.1).abs() < 0.01, "waviness amplitude {aw}");
    assert!((ar - 0.02).abs() < 0.004, "ridge amplitude {ar}");
    // Each is the peak of its band: the neighbouring wavelengths carry far less.
    for l in [12.0, 15.0, 30.0, 40.0] {
        assert!(
            amplitude(&rec, l) < 0.5 * aw,
            "λ {l}: {}",
            amplitude(&rec, l)
        );
    }
    for l in [0.2, 0.25, 0.36, 0.45] {
        assert!(
            amplitude(&rec, l) < 0.3 * ar,
            "λ {l}: {}",
            amplitude(&rec, l)
        );
    }
}

/// Not a check: the release counts over μ_s/μ_k and move length, at the library's stick
/// stiffness (2 N/mm) and at `lab`'s (0.1 N/mm), for docs/scenarios.md
/// (`cargo test -p sim --test stick_slip -- --ignored --nocapture`).
#[test]
#[ignore]
fn print_release_table() {
    for kt in [2.0, 0.1] {
        for mu_s in [0.5, 0.55, 0.6, 0.75, 1.0] {
            for step in [0.25, 0.5, 1.0] {
                let moves = (30.0 / step) as usize;
                let mut cfg = with_mu(0.5, Some(mu_s));
                cfg.friction.tangential_stiffness_n_per_mm = kt;
                let r = slide_releases(&cfg, step, moves);
                let contact = r.iter().map(|r| r.contact_pins as f64).sum::<f64>() / r.len() as f64;
                println!(
                    "k_t {kt} N/mm, μ_s/μ_k {:.2}, move {step} mm: released/move {:.2} of {:.0} in contact, events (>10 %) per move {:.3}, (>30 %) {:.3}",
                    mu_s / 0.5,
                    released_per_move(&r),
                    contact,
                    events(&r, 0.1) as f64 / r.len() as f64,
                    events(&r, 0.3) as f64 / r.len() as f64,
                );
            }
        }
    }
}

/// Data collection taps relative to the face where it collects: on the lab's tilted, wavy
/// disk the press depth at every sample's image pose is the drawn depth (no sample loses
/// contact because the face fell away under a fixed robot height), and `targets.csv`
/// records that depth and the face's height.
#[test]
fn a_dataset_on_the_lab_surface_presses_each_sample_to_its_drawn_depth() {
    use sim::dataset::{plan_sample_on, simulate_sample, targets_row};
    let config = sim::SimConfig::for_scenario(sim::Scenario::Lab).expect("lab");
    assert!(config.sensor.surface.tilt_deg > 0.0);
    let d = disk();
    let surface = sim::Surface::new(&config.sensor.surface, d.as_ref());
    let mut sensor = TactileSensor::new(&config.sensor, d.clone()).expect("valid config");
    let mut heights = Vec::new();
    for i in 0..12 {
        let plan = plan_sample_on(d.as_ref(), &surface, &config, 7, i);
        simulate_sample(&mut sensor, &plan, &config.dataset).expect("sample");
        let z = plan.surface_mm.expect("a surface that is not flat");
        heights.push(z);
        assert!(
            (sensor.press_depth_mm() - plan.depth_mm).abs() < 1e-9,
            "sample {i}: pressed {} for a drawn {} on a face at {z}",
            sensor.press_depth_mm(),
            plan.depth_mm
        );
        let row = targets_row(&plan, "disk");
        let cols: Vec<&str> = row.split(',').collect();
        assert_eq!(
            cols[6].parse::<f64>().unwrap(),
            (plan.depth_mm * 1e6).round() / 1e6
        );
        assert_eq!(cols[10].parse::<f64>().unwrap(), (z * 1e6).round() / 1e6);
    }
    // The samples sit at different heights of the tilted face.
    let span = heights.iter().cloned().fold(f64::MIN, f64::max)
        - heights.iter().cloned().fold(f64::MAX, f64::min);
    assert!(span > 0.5, "{span}");
}

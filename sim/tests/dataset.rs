//! Dataset generation: folder format, determinism across thread counts, refusal of a
//! non-empty folder, overwrite, and resume after an interruption.

use sim::dataset::{generate, ExistingOutput, GenerateConfig, GenerateOptions, TARGETS_HEADER};
use sim::{SimConfig, SimError};
use std::collections::BTreeMap;
use std::path::Path;

type R = Result<(), Box<dyn std::error::Error>>;

fn cfg(samples: usize, seed: u64) -> GenerateConfig {
    GenerateConfig {
        samples,
        seed,
        config: SimConfig::default(),
    }
}

fn opts(threads: usize, existing: ExistingOutput) -> GenerateOptions {
    GenerateOptions { threads, existing }
}

/// Every file under `dir` (relative path → bytes).
fn snapshot(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("readable dir").flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p
                    .strip_prefix(dir)
                    .expect("under dir")
                    .display()
                    .to_string();
                out.insert(rel, std::fs::read(&p).expect("readable file"));
            }
        }
    }
    out
}

fn shape(name: &str) -> std::sync::Arc<dyn shapes::Contour> {
    shapes::builtin(name).expect("built-in shape")
}

#[test]
fn one_and_two_threads_give_identical_bytes_in_the_documented_format() -> R {
    let a = tempfile::tempdir()?;
    let b = tempfile::tempdir()?;
    let c = cfg(12, 99);
    let sa = generate(
        &c,
        shape("disk"),
        a.path(),
        &opts(1, ExistingOutput::Refuse),
        &|| {},
    )?;
    let sb = generate(
        &c,
        shape("disk"),
        b.path(),
        &opts(2, ExistingOutput::Refuse),
        &|| {},
    )?;
    assert_eq!((sa.written, sa.skipped, sa.cap_hits), (12, 0, 0));
    assert_eq!(sb.written, 12);
    let (fa, fb) = (snapshot(a.path()), snapshot(b.path()));
    assert_eq!(fa, fb);
    assert_eq!(fa.len(), 12 + 2, "{:?}", fa.keys().collect::<Vec<_>>());

    let targets = String::from_utf8(fa["targets.csv"].clone())?;
    let mut lines = targets.lines();
    assert_eq!(lines.next(), Some(TARGETS_HEADER));
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    assert_eq!(rows.len(), 12);
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r.len(), 10);
        assert_eq!(r[0], format!("{i:06}.png"));
        let x: f64 = r[1].parse()?;
        let yaw: f64 = r[2].parse()?;
        let (sx, sy, syaw): (f64, f64, f64) = (r[3].parse()?, r[4].parse()?, r[5].parse()?);
        assert!(
            (-5.0..=5.0).contains(&x) && (-45.0..=45.0).contains(&yaw),
            "{r:?}"
        );
        assert!(
            sx.abs() <= 5.0 && sy.abs() <= 5.0 && syaw.abs() <= 5.0,
            "{r:?}"
        );
        let depth: f64 = r[6].parse()?;
        assert!((0.5..=4.5).contains(&depth), "{r:?}");
        assert_eq!(r[8], "disk");
        let _: u64 = r[9].parse()?;
        let img = image::open(a.path().join("images").join(&r[0]))?.to_luma8();
        assert_eq!((img.width(), img.height()), (128, 128));
        assert!(img.as_raw().iter().all(|&p| p == 0 || p == 255));
    }
    let meta: serde_json::Value = serde_json::from_slice(&fa["meta.json"])?;
    assert_eq!(meta["master_seed"], 99);
    assert_eq!(meta["count"], 12);
    assert_eq!(meta["shape"], "disk");
    assert_eq!(
        meta["config"]["sensor"]["geometry"]["dome_radius_mm"].as_f64(),
        Some(20.0)
    );
    assert!(meta["crate_version"].is_string());
    // The sensor instance every image came from.
    assert_eq!(meta["config"]["sensor"]["noise"]["sensor_seed"], 0);
    // A different seed gives a different dataset.
    let d = tempfile::tempdir()?;
    generate(
        &cfg(12, 100),
        shape("disk"),
        d.path(),
        &opts(2, ExistingOutput::Refuse),
        &|| {},
    )?;
    assert_ne!(snapshot(d.path())["targets.csv"], fa["targets.csv"]);
    Ok(())
}

#[test]
fn a_non_empty_folder_is_refused_unless_forced() -> R {
    let dir = tempfile::tempdir()?;
    std::fs::write(dir.path().join("notes.txt"), "mine")?;
    let e = generate(
        &cfg(3, 1),
        shape("disk"),
        dir.path(),
        &opts(1, ExistingOutput::Refuse),
        &|| {},
    )
    .unwrap_err();
    assert!(matches!(e, SimError::NotEmpty { .. }), "{e}");
    assert!(e.to_string().contains("--force"));
    let s = generate(
        &cfg(3, 1),
        shape("disk"),
        dir.path(),
        &opts(1, ExistingOutput::Overwrite),
        &|| {},
    )?;
    assert_eq!(s.written, 3);
    // Overwrite with fewer samples leaves no stale images, and keeps the user's own file.
    generate(
        &cfg(2, 1),
        shape("disk"),
        dir.path(),
        &opts(1, ExistingOutput::Overwrite),
        &|| {},
    )?;
    let files = snapshot(dir.path());
    assert!(files.contains_key("notes.txt"));
    assert_eq!(files.keys().filter(|k| k.ends_with(".png")).count(), 2);
    Ok(())
}

#[test]
fn resume_completes_an_interrupted_run_without_redoing_finished_samples() -> R {
    let full = tempfile::tempdir()?;
    let c = cfg(10, 5);
    generate(
        &c,
        shape("clover"),
        full.path(),
        &opts(2, ExistingOutput::Refuse),
        &|| {},
    )?;
    let expected = snapshot(full.path());

    // An "interrupted" run: targets.csv not yet written, some images missing, one temporary
    // left half-written.
    let part = tempfile::tempdir()?;
    for (name, bytes) in &expected {
        let even = name
            .trim_start_matches("images/")
            .trim_end_matches(".png")
            .parse::<usize>()
            .is_ok_and(|i| i % 2 == 0);
        let keep = name == "meta.json" || (name.ends_with(".png") && even);
        if keep {
            let p = part.path().join(name);
            std::fs::create_dir_all(p.parent().expect("has parent"))?;
            std::fs::write(p, bytes)?;
        }
    }
    std::fs::create_dir_all(part.path().join("images"))?;
    std::fs::write(part.path().join("images/.000003.png.tmp"), b"half")?;
    let missing = 10
        - snapshot(part.path())
            .keys()
            .filter(|k| k.ends_with(".png"))
            .count();
    assert!(missing > 0);
    let counted = std::sync::atomic::AtomicUsize::new(0);
    let s = generate(
        &c,
        shape("clover"),
        part.path(),
        &opts(1, ExistingOutput::Resume),
        &|| {
            counted.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        },
    )?;
    assert_eq!(s.written, missing);
    assert_eq!(s.skipped, 10 - missing);
    assert_eq!(counted.into_inner(), 10);
    assert_eq!(snapshot(part.path()), expected);

    // Resuming with a different seed is refused and names the difference.
    let e = generate(
        &cfg(10, 6),
        shape("clover"),
        part.path(),
        &opts(1, ExistingOutput::Resume),
        &|| {},
    )
    .unwrap_err();
    assert!(e.to_string().contains("master_seed"), "{e}");
    Ok(())
}

#[test]
fn resume_remakes_a_truncated_image_and_a_locked_folder_is_refused() -> R {
    let dir = tempfile::tempdir()?;
    let c = cfg(4, 9);
    generate(
        &c,
        shape("disk"),
        dir.path(),
        &opts(1, ExistingOutput::Refuse),
        &|| {},
    )?;
    let expected = snapshot(dir.path());
    // No lock is left behind by a finished run.
    assert!(!dir.path().join(sim::lock::LOCK_FILE).exists());
    // A truncated PNG (as a kill during a copy leaves it) is not kept.
    let img = dir.path().join("images/000002.png");
    let bytes = std::fs::read(&img)?;
    std::fs::write(&img, &bytes[..bytes.len() / 2])?;
    let s = generate(
        &c,
        shape("disk"),
        dir.path(),
        &opts(1, ExistingOutput::Resume),
        &|| {},
    )?;
    assert_eq!((s.written, s.skipped), (1, 3));
    assert_eq!(snapshot(dir.path()), expected);
    // While another live process holds the folder (pid 1 always lives), a second generate
    // is refused and touches nothing.
    if cfg!(target_os = "linux") {
        let lock = dir.path().join(sim::lock::LOCK_FILE);
        std::fs::write(&lock, "1\n")?;
        let e = generate(
            &c,
            shape("disk"),
            dir.path(),
            &opts(1, ExistingOutput::Resume),
            &|| {},
        )
        .unwrap_err();
        assert!(matches!(e, SimError::Locked { pid: 1, .. }), "{e}");
        std::fs::remove_file(&lock)?;
        assert_eq!(snapshot(dir.path()), expected);
    }
    Ok(())
}

#[test]
fn zero_samples_and_bad_ranges_are_errors() -> R {
    let dir = tempfile::tempdir()?;
    let e = generate(
        &cfg(0, 1),
        shape("disk"),
        dir.path(),
        &opts(1, ExistingOutput::Refuse),
        &|| {},
    )
    .unwrap_err();
    assert!(e.to_string().contains("samples"), "{e}");
    let mut bad = cfg(2, 1);
    bad.config.dataset.x_range_mm = [3.0, -3.0];
    let e = generate(
        &bad,
        shape("disk"),
        dir.path(),
        &opts(1, ExistingOutput::Refuse),
        &|| {},
    )
    .unwrap_err();
    assert!(e.to_string().contains("dataset.x_range_mm"), "{e}");
    Ok(())
}

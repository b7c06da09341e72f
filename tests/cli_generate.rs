//! End-to-end tests of `generate`, `render` and `montage` through the binary: outputs,
//! determinism across `--threads`, and one-line errors with exit code 2 for bad input.

mod common;
use common::{bench, s as p};
use std::path::Path;
use std::process::Output;

type R = Result<(), Box<dyn std::error::Error>>;

/// Exit code 2 and a single `error:` line on stderr containing every one of `needles`.
fn assert_fails_with(out: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "not one line: {err}");
    assert!(lines[0].starts_with("error:"), "{err}");
    for n in needles {
        assert!(lines[0].contains(n), "{n:?} missing from: {err}");
    }
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v = Vec::new();
    for sub in ["", "images"] {
        let d = dir.join(sub);
        for e in std::fs::read_dir(&d).expect("dir").flatten() {
            if e.path().is_file() {
                v.push((
                    format!("{sub}/{}", e.file_name().to_string_lossy()),
                    std::fs::read(e.path()).expect("file"),
                ));
            }
        }
    }
    v.sort();
    v
}

#[test]
fn generate_is_byte_identical_at_one_and_two_threads_and_guards_its_folder() -> R {
    let tmp = tempfile::tempdir()?;
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    for (dir, t) in [(&a, "1"), (&b, "2")] {
        let out = bench(&[
            "generate",
            "--samples",
            "8",
            "--seed",
            "3",
            "--out",
            p(dir),
            "--threads",
            t,
            "--shape",
            "teardrop",
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let fa = files(&a);
    assert_eq!(fa, files(&b));
    assert_eq!(fa.iter().filter(|(n, _)| n.ends_with(".png")).count(), 8);
    let targets = std::fs::read_to_string(a.join("targets.csv"))?;
    assert!(targets.starts_with(
        "sensor_image,pose_x_mm,pose_yaw_deg,shear_x_mm,shear_y_mm,shear_yaw_deg,press_depth_mm,contour_s_mm,shape,seed,surface_height_mm\n"
    ));
    assert_eq!(targets.lines().count(), 9);
    assert!(targets.lines().skip(1).all(|l| l.contains(",teardrop,")));

    // A non-empty folder is refused, --force overwrites, --resume completes.
    let again = bench(&["generate", "--samples", "8", "--seed", "3", "--out", p(&a)]);
    assert_fails_with(&again, &[p(&a), "not empty"]);
    std::fs::remove_file(a.join("images/000005.png"))?;
    std::fs::remove_file(a.join("targets.csv"))?;
    let resumed = bench(&[
        "generate",
        "--samples",
        "8",
        "--seed",
        "3",
        "--out",
        p(&a),
        "--shape",
        "teardrop",
        "--resume",
    ]);
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    assert!(String::from_utf8_lossy(&resumed.stdout).contains("wrote 1 samples"));
    assert_eq!(files(&a), fa);
    let forced = bench(&[
        "generate",
        "--samples",
        "2",
        "--seed",
        "4",
        "--out",
        p(&a),
        "--force",
    ]);
    assert!(
        forced.status.success(),
        "{}",
        String::from_utf8_lossy(&forced.stderr)
    );
    assert_eq!(
        std::fs::read_to_string(a.join("targets.csv"))?
            .lines()
            .count(),
        3
    );
    Ok(())
}

#[test]
fn bad_input_gives_one_line_naming_the_field_or_file() -> R {
    let tmp = tempfile::tempdir()?;
    let out = tmp.path().join("ds");
    assert_fails_with(
        &bench(&["generate", "--samples", "0", "--out", p(&out)]),
        &["--samples"],
    );
    let write = |name: &str, text: &str| -> std::path::PathBuf {
        let f = tmp.path().join(name);
        std::fs::write(&f, text).expect("write config");
        f
    };
    let unknown = write("unknown.toml", "[sensor.friction]\nmu = 0.4\nmuu = 0.3\n");
    assert_fails_with(
        &bench(&[
            "generate",
            "--samples",
            "2",
            "--out",
            p(&out),
            "--config",
            p(&unknown),
        ]),
        &["unknown.toml", "muu"],
    );
    let deep = write("deep.toml", "[sensor.contact]\ndepth_mm = 25.0\n");
    assert_fails_with(
        &bench(&[
            "render",
            "--x",
            "0",
            "--yaw",
            "0",
            "--out",
            p(&out),
            "--config",
            p(&deep),
        ]),
        &["deep.toml", "contact.depth_mm"],
    );
    let negative = write("neg.toml", "[sensor.geometry]\npin_spacing_mm = -2.8\n");
    assert_fails_with(
        &bench(&[
            "generate",
            "--samples",
            "2",
            "--out",
            p(&out),
            "--config",
            p(&negative),
        ]),
        &["neg.toml", "geometry.pin_spacing_mm"],
    );
    let missing = tmp.path().join("no-such-shape.csv");
    assert_fails_with(
        &bench(&[
            "generate",
            "--samples",
            "2",
            "--out",
            p(&out),
            "--shape",
            p(&missing),
        ]),
        &["no-such-shape.csv"],
    );
    assert!(
        !out.exists(),
        "a failed run must not create the output folder"
    );
    Ok(())
}

#[test]
fn render_and_montage_write_binary_images() -> R {
    let tmp = tempfile::tempdir()?;
    let one = tmp.path().join("one.png");
    let out = bench(&[
        "render",
        "--x",
        "-1.5",
        "--yaw",
        "20",
        "--shear-y",
        "3",
        "--shape",
        "clover",
        "--out",
        p(&one),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let img = image::open(&one)?.to_luma8();
    assert_eq!((img.width(), img.height()), (128, 128));
    assert!(img.as_raw().iter().all(|&v| v == 0 || v == 255));
    let grid = tmp.path().join("grid.png");
    let out = bench(&[
        "montage",
        "--out",
        p(&grid),
        "--xs",
        "-3,0,3",
        "--yaws",
        "-30,30",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m = image::open(&grid)?.to_luma8();
    assert_eq!((m.width(), m.height()), (3 * 128 + 4 * 4, 2 * 128 + 3 * 4));
    Ok(())
}

//! `servo` stopped by a signal, and what it must never do to a folder: SIGINT/SIGTERM
//! finish the current step and write the trajectory so far with metrics of status
//! `interrupted` (exit 130); a non-empty `--out` is refused; an ABB run with no hardware
//! config gets the built-in workspace box.

mod common;
use common::{bench, s, spawn_bench};
use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

type R = Result<(), Box<dyn std::error::Error>>;

/// A slow lap: 0.05 mm steps around the disk (several thousand steps), the oracle (no
/// network) and no image noise.
const SLOW: &str = "shape = \"disk\"\nestimator = \"oracle\"\n[sim]\nimage_noise = false\n\
                    [servo.pi]\nstep_mm = 0.05\n";

fn rows(path: &Path) -> usize {
    std::fs::read_to_string(path)
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

/// Wait (bounded) until the run has streamed `n` rows, then send `signal` with `kill`.
fn signal_after_rows(child: &mut Child, traj: &Path, n: usize, signal: &str) -> R {
    let t0 = Instant::now();
    while rows(traj) < n {
        if let Some(status) = child.try_wait()? {
            return Err(format!("servo exited early: {status:?}").into());
        }
        if t0.elapsed() > Duration::from_secs(120) {
            child.kill()?;
            return Err("no rows streamed within 120 s".into());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let st = Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status()?;
    assert!(st.success());
    Ok(())
}

fn check_interrupted(out: &Path, stderr: &str) -> R {
    let metrics: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json"))?)?;
    assert_eq!(metrics["status"], "interrupted", "{metrics}");
    let steps = metrics["steps"].as_u64().ok_or("no steps")? as usize;
    // Every finished step is in the trajectory, one row each, the last one complete.
    assert_eq!(rows(&out.join("trajectory.csv")), steps);
    let text = std::fs::read_to_string(out.join("trajectory.csv"))?;
    let last = text.lines().last().ok_or("empty")?;
    assert_eq!(last.split(',').count(), 22, "{last}");
    assert!(text.ends_with('\n'));
    assert!(
        metrics["s100_percent"].is_null(),
        "no S100 for an open path"
    );
    assert!(stderr.contains("interrupted after"), "{stderr}");
    Ok(())
}

#[test]
fn sigint_during_servo_keeps_the_trajectory_and_writes_status_interrupted() -> R {
    let tmp = tempfile::tempdir()?;
    let cfg = tmp.path().join("slow.toml");
    std::fs::write(&cfg, SLOW)?;
    let out = tmp.path().join("run");
    let mut child = spawn_bench(&["servo", "--config", s(&cfg), "--out", s(&out)])?;
    signal_after_rows(&mut child, &out.join("trajectory.csv"), 20, "-INT")?;
    let done = child.wait_with_output()?;
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{stderr}");
    check_interrupted(&out, &stderr)?;
    assert!(String::from_utf8_lossy(&done.stdout).contains("interrupted after"));
    assert!(out.join("trajectory.png").exists());
    Ok(())
}

#[cfg(feature = "hardware")]
#[test]
fn sigterm_during_an_abb_servo_keeps_the_trajectory_and_writes_status_interrupted() -> R {
    use std::io::{BufRead, BufReader};
    let tmp = tempfile::tempdir()?;
    let cfg = tmp.path().join("slow.toml");
    std::fs::write(&cfg, SLOW)?;
    let mut emu = Command::new(env!("CARGO_BIN_EXE_tactile-bench"))
        .args(["abb-emulator", "--addr", "127.0.0.1:0", "--clients", "1"])
        .args(["--no-noise"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()?;
    let mut lines = BufReader::new(emu.stderr.take().ok_or("no stderr")?).lines();
    let banner = lines.next().ok_or("no banner")??;
    let addr = banner
        .split_whitespace()
        .find(|w| w.starts_with("127.0.0.1:"))
        .ok_or("no address")?
        .to_string();
    std::thread::spawn(move || lines.for_each(drop));
    let out = tmp.path().join("run");
    let mut child = spawn_bench(&[
        "servo",
        "--config",
        s(&cfg),
        "--out",
        s(&out),
        "--backend",
        "abb",
        "--robot",
        &addr,
    ])?;
    signal_after_rows(&mut child, &out.join("trajectory.csv"), 10, "-TERM")?;
    let done = child.wait_with_output()?;
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{stderr}");
    check_interrupted(&out, &stderr)?;
    // The run ended with `close`, so the one-client emulator exits on its own.
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = emu.try_wait()? {
            break Some(st);
        }
        if t0.elapsed() > Duration::from_secs(20) {
            emu.kill()?;
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.ok_or("the emulator did not exit")?.success());
    Ok(())
}

#[test]
fn servo_refuses_a_non_empty_out_folder() -> R {
    let tmp = tempfile::tempdir()?;
    let out = tmp.path().join("run");
    std::fs::create_dir(&out)?;
    std::fs::write(out.join("notes.txt"), "mine")?;
    let r = bench(&[
        "servo",
        "--estimator",
        "oracle",
        "--shape",
        "disk",
        "--out",
        s(&out),
    ]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("--out") && err.contains("is not empty"),
        "{err}"
    );
    assert_eq!(std::fs::read_to_string(out.join("notes.txt"))?, "mine");
    assert_eq!(std::fs::read_dir(&out)?.count(), 1);
    Ok(())
}

#[cfg(feature = "hardware")]
#[test]
fn abb_without_a_hardware_config_keeps_the_builtin_workspace_box() -> R {
    // A 5 m circle: the shape's own box would allow it; the built-in ±100 mm box does not,
    // and the refusal comes before the first move is sent (a listener that accepts and
    // answers nothing would make the run time out instead).
    use hardware::emulator::{serve_fresh, EmulatorConfig};
    let tmp = tempfile::tempdir()?;
    let huge = tmp.path().join("huge.csv");
    let mut csv = String::from("x_mm,y_mm\n");
    for i in 0..360 {
        let a = (i as f64).to_radians();
        csv.push_str(&format!("{},{}\n", 5000.0 * a.cos(), 5000.0 * a.sin()));
    }
    std::fs::write(&huge, csv)?;
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    let addr = listener.local_addr()?.to_string();
    let emu = std::thread::spawn(move || {
        let robot = || {
            tactile_bench::backend::SimRobot::new(
                &sim::SensorConfig::default(),
                std::sync::Arc::new(shapes::Disk::default()),
                Default::default(),
            )
        };
        serve_fresh(&listener, Some(1), &EmulatorConfig::default(), robot).map(|e| {
            let s = e.map(|e| e.state().clone());
            s.map(|s| (s.moves, s.closes))
        })
    });
    let out = tmp.path().join("run");
    let r = bench(&[
        "servo",
        "--backend",
        "abb",
        "--robot",
        &addr,
        "--estimator",
        "oracle",
        "--shape",
        s(&huge),
        "--out",
        s(&out),
    ]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("outside the workspace box x [-100.0, 100.0]"),
        "{err}"
    );
    let (moves, closes) = emu.join().unwrap()?.ok_or("no client")?;
    assert_eq!(moves, 0, "no move reached the arm");
    assert_eq!(closes, 1, "the run ended with close");
    // A real arm (an address off this machine) with no config: refused before connecting.
    let r = bench(&[
        "servo",
        "--backend",
        "abb",
        "--robot",
        "192.0.2.1:5000",
        "--estimator",
        "oracle",
        "--shape",
        "disk",
        "--out",
        s(&tmp.path().join("real")),
    ]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(err.contains("needs --hardware-config"), "{err}");
    // A run that cannot start writes nothing (a fixed retry may use the same --out).
    assert!(!tmp.path().join("real").exists());
    Ok(())
}

#[test]
fn a_second_signal_right_after_the_first_still_writes_the_status() -> R {
    // Issue 38: a second SIGINT or SIGTERM within 10 ms of the first ended `servo` with
    // exit 1, no message and no metrics.json.
    let tmp = tempfile::tempdir()?;
    let cfg = tmp.path().join("slow.toml");
    std::fs::write(&cfg, SLOW)?;
    let out = tmp.path().join("run");
    let mut child = spawn_bench(&["servo", "--config", s(&cfg), "--out", s(&out)])?;
    signal_after_rows(&mut child, &out.join("trajectory.csv"), 20, "-INT")?;
    let st = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()?;
    assert!(st.success());
    let done = child.wait_with_output()?;
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{stderr}");
    check_interrupted(&out, &stderr)
}

#[test]
fn sigint_during_an_experiment_writes_the_summary_and_exits_130() -> R {
    // Issue 38: `experiment` had no SIGINT handling: it died at once and left no status.
    let tmp = tempfile::tempdir()?;
    let cfg = tmp.path().join("sweep.toml");
    std::fs::write(&cfg, SLOW.replace("estimator", "seed = [1, 2]\nestimator"))?;
    let out = tmp.path().join("sweep");
    let mut child = spawn_bench(&["experiment", s(&cfg), "--out", s(&out), "--jobs", "1"])?;
    signal_after_rows(
        &mut child,
        &out.join("s1").join("trajectory.csv"),
        20,
        "-INT",
    )?;
    let done = child.wait_with_output()?;
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains("interrupted: 2 of 2 runs not finished"),
        "{stderr}"
    );
    let summary = std::fs::read_to_string(out.join("summary.csv"))?;
    let stopped = summary
        .lines()
        .filter(|l| l.contains(",interrupted,"))
        .count();
    assert_eq!(stopped, 2, "{summary}");
    let metrics: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("s1").join("metrics.json"))?)?;
    assert_eq!(metrics["status"], "interrupted");
    Ok(())
}

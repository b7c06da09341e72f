//! `tactile-bench abb-emulator` as a process: it listens on the address given (port 0 picks
//! a free one and the banner names it), serves the client through the real TCP client, and
//! exits 0 after `--clients 1`. Bad arguments exit 2 with a one-line error.
#![cfg(feature = "hardware")]

mod common;

use controller::Robot;
use hardware::config::HardwareConfig;
use hardware::AbbRobot;
use shapes::{Contour, Disk, EdgePose, Pose2};
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tactile-bench"))
}

/// Start `abb-emulator` on a free loopback port with `extra` arguments; returns the child
/// and the address from its banner. The rest of its stderr is drained by a thread (a
/// closed pipe would make its last message fail).
fn spawn_emulator(extra: &[&str]) -> Result<(Child, String), Box<dyn std::error::Error>> {
    let mut child = bin()
        .args(["abb-emulator", "--addr", "127.0.0.1:0", "--clients", "1"])
        .args(extra)
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()?;
    let stderr = child.stderr.take().ok_or("no stderr")?;
    let mut lines = BufReader::new(stderr).lines();
    let banner = lines.next().ok_or("no banner")??;
    let addr = banner
        .split_whitespace()
        .find(|w| w.starts_with("127.0.0.1:"))
        .ok_or_else(|| format!("no address in {banner:?}"))?
        .to_string();
    std::thread::spawn(move || lines.for_each(drop));
    Ok((child, addr))
}

/// Wait (bounded) for `child` to exit on its own; kill it (by its handle) past 10 s.
fn wait_bounded(child: &mut Child) -> Result<Option<std::process::ExitStatus>, std::io::Error> {
    let t0 = Instant::now();
    loop {
        if let Some(s) = child.try_wait()? {
            return Ok(Some(s));
        }
        if t0.elapsed() > Duration::from_secs(10) {
            child.kill()?;
            let _ = child.wait();
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn emulator_process_serves_one_client_and_exits() -> Result<(), Box<dyn std::error::Error>> {
    let (mut child, addr) = spawn_emulator(&["--shape", "disk", "--seed", "3"])?;
    let run = || -> Result<(), Box<dyn std::error::Error>> {
        let mut robot = AbbRobot::connect(&addr, HardwareConfig::default())?;
        assert!(robot.info().contains("abb-emulator"));
        let disk = Disk::default();
        let start = Pose2::from_edge(&disk.point_at(0.0), EdgePose::new(0.0, 0.0));
        robot.move_to(start)?;
        let e = robot.true_edge_pose().ok_or("no truth")?;
        assert!(e.x_mm.abs() < 1e-4 && e.yaw_deg.abs() < 1e-3, "{e:?}");
        let img = robot.read_image()?;
        assert_eq!(img.dimensions(), (128, 128));
        let white = img.pixels().filter(|p| p.0[0] == 255).count();
        assert!(
            white > 100 && white < 128 * 128 - 100,
            "{white} white pixels"
        );
        assert!(disk.signed_distance(robot.pose()?.position()).abs() < 1e-4);
        robot.close()?;
        Ok(())
    };
    let res = run();
    let status = wait_bounded(&mut child)?;
    res?;
    let status = status.ok_or("the emulator did not exit after its client")?;
    assert!(status.success(), "{status:?}");
    Ok(())
}

#[test]
fn emulator_bad_arguments_are_one_line_errors() -> Result<(), Box<dyn std::error::Error>> {
    let out = bin()
        .args([
            "abb-emulator",
            "--addr",
            "127.0.0.1:0",
            "--shape",
            "/no/such.csv",
        ])
        .output()?;
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.starts_with("error:") && err.contains("/no/such.csv"),
        "{err}"
    );
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");

    let out = bin()
        .args(["abb-emulator", "--addr", "not-an-address"])
        .output()?;
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("not-an-address"), "{err}");
    Ok(())
}

const TINY_TRAIN: &str = r#"
epochs = 1
batch_size = 8
lr = 0.003
seed = 3
val_fraction = 0.2
test_fraction = 0.2
[net]
width = 4
stem_stride = 4
hidden = 32
"#;

/// `servo --backend abb` through the emulator process: the whole CLI path (job config,
/// backend, limiter, the TCP client, images rendered by the emulator's simulator, a
/// network estimator). The emulator drops the connection on its 5th move, so the run
/// fails with a connection error, exit 2, and the trajectory so far on disk.
#[test]
fn servo_through_the_emulator_saves_the_trajectory_when_the_arm_drops_out(
) -> Result<(), Box<dyn std::error::Error>> {
    let tmp = tempfile::tempdir()?;
    let (data, cfg, model) = common::tiny_training(tmp.path(), 30, 5, TINY_TRAIN)?;
    let p = |p: &std::path::Path| p.to_str().unwrap().to_string();
    let out = bin()
        .args([
            "train",
            "--data",
            &p(&data),
            "--out",
            &p(&model),
            "--config",
            &p(&cfg),
        ])
        .output()?;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // Moves 1–2 approach the start; moves 3, 4 follow steps 0, 1; move 5 is dropped
    // after step 2's image: three steps recorded.
    let (mut emu, addr) = spawn_emulator(&["--fault", "drop", "--fault-on-move", "5"])?;
    let run = tmp.path().join("run");
    let out = bin()
        .args([
            "servo",
            "--backend",
            "abb",
            "--robot",
            &addr,
            "--shape",
            "disk",
        ])
        .args(["--model", &p(&model), "--out", &p(&run)])
        .output()?;
    let status = wait_bounded(&mut emu)?;
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    let line = err
        .lines()
        .find(|l| l.starts_with("error:"))
        .ok_or_else(|| format!("no error line in {err}"))?;
    assert!(
        line.contains("closed the connection") && line.contains("trajectory so far saved"),
        "{line}"
    );
    let csv = std::fs::read_to_string(run.join("trajectory.csv"))?;
    assert_eq!(csv.lines().count(), 1 + 3, "{csv}");
    // Issue 38: the fault leaves a status (metrics.json: failed, the fault named), exit 2.
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("metrics.json"))?)?;
    assert_eq!(m["status"], "failed", "{m}");
    assert!(
        m["note"]
            .as_str()
            .is_some_and(|n| n.contains("closed the connection")),
        "{m}"
    );
    assert!(status.ok_or("the emulator did not exit")?.success());
    Ok(())
}

/// The emulator process bounds every move: a contact move to x = 3e38 mm (which the
/// simulator would slide through for ever) and one 900 mm long are refused at once with a
/// nack, and the same connection still works afterwards.
#[test]
fn emulator_refuses_unbounded_moves_without_hanging() -> Result<(), Box<dyn std::error::Error>> {
    use hardware::protocol::ArmPose;
    use hardware::{AbbClient, AbbError, Timeouts};
    let (mut child, addr) = spawn_emulator(&["--shape", "disk", "--no-noise"])?;
    let run = || -> Result<(), Box<dyn std::error::Error>> {
        let t = Timeouts {
            motion: Duration::from_secs(20),
            ..Timeouts::default()
        };
        let mut c = AbbClient::connect(&addr, t)?;
        let down = [0.0, 1.0, 0.0, 0.0];
        let far = ArmPose::new([3e38, 0.0, 0.0], down);
        assert!(matches!(c.move_linear(&far), Err(AbbError::Nack { .. })));
        let disk = Disk::default();
        let p = disk.point_at(0.0).point;
        c.move_linear(&ArmPose::new([p.x, p.y, 0.0], down))?;
        let long = ArmPose::new([p.x + 900.0, p.y, 0.0], down);
        assert!(matches!(c.move_linear(&long), Err(AbbError::Nack { .. })));
        assert_eq!(c.get_pose()?.x_mm, p.x as f32 as f64);
        c.close()?;
        Ok(())
    };
    let res = run();
    let status = wait_bounded(&mut child)?;
    res?;
    assert!(status.ok_or("the emulator did not exit")?.success());
    Ok(())
}

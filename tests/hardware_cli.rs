//! `tactile-bench abb-emulator` as a process: it listens on the address given (port 0 picks
//! a free one and the banner names it), serves the client through the real TCP client, and
//! exits 0 after `--clients 1`. Bad arguments exit 2 with a one-line error.
#![cfg(feature = "hardware")]

use controller::Robot;
use shapes::{Contour, Disk, EdgePose, Pose2};
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use tactile_bench::hardware::config::HardwareConfig;
use tactile_bench::hardware::AbbRobot;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tactile-bench"))
}

#[test]
fn emulator_process_serves_one_client_and_exits() -> Result<(), Box<dyn std::error::Error>> {
    let mut child = bin()
        .args(["abb-emulator", "--addr", "127.0.0.1:0", "--clients", "1"])
        .args(["--shape", "disk", "--seed", "3"])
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
    // Wait (bounded) for the process to exit on its own after its one client.
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait()? {
            break Some(s);
        }
        if t0.elapsed() > Duration::from_secs(10) {
            child.kill()?;
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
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

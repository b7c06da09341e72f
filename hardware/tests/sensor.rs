//! The hardware backend's image sources: the replay sensor over a dataset folder in the
//! `generate` format, and the V4L2 camera's errors when there is no device.

use hardware::config::{HardwareConfig, SensorSource};
use hardware::robot::open_image_source;
use hardware::sensor::{ReplaySensor, SensorError, TactileCamera};
use image::{GrayImage, Luma};
use std::fs;

const HEADER: &str = "sensor_image,pose_x_mm,pose_yaw_deg,shear_x_mm,shear_y_mm,shear_yaw_deg,contour_s_mm,shape,seed";

/// A dataset folder with `n` images whose first pixel is the image index, listed in
/// targets.csv in the order `order`.
fn dataset(n: u8, order: &[u8]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    fs::create_dir(dir.path().join("images")).unwrap();
    for i in 0..n {
        let mut img = GrayImage::from_pixel(128, 128, Luma([255]));
        img.put_pixel(0, 0, Luma([i]));
        img.save(dir.path().join("images").join(format!("{i:06}.png")))
            .unwrap();
    }
    let mut csv = format!("{HEADER}\n");
    for i in order {
        csv.push_str(&format!("{i:06}.png,0.5,-3,0,0,0,12.5,disk,{i}\n"));
    }
    fs::write(dir.path().join("targets.csv"), csv).unwrap();
    dir
}

#[test]
fn replay_plays_targets_csv_in_order_then_reports_the_end() -> Result<(), SensorError> {
    let dir = dataset(3, &[2, 0, 1]);
    let mut r = ReplaySensor::open(dir.path())?;
    assert_eq!(r.len(), 3);
    let firsts: Vec<u8> = (0..3)
        .map(|_| r.capture().map(|i| i.get_pixel(0, 0).0[0]))
        .collect::<Result<_, _>>()?;
    assert_eq!(firsts, vec![2, 0, 1]);
    assert_eq!(r.played(), 3);
    match r.capture() {
        Err(SensorError::Exhausted { count: 3, .. }) => {}
        other => panic!("{other:?}"),
    }
    Ok(())
}

#[test]
fn replay_errors_name_the_file_and_row() {
    let dir = dataset(1, &[0]);
    fs::write(dir.path().join("targets.csv"), "pose_x_mm\n1\n").unwrap();
    let e = ReplaySensor::open(dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("targets.csv") && e.contains("sensor_image"),
        "{e}"
    );

    fs::write(
        dir.path().join("targets.csv"),
        format!("{HEADER}\n../x.png,0,0,0,0,0,0,disk,0\n"),
    )
    .unwrap();
    let e = ReplaySensor::open(dir.path()).unwrap_err().to_string();
    assert!(e.contains("row 2") && e.contains("inside images/"), "{e}");

    fs::write(
        dir.path().join("targets.csv"),
        format!("{HEADER}\n000009.png,0,0,0,0,0,0,disk,0\n"),
    )
    .unwrap();
    let mut r = ReplaySensor::open(dir.path()).unwrap();
    let e = r.capture().unwrap_err().to_string();
    assert!(e.contains("000009.png"), "{e}");

    let e = ReplaySensor::open(&dir.path().join("missing"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing"), "{e}");
}

#[test]
fn config_selects_the_replay_sensor() -> Result<(), Box<dyn std::error::Error>> {
    let dir = dataset(2, &[1, 0]);
    let mut cfg = HardwareConfig::default();
    cfg.sensor.source = SensorSource::Replay;
    cfg.sensor.replay_dir = Some(dir.path().to_path_buf());
    match open_image_source(&cfg)? {
        hardware::ImageSource::Device(mut cam) => {
            assert_eq!(cam.capture()?.get_pixel(0, 0).0[0], 1);
        }
        other => panic!("{other:?}"),
    }
    Ok(())
}

#[cfg(target_os = "linux")]
#[test]
fn missing_camera_device_is_a_typed_error() {
    let mut cfg = HardwareConfig::default();
    cfg.sensor.source = SensorSource::Camera;
    cfg.sensor.device = "/nonexistent/video9".into();
    let e = open_image_source(&cfg).unwrap_err().to_string();
    assert!(e.contains("/nonexistent/video9"), "{e}");
}

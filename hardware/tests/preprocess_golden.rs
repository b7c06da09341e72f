//! The camera preprocessing against OpenCV (the lab's Python pipeline): golden outputs of
//! `cvtColor`, crop + `resize(INTER_AREA)` and `adaptiveThreshold(MEAN_C, 61, 5)` on a
//! synthetic TacTip-like frame, made by `hardware/tests/data/make_golden.py` (OpenCV 5.1;
//! the command to regenerate them is in its header).

use hardware::preprocess::{
    adaptive_threshold_mean, crop, preprocess, resize_area, rgb_to_gray, PreprocessConfig,
};
use image::GrayImage;
use std::path::PathBuf;

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

fn gray(name: &str) -> GrayImage {
    image::open(data(name)).unwrap().to_luma8()
}

/// (pixels that differ, largest difference).
fn diff(a: &GrayImage, b: &GrayImage) -> (usize, u8) {
    assert_eq!(a.dimensions(), b.dimensions());
    a.pixels()
        .zip(b.pixels())
        .map(|(p, q)| p.0[0].abs_diff(q.0[0]))
        .filter(|d| *d > 0)
        .fold((0, 0), |(n, m), d| (n + 1, m.max(d)))
}

#[test]
fn gray_matches_opencv() {
    let rgb = image::open(data("frame_rgb.png")).unwrap().to_rgb8();
    let (n, max) = diff(&rgb_to_gray(&rgb), &gray("gray.png"));
    assert_eq!((n, max), (0, 0), "{n} pixels differ, by up to {max}");
}

#[test]
fn area_resize_matches_opencv() {
    let frame = gray("frame.png");
    let ours = resize_area(&crop(&frame, [80, 0, 560, 480]).unwrap(), 128, 128).unwrap();
    let (n, max) = diff(&ours, &gray("area.png"));
    assert_eq!((n, max), (0, 0), "{n} pixels differ, by up to {max}");
}

#[test]
fn adaptive_threshold_matches_opencv() {
    let area = gray("area.png");
    let ours = adaptive_threshold_mean(&area, 61, 5.0).unwrap();
    let (n, _) = diff(&ours, &gray("thresh.png"));
    assert_eq!(n, 0, "{n} pixels differ");
}

#[test]
fn whole_pipeline_matches_opencv_inside_the_mask() {
    let cfg = PreprocessConfig {
        crop: Some([80, 0, 560, 480]),
        ..PreprocessConfig::default()
    };
    let ours = preprocess(&gray("frame.png"), &cfg).unwrap();
    let cv = gray("thresh.png");
    let mut inside = 0;
    for (x, y, p) in ours.enumerate_pixels() {
        let (dx, dy) = (x as f64 + 0.5 - 64.0, y as f64 + 0.5 - 64.0);
        if dx * dx + dy * dy <= 60.0 * 60.0 {
            inside += 1;
            assert_eq!(p.0[0], cv.get_pixel(x, y).0[0], "({x}, {y})");
        } else {
            assert_eq!(p.0[0], 0, "masked ({x}, {y})");
        }
    }
    assert!(inside > 11_000);
}

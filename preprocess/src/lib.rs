//! TacTip camera frames → the 128×128 binary images the estimator was trained on, the
//! lab's way (the OpenCV pipeline of the lab's Python code, re-done on `image::GrayImage`):
//!
//! 1. [`rgb_to_gray`] — BT.601 weights (OpenCV's `COLOR_RGB2GRAY`), rounded;
//! 2. [`crop`] — a box `[x0, y0, x1, y1)` in pixels (numpy slicing);
//! 3. [`resize_area`] — area-weighted averaging (OpenCV's `INTER_AREA`), rounded;
//! 4. [`adaptive_threshold_mean`] — 255 where a pixel is brighter than the mean of its
//!    `block`×`block` neighbourhood minus `offset` (OpenCV's `ADAPTIVE_THRESH_MEAN_C` with
//!    `THRESH_BINARY`, replicated borders, the mean rounded to an integer first), else 0;
//! 5. [`circle_mask`] — pixels outside a centred circle set to a fill value.
//!
//! [`preprocess`] runs 2–5 as configured by [`PreprocessConfig`]. The camera (`hardware`
//! crate) runs it on every frame, and the estimator's dataset loader
//! (`estimator::Dataset::load_with`) on recorded images that are not already 128×128 8-bit
//! gray. A crate of its own so that `hardware` builds without the estimator (and candle).

use image::{GrayImage, Luma, RgbImage};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The preprocessing steps' settings (serde; every field has the documented default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PreprocessConfig {
    /// Crop box `[x0, y0, x1, y1]` in camera pixels, half-open. Default: none (whole frame).
    pub crop: Option<[u32; 4]>,
    /// Output size `[width, height]` in pixels. Default `[128, 128]`.
    pub size: [u32; 2],
    /// Adaptive threshold; `None` keeps the gray image. Default block 61 px, offset 5.
    pub threshold: Option<ThresholdConfig>,
    /// Radius of the circular mask in output pixels; `None` masks nothing. Default 60.
    pub mask_radius_px: Option<f64>,
    /// Value written outside the mask (0..=255). Default 0.
    pub mask_fill: u8,
}

/// Adaptive mean threshold settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThresholdConfig {
    /// Neighbourhood side in pixels: odd, ≥ 3. Lab: 61.
    pub block: u32,
    /// Subtracted from the neighbourhood mean (gray levels). Lab: 5.
    pub offset: f64,
}

impl Default for ThresholdConfig {
    fn default() -> Self {
        Self {
            block: 61,
            offset: 5.0,
        }
    }
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        Self {
            crop: None,
            size: [128, 128],
            threshold: Some(ThresholdConfig::default()),
            mask_radius_px: Some(60.0),
            mask_fill: 0,
        }
    }
}

/// A preprocessing setting that cannot work.
#[derive(Debug, Error, PartialEq)]
pub enum PreprocessError {
    #[error("crop box {box_:?} does not fit in a {width}×{height} frame (need x0 < x1 ≤ width, y0 < y1 ≤ height)")]
    CropOutside {
        box_: [u32; 4],
        width: u32,
        height: u32,
    },
    #[error("output size {0:?} must be at least 1×1")]
    EmptySize([u32; 2]),
    #[error("threshold block {0} must be odd and at least 3")]
    BadBlock(u32),
    #[error("threshold offset {0} must be finite")]
    BadOffset(f64),
    #[error("mask radius {0} must be finite and positive")]
    BadRadius(f64),
    #[error("empty frame")]
    EmptyFrame,
}

impl PreprocessConfig {
    /// Check the settings that do not depend on the frame.
    pub fn validate(&self) -> Result<(), PreprocessError> {
        if self.size[0] == 0 || self.size[1] == 0 {
            return Err(PreprocessError::EmptySize(self.size));
        }
        if let Some(t) = &self.threshold {
            if t.block < 3 || t.block % 2 == 0 {
                return Err(PreprocessError::BadBlock(t.block));
            }
            if !t.offset.is_finite() {
                return Err(PreprocessError::BadOffset(t.offset));
            }
        }
        if let Some(r) = self.mask_radius_px {
            if !r.is_finite() || r <= 0.0 {
                return Err(PreprocessError::BadRadius(r));
            }
        }
        Ok(())
    }
}

/// Run crop → area resize → adaptive threshold → circular mask on a gray frame.
pub fn preprocess(frame: &GrayImage, cfg: &PreprocessConfig) -> Result<GrayImage, PreprocessError> {
    cfg.validate()?;
    if frame.width() == 0 || frame.height() == 0 {
        return Err(PreprocessError::EmptyFrame);
    }
    let cropped;
    let src = match cfg.crop {
        Some(b) => {
            cropped = crop(frame, b)?;
            &cropped
        }
        None => frame,
    };
    let mut img = resize_area(src, cfg.size[0], cfg.size[1])?;
    if let Some(t) = cfg.threshold {
        img = adaptive_threshold_mean(&img, t.block, t.offset)?;
    }
    if let Some(r) = cfg.mask_radius_px {
        circle_mask(&mut img, r, cfg.mask_fill)?;
    }
    Ok(img)
}

/// Gray from RGB with OpenCV's weights, 0.299 R + 0.587 G + 0.114 B, rounded to nearest.
pub fn rgb_to_gray(rgb: &RgbImage) -> GrayImage {
    GrayImage::from_fn(rgb.width(), rgb.height(), |x, y| {
        let p = rgb.get_pixel(x, y).0;
        let v = 0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2]);
        Luma([v.round().clamp(0.0, 255.0) as u8])
    })
}

/// The pixels in `[x0, x1) × [y0, y1)`.
pub fn crop(img: &GrayImage, b: [u32; 4]) -> Result<GrayImage, PreprocessError> {
    let [x0, y0, x1, y1] = b;
    if x0 >= x1 || y0 >= y1 || x1 > img.width() || y1 > img.height() {
        return Err(PreprocessError::CropOutside {
            box_: b,
            width: img.width(),
            height: img.height(),
        });
    }
    Ok(GrayImage::from_fn(x1 - x0, y1 - y0, |x, y| {
        *img.get_pixel(x0 + x, y0 + y)
    }))
}

/// Resize by area averaging: each output pixel is the mean of the input area it covers,
/// partial pixels weighted by their covered fraction (exact for any scale), rounded.
pub fn resize_area(img: &GrayImage, width: u32, height: u32) -> Result<GrayImage, PreprocessError> {
    if width == 0 || height == 0 {
        return Err(PreprocessError::EmptySize([width, height]));
    }
    if img.width() == 0 || img.height() == 0 {
        return Err(PreprocessError::EmptyFrame);
    }
    let wx = weights(img.width(), width);
    let wy = weights(img.height(), height);
    let (sw, _) = (img.width() as usize, img.height() as usize);
    let raw = img.as_raw();
    let mut out = GrayImage::new(width, height);
    for (oy, ys) in wy.iter().enumerate() {
        for (ox, xs) in wx.iter().enumerate() {
            let mut acc = 0.0;
            let mut area = 0.0;
            for &(iy, fy) in ys {
                for &(ix, fx) in xs {
                    let w = fy * fx;
                    acc += w * f64::from(raw[iy * sw + ix]);
                    area += w;
                }
            }
            let v = (acc / area).round().clamp(0.0, 255.0) as u8;
            out.put_pixel(ox as u32, oy as u32, Luma([v]));
        }
    }
    Ok(out)
}

/// For each output index along one axis, the input indices it covers and the covered
/// length of each (in input pixels).
fn weights(src: u32, dst: u32) -> Vec<Vec<(usize, f64)>> {
    let scale = f64::from(src) / f64::from(dst);
    (0..dst)
        .map(|o| {
            let a = f64::from(o) * scale;
            let b = f64::from(o + 1) * scale;
            let first = a.floor() as usize;
            let last = (b.ceil() as usize).min(src as usize);
            (first..last)
                .filter_map(|i| {
                    let lo = a.max(i as f64);
                    let hi = b.min(i as f64 + 1.0);
                    (hi - lo > 1e-12).then_some((i, hi - lo))
                })
                .collect()
        })
        .collect()
}

/// OpenCV's `adaptiveThreshold(src, 255, ADAPTIVE_THRESH_MEAN_C, THRESH_BINARY, block,
/// offset)`: 255 where `src − round(mean) > −ceil(offset)`, else 0, the mean over a
/// `block`×`block` window with replicated borders.
pub fn adaptive_threshold_mean(
    img: &GrayImage,
    block: u32,
    offset: f64,
) -> Result<GrayImage, PreprocessError> {
    if block < 3 || block.is_multiple_of(2) {
        return Err(PreprocessError::BadBlock(block));
    }
    if !offset.is_finite() {
        return Err(PreprocessError::BadOffset(offset));
    }
    let (w, h) = (img.width() as i64, img.height() as i64);
    if w == 0 || h == 0 {
        return Err(PreprocessError::EmptyFrame);
    }
    let r = i64::from(block / 2);
    let n = f64::from(block) * f64::from(block);
    // Summed-area table over the replicated-border extension, so each window is O(1).
    let ew = w + 2 * r;
    let eh = h + 2 * r;
    let raw = img.as_raw();
    let at = |x: i64, y: i64| -> u64 {
        let cx = x.clamp(0, w - 1);
        let cy = y.clamp(0, h - 1);
        u64::from(raw[(cy * w + cx) as usize])
    };
    let stride = (ew + 1) as usize;
    let mut sat = vec![0u64; stride * (eh + 1) as usize];
    for y in 0..eh {
        let mut row = 0u64;
        for x in 0..ew {
            row += at(x - r, y - r);
            let i = (y as usize + 1) * stride + x as usize + 1;
            sat[i] = sat[i - stride] + row;
        }
    }
    let idelta = offset.ceil() as i64;
    let side = 2 * r + 1;
    let out = GrayImage::from_fn(img.width(), img.height(), |x, y| {
        // Window in extended coordinates: [x, x + side) × [y, y + side).
        let (x0, y0) = (x as usize, y as usize);
        let (x1, y1) = (x0 + side as usize, y0 + side as usize);
        let s = sat[y1 * stride + x1] + sat[y0 * stride + x0]
            - sat[y0 * stride + x1]
            - sat[y1 * stride + x0];
        let mean = (s as f64 / n).round() as i64;
        let v = i64::from(img.get_pixel(x, y).0[0]);
        Luma([if v - mean > -idelta { 255 } else { 0 }])
    });
    Ok(out)
}

/// Set every pixel whose centre lies farther than `radius_px` from the image centre to
/// `fill`.
pub fn circle_mask(img: &mut GrayImage, radius_px: f64, fill: u8) -> Result<(), PreprocessError> {
    if !radius_px.is_finite() || radius_px <= 0.0 {
        return Err(PreprocessError::BadRadius(radius_px));
    }
    let cx = f64::from(img.width()) / 2.0;
    let cy = f64::from(img.height()) / 2.0;
    let r2 = radius_px * radius_px;
    for (x, y, p) in img.enumerate_pixels_mut() {
        let dx = f64::from(x) + 0.5 - cx;
        let dy = f64::from(y) + 0.5 - cy;
        if dx * dx + dy * dy > r2 {
            p.0[0] = fill;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(w: u32, h: u32) -> GrayImage {
        GrayImage::from_fn(w, h, |x, y| Luma([((x * 7 + y * 13) % 256) as u8]))
    }

    #[test]
    fn gray_uses_bt601_weights() {
        let mut rgb = RgbImage::new(3, 1);
        rgb.put_pixel(0, 0, image::Rgb([255, 0, 0]));
        rgb.put_pixel(1, 0, image::Rgb([0, 255, 0]));
        rgb.put_pixel(2, 0, image::Rgb([10, 20, 30]));
        let g = rgb_to_gray(&rgb);
        // 0.299·255 = 76.2, 0.587·255 = 149.7, 2.99 + 11.74 + 3.42 = 18.15.
        assert_eq!(g.as_raw(), &vec![76, 150, 18]);
    }

    #[test]
    fn crop_takes_the_half_open_box() {
        let img = ramp(10, 8);
        let c = crop(&img, [2, 3, 6, 5]).unwrap();
        assert_eq!((c.width(), c.height()), (4, 2));
        assert_eq!(c.get_pixel(0, 0), img.get_pixel(2, 3));
        assert_eq!(c.get_pixel(3, 1), img.get_pixel(5, 4));
        assert!(matches!(
            crop(&img, [2, 3, 11, 5]),
            Err(PreprocessError::CropOutside { .. })
        ));
        assert!(crop(&img, [4, 3, 4, 5]).is_err());
    }

    #[test]
    fn area_resize_averages_whole_blocks() {
        // 4×2 → 2×1: each output pixel is the mean of a 2×2 block.
        let img = GrayImage::from_raw(4, 2, vec![0, 10, 100, 200, 20, 30, 50, 51]).unwrap();
        let r = resize_area(&img, 2, 1).unwrap();
        assert_eq!(r.as_raw(), &vec![15, 100]); // (0+10+20+30)/4, (100+200+50+51)/4 = 100.25
    }

    #[test]
    fn area_resize_weights_fractional_pixels() {
        // 3 → 2 along x: output 0 covers pixel 0 and half of pixel 1.
        let img = GrayImage::from_raw(3, 1, vec![0, 90, 180]).unwrap();
        let r = resize_area(&img, 2, 1).unwrap();
        // (0·1 + 90·0.5)/1.5 = 30, (90·0.5 + 180·1)/1.5 = 150.
        assert_eq!(r.as_raw(), &vec![30, 150]);
        // A flat image stays flat at any scale.
        let flat = GrayImage::from_pixel(640, 480, Luma([77]));
        let r = resize_area(&flat, 128, 128).unwrap();
        assert!(r.pixels().all(|p| p.0[0] == 77));
    }

    #[test]
    fn threshold_marks_pixels_brighter_than_local_mean() {
        // A dark dot on a flat background: the dot goes black, the background white
        // (background − mean ≈ 0 > −5).
        let mut img = GrayImage::from_pixel(9, 9, Luma([100]));
        img.put_pixel(4, 4, Luma([40]));
        let t = adaptive_threshold_mean(&img, 3, 5.0).unwrap();
        assert_eq!(t.get_pixel(4, 4).0[0], 0);
        assert_eq!(t.get_pixel(0, 0).0[0], 255);
        // Neighbour of the dot: mean = (8·100 + 40)/9 = 93.3 → 93; 100 − 93 = 7 > −5.
        assert_eq!(t.get_pixel(3, 4).0[0], 255);
        // A pixel just below mean − offset goes black: 94 on 100: mean 99.3 → 99, 94−99 = −5,
        // not > −5.
        let mut img = GrayImage::from_pixel(9, 9, Luma([100]));
        img.put_pixel(4, 4, Luma([94]));
        let t = adaptive_threshold_mean(&img, 3, 5.0).unwrap();
        assert_eq!(t.get_pixel(4, 4).0[0], 0);
        img.put_pixel(4, 4, Luma([95])); // mean 99.4 → 99, 95 − 99 = −4 > −5
        let t = adaptive_threshold_mean(&img, 3, 5.0).unwrap();
        assert_eq!(t.get_pixel(4, 4).0[0], 255);
    }

    #[test]
    fn threshold_replicates_borders_and_matches_brute_force() {
        let img = ramp(23, 17);
        let t = adaptive_threshold_mean(&img, 7, 5.0).unwrap();
        for y in 0..17i64 {
            for x in 0..23i64 {
                let mut s = 0u32;
                for dy in -3..=3 {
                    for dx in -3..=3 {
                        let cx = (x + dx).clamp(0, 22) as u32;
                        let cy = (y + dy).clamp(0, 16) as u32;
                        s += u32::from(img.get_pixel(cx, cy).0[0]);
                    }
                }
                let mean = (f64::from(s) / 49.0).round() as i64;
                let v = i64::from(img.get_pixel(x as u32, y as u32).0[0]);
                let want = if v - mean > -5 { 255 } else { 0 };
                assert_eq!(t.get_pixel(x as u32, y as u32).0[0], want, "({x},{y})");
            }
        }
        assert_eq!(
            adaptive_threshold_mean(&img, 60, 5.0),
            Err(PreprocessError::BadBlock(60))
        );
    }

    #[test]
    fn mask_clears_the_corners_only() {
        let mut img = GrayImage::from_pixel(128, 128, Luma([255]));
        circle_mask(&mut img, 60.0, 0).unwrap();
        assert_eq!(img.get_pixel(0, 0).0[0], 0);
        assert_eq!(img.get_pixel(127, 127).0[0], 0);
        assert_eq!(img.get_pixel(64, 64).0[0], 255);
        assert_eq!(img.get_pixel(64, 5).0[0], 255); // 58.5 px from the centre
        assert_eq!(img.get_pixel(64, 3).0[0], 0); // 60.5 px
    }

    #[test]
    fn pipeline_turns_a_synthetic_frame_into_a_binary_disc() {
        // A 640×480 "camera frame": light background, dark pins on a grid, a black border
        // outside the sensor that the crop removes.
        let frame = GrayImage::from_fn(640, 480, |x, y| {
            if !(80..560).contains(&x) {
                return Luma([0]);
            }
            let (px, py) = ((x - 80) % 40, y % 40);
            let d2 = (px as i32 - 20).pow(2) + (py as i32 - 20).pow(2);
            Luma([if d2 < 64 { 30 } else { 200 }])
        });
        let cfg = PreprocessConfig {
            crop: Some([80, 0, 560, 480]),
            ..PreprocessConfig::default()
        };
        let out = preprocess(&frame, &cfg).unwrap();
        assert_eq!((out.width(), out.height()), (128, 128));
        assert!(out.pixels().all(|p| p.0[0] == 0 || p.0[0] == 255));
        // A pin centre (frame (100, 20) → out ≈ (5.3, 5.3)… take the one at (340, 260)
        // → out (69.3, 69.3)) is black, the gap between pins is white.
        assert_eq!(out.get_pixel(69, 69).0[0], 0);
        assert_eq!(out.get_pixel(64, 64).0[0], 255);
        assert_eq!(out.get_pixel(0, 0).0[0], 0); // masked
        let bad = PreprocessConfig {
            crop: Some([80, 0, 700, 480]),
            ..PreprocessConfig::default()
        };
        assert!(matches!(
            preprocess(&frame, &bad),
            Err(PreprocessError::CropOutside { .. })
        ));
    }
}

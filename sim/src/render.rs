//! The camera: pins to a binary tactile image, like the lab's thresholded TacTip frames.
//!
//! Convention: **white (255) pins on black (0)**, inside a circular mask that fills the image
//! (everything outside it is black). The image's +u axis (right) is the sensor's +x axis and
//! its up direction (−v) the sensor's +y axis; `field_radius_mm` maps to half the image side.
//! A pin is a filled disc whose radius grows with its indentation (pressed skin is closer to
//! the lens). A pixel is white when its centre lies inside a disc and inside the mask.

use crate::config::{NoiseConfig, RenderConfig};
use image::{GrayImage, Luma};
use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// What the renderer needs of one pin: its position in the sensor frame (mm) and its
/// indentation (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinView {
    pub position_mm: Point2<f64>,
    pub indentation_mm: f64,
}

/// Render `pins`; with `noise = Some((cfg, seed))`, also apply the seeded sensor noise:
/// a whole-image shift (uniform, up to ±`max_shift_fraction` of the side in x and y), a
/// relative radius jitter per pin (Gaussian), dropped pins, and flipped pixels inside the mask.
pub fn render_pins(
    pins: &[PinView],
    cfg: &RenderConfig,
    noise: Option<(&NoiseConfig, u64)>,
) -> GrayImage {
    let size = cfg.image_size_px;
    let half = size as f64 / 2.0;
    let scale = half / cfg.field_radius_mm;
    let mut img = GrayImage::new(size, size);
    let mut rng = noise.map(|(_, seed)| ChaCha8Rng::seed_from_u64(seed));
    let (mut shift_u, mut shift_v) = (0.0, 0.0);
    if let (Some((n, _)), Some(rng)) = (noise, rng.as_mut()) {
        let m = n.max_shift_fraction * size as f64;
        shift_u = rng.random_range(-1.0..=1.0) * m;
        shift_v = rng.random_range(-1.0..=1.0) * m;
    }
    let mask_r2 = half * half;
    let buf: &mut [u8] = &mut img;
    for pin in pins {
        let mut radius = cfg.pin_radius_mm * (1.0 + cfg.pin_growth_per_mm * pin.indentation_mm);
        if let (Some((n, _)), Some(rng)) = (noise, rng.as_mut()) {
            // Two draws per pin whatever the outcome, so one pin's fate never shifts another's.
            let drop: f64 = rng.random();
            let z: f64 = rng.sample(StandardNormal);
            if drop < n.pin_drop_probability {
                continue;
            }
            radius *= (1.0 + n.pin_radius_jitter * z).clamp(0.2, 3.0);
        }
        let cu = half + pin.position_mm.x * scale + shift_u;
        let cv = half - pin.position_mm.y * scale + shift_v;
        let rp = radius * scale;
        let rp2 = rp * rp;
        let u0 = ((cu - rp - 0.5).floor().max(0.0)) as u32;
        let u1 = ((cu + rp - 0.5).ceil().min(size as f64 - 1.0)).max(-1.0) as i64;
        let v0 = ((cv - rp - 0.5).floor().max(0.0)) as u32;
        let v1 = ((cv + rp - 0.5).ceil().min(size as f64 - 1.0)).max(-1.0) as i64;
        for v in v0 as i64..=v1 {
            let pv = v as f64 + 0.5;
            let dv = pv - cv;
            let mv = pv - half;
            for u in u0 as i64..=u1 {
                let pu = u as f64 + 0.5;
                let du = pu - cu;
                let mu = pu - half;
                if du * du + dv * dv <= rp2 && mu * mu + mv * mv <= mask_r2 {
                    buf[(v as u32 * size + u as u32) as usize] = 255;
                }
            }
        }
    }
    if let (Some((n, _)), Some(rng)) = (noise, rng.as_mut()) {
        flip_pixels(&mut img, n.pixel_flip_probability, rng);
    }
    img
}

/// Flip each pixel inside the mask with probability `p`, drawing geometric gaps between
/// flips (a handful of draws per image rather than one per pixel).
fn flip_pixels(img: &mut GrayImage, p: f64, rng: &mut ChaCha8Rng) {
    if p <= 0.0 {
        return;
    }
    let size = img.width();
    let half = size as f64 / 2.0;
    let total = (size as u64) * (size as u64);
    let ln_q = (1.0 - p).ln();
    let mut idx: u64 = 0;
    loop {
        let gap = if p >= 1.0 {
            0
        } else {
            let u: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
            (u.ln() / ln_q).floor().min(total as f64) as u64
        };
        idx += gap;
        if idx >= total {
            break;
        }
        let (u, v) = ((idx % size as u64) as u32, (idx / size as u64) as u32);
        let (du, dv) = (u as f64 + 0.5 - half, v as f64 + 0.5 - half);
        if du * du + dv * dv <= half * half {
            let px = img.get_pixel_mut(u, v);
            *px = Luma([255 - px.0[0]]);
        }
        idx += 1;
    }
}

/// Encode a binary frame as an 8-bit grayscale PNG, fast compression (tens of µs).
pub fn encode_png(img: &GrayImage) -> Result<Vec<u8>, image::ImageError> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let mut out = Vec::with_capacity(4096);
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub).write_image(
        img.as_raw(),
        img.width(),
        img.height(),
        image::ExtendedColorType::L8,
    )?;
    Ok(out)
}

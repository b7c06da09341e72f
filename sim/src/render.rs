//! The image: markers to a binary tactile image, like the lab's thresholded TacTip frames.
//!
//! Convention: **white (255) markers on black (0)**, inside a circular mask that fills the
//! image (everything outside it is black). The image's +u axis (right) is the sensor's +x axis
//! and its up direction (−v) the sensor's +y axis; `field_radius_mm` maps to half the image
//! side. A marker is a filled disc; a pixel is white when its centre lies inside a disc and
//! inside the mask. With a [`Frame`], the camera's noise is added before that threshold (a
//! Gaussian shift of each pixel's distance to the nearest disc boundary, so boundary pixels
//! flicker and nothing else does), a few pixels flip, the optional slow drift moves the
//! pattern, and the dataset's opt-in augmentation applies.

use crate::camera::Marker;
use crate::config::{AugmentConfig, NoiseConfig, RenderConfig};
use image::{GrayImage, Luma};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// One noisy frame: the noise model, the frame's own seed, its index in the sequence (for the
/// slow drift), and optional training augmentation.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    pub noise: &'a NoiseConfig,
    pub seed: u64,
    pub index: u64,
    pub augment: Option<&'a AugmentConfig>,
}

/// The slow drift of the whole pattern at frame `index`, mm: two sinusoids of incommensurate
/// periods (`P` and `φ·P`) with phases drawn from the sensor seed, amplitude `drift_mm`.
pub fn drift_mm(noise: &NoiseConfig, index: u64) -> (f64, f64) {
    if noise.drift_mm <= 0.0 {
        return (0.0, 0.0);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(noise.sensor_seed ^ 0xD81F_7A3C_55E2_0B19);
    let (px, py): (f64, f64) = (rng.random(), rng.random());
    let tau = std::f64::consts::TAU;
    let t = index as f64 / noise.drift_period_frames;
    (
        noise.drift_mm * (tau * (t + px)).sin(),
        noise.drift_mm * (tau * (t / 1.618_033_988_75 + py)).sin(),
    )
}

/// Render `markers`; with `Some(frame)`, with that frame's noise (see the module docs).
pub fn render_markers(markers: &[Marker], cfg: &RenderConfig, frame: Option<Frame>) -> GrayImage {
    let size = cfg.image_size_px;
    let half = size as f64 / 2.0;
    let scale = half / cfg.field_radius_mm;
    let mut rng = frame.map(|f| ChaCha8Rng::seed_from_u64(f.seed));
    let (mut shift_u, mut shift_v) = (0.0, 0.0);
    if let Some(f) = frame {
        let (dx, dy) = drift_mm(f.noise, f.index);
        shift_u += dx * scale;
        shift_v -= dy * scale;
    }
    let augment = frame.and_then(|f| f.augment).filter(|a| a.is_active());
    if let (Some(a), Some(rng)) = (augment, rng.as_mut()) {
        let m = a.max_shift_fraction * size as f64;
        shift_u += rng.random_range(-1.0..=1.0) * m;
        shift_v += rng.random_range(-1.0..=1.0) * m;
    }
    let sigma = frame.map_or(0.0, |f| f.noise.camera_noise_px);
    // Pixels farther than this from every boundary cannot change colour (≥ 5σ: p < 3e-7).
    let band = 5.0 * sigma;
    // Signed distance (px) of each pixel centre inside the nearest-covering disc: > 0 inside.
    let mut margin = vec![f64::NEG_INFINITY; (size * size) as usize];
    for m in markers {
        let mut radius = m.radius_mm;
        if let (Some(a), Some(rng)) = (augment, rng.as_mut()) {
            // Two draws per marker whatever the outcome, so one marker's fate never shifts
            // another's.
            let drop: f64 = rng.random();
            let z: f64 = rng.sample(StandardNormal);
            if drop < a.pin_drop_probability {
                continue;
            }
            radius *= (1.0 + a.pin_radius_jitter * z).clamp(0.2, 3.0);
        }
        let cu = half + m.position_mm.x * scale + shift_u;
        let cv = half - m.position_mm.y * scale + shift_v;
        let rp = radius * scale;
        let reach = rp + band;
        let u0 = ((cu - reach - 0.5).floor().max(0.0)) as u32;
        let u1 = ((cu + reach - 0.5).ceil().min(size as f64 - 1.0)).max(-1.0) as i64;
        let v0 = ((cv - reach - 0.5).floor().max(0.0)) as u32;
        let v1 = ((cv + reach - 0.5).ceil().min(size as f64 - 1.0)).max(-1.0) as i64;
        for v in v0 as i64..=v1 {
            let dv = v as f64 + 0.5 - cv;
            for u in u0 as i64..=u1 {
                let du = u as f64 + 0.5 - cu;
                let d2 = du * du + dv * dv;
                let k = (v as u32 * size + u as u32) as usize;
                // Exact test first: the noiseless image is the plain disc rule.
                let inside = if d2 <= rp * rp { 0.0 } else { -1.0 };
                let mg = if band > 0.0 { rp - d2.sqrt() } else { inside };
                if mg > margin[k] {
                    margin[k] = mg;
                }
            }
        }
    }
    let mut img = GrayImage::new(size, size);
    let mask_r2 = half * half;
    let buf: &mut [u8] = &mut img;
    for v in 0..size {
        let mv = v as f64 + 0.5 - half;
        for u in 0..size {
            let mu = u as f64 + 0.5 - half;
            if mu * mu + mv * mv > mask_r2 {
                continue;
            }
            let k = (v * size + u) as usize;
            let mg = margin[k];
            let white = match rng.as_mut() {
                Some(rng) if band > 0.0 && mg.abs() < band => {
                    let z: f64 = rng.sample(StandardNormal);
                    mg + sigma * z >= 0.0
                }
                _ => mg >= 0.0,
            };
            if white {
                buf[k] = 255;
            }
        }
    }
    if let (Some(f), Some(rng)) = (frame, rng.as_mut()) {
        flip_pixels(&mut img, f.noise.pixel_flip_probability, rng);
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

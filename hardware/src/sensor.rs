//! Where the hardware backend's tactile images come from: a [`TactileCamera`] is anything
//! that hands over one 128×128 binary image per call. Implementations: [`ReplaySensor`]
//! (a dataset folder, in order), the V4L2 camera (`camera`, Linux), and the emulator's
//! images, which come over the arm's own connection (see `robot`).

use super::preprocess::{rgb_to_gray, PreprocessError};
use image::{GrayImage, RgbImage};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why a sensor produced no image.
#[derive(Debug, Error)]
pub enum SensorError {
    #[error("camera {path}: {detail}")]
    Device { path: PathBuf, detail: String },
    #[error("camera frame: {0}")]
    Frame(String),
    #[error("replay {path}: {detail}")]
    Replay { path: PathBuf, detail: String },
    #[error("replay {dir}: all {count} images have been played")]
    Exhausted { dir: PathBuf, count: usize },
    #[error("preprocessing: {0}")]
    Preprocess(#[from] PreprocessError),
    #[error("the V4L2 camera is only available on Linux")]
    Unsupported,
}

/// A source of tactile images.
pub trait TactileCamera {
    /// One image taken now (after the arm has stopped).
    fn capture(&mut self) -> Result<GrayImage, SensorError>;
}

/// Plays a dataset folder in the `generate` format (`DIR/targets.csv` with a
/// `sensor_image` column naming files in `DIR/images/`) in the order of `targets.csv`.
/// Images are returned as stored (already preprocessed); after the last, every call is
/// [`SensorError::Exhausted`].
#[derive(Debug)]
pub struct ReplaySensor {
    dir: PathBuf,
    files: Vec<PathBuf>,
    next: usize,
}

impl ReplaySensor {
    pub fn open(dir: &Path) -> Result<Self, SensorError> {
        let targets = dir.join("targets.csv");
        let err = |detail: String| SensorError::Replay {
            path: targets.clone(),
            detail,
        };
        let mut rdr = csv::Reader::from_path(&targets).map_err(|e| err(e.to_string()))?;
        let headers = rdr.headers().map_err(|e| err(e.to_string()))?.clone();
        let col = headers
            .iter()
            .position(|h| h == "sensor_image")
            .ok_or_else(|| err("no 'sensor_image' column".into()))?;
        let mut files = Vec::new();
        for (i, rec) in rdr.records().enumerate() {
            let rec = rec.map_err(|e| err(format!("row {}: {e}", i + 2)))?;
            let name = rec
                .get(col)
                .filter(|s| !s.is_empty())
                .ok_or_else(|| err(format!("row {}: empty sensor_image", i + 2)))?;
            let rel = Path::new(name);
            if rel.is_absolute()
                || rel
                    .components()
                    .any(|c| matches!(c, std::path::Component::ParentDir))
            {
                return Err(err(format!(
                    "row {}: sensor_image '{name}' must be a file name inside images/",
                    i + 2
                )));
            }
            files.push(dir.join("images").join(rel));
        }
        if files.is_empty() {
            return Err(err("no rows".into()));
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            files,
            next: 0,
        })
    }

    /// How many images the folder holds.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }

    /// How many have been played.
    pub fn played(&self) -> usize {
        self.next
    }
}

impl TactileCamera for ReplaySensor {
    fn capture(&mut self) -> Result<GrayImage, SensorError> {
        let Some(path) = self.files.get(self.next) else {
            return Err(SensorError::Exhausted {
                dir: self.dir.clone(),
                count: self.files.len(),
            });
        };
        let img = image::open(path).map_err(|e| SensorError::Replay {
            path: path.clone(),
            detail: e.to_string(),
        })?;
        self.next += 1;
        Ok(img.to_luma8())
    }
}

/// A raw camera frame's pixel layout (V4L2 fourcc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelLayout {
    /// `GREY`: one byte per pixel.
    Grey,
    /// `YUYV`: 4:2:2, Y0 U Y1 V; the Y bytes are the gray image.
    Yuyv,
    /// `RGB3`: R G B.
    Rgb24,
    /// `BGR3`: B G R.
    Bgr24,
}

impl PixelLayout {
    pub fn from_fourcc(f: [u8; 4]) -> Option<Self> {
        match &f {
            b"GREY" => Some(Self::Grey),
            b"YUYV" => Some(Self::Yuyv),
            b"RGB3" => Some(Self::Rgb24),
            b"BGR3" => Some(Self::Bgr24),
            _ => None,
        }
    }

    fn bytes_per_pixel(self) -> usize {
        match self {
            Self::Grey => 1,
            Self::Yuyv => 2,
            Self::Rgb24 | Self::Bgr24 => 3,
        }
    }
}

/// Turn one raw frame into a gray image. `stride` is the bytes per line (≥ width · bpp).
pub fn frame_to_gray(
    layout: PixelLayout,
    width: u32,
    height: u32,
    stride: usize,
    data: &[u8],
) -> Result<GrayImage, SensorError> {
    let (w, h) = (width as usize, height as usize);
    let row = w * layout.bytes_per_pixel();
    if w == 0 || h == 0 || stride < row || data.len() < stride * (h - 1) + row {
        return Err(SensorError::Frame(format!(
            "{layout:?} {width}×{height} (stride {stride}) needs {} bytes, got {}",
            stride * h.saturating_sub(1) + row,
            data.len()
        )));
    }
    let line = |y: usize| &data[y * stride..y * stride + row];
    Ok(match layout {
        PixelLayout::Grey => GrayImage::from_fn(width, height, |x, y| {
            image::Luma([line(y as usize)[x as usize]])
        }),
        PixelLayout::Yuyv => GrayImage::from_fn(width, height, |x, y| {
            image::Luma([line(y as usize)[2 * x as usize]])
        }),
        PixelLayout::Rgb24 | PixelLayout::Bgr24 => {
            let rgb = RgbImage::from_fn(width, height, |x, y| {
                let p = &line(y as usize)[3 * x as usize..3 * x as usize + 3];
                if layout == PixelLayout::Rgb24 {
                    image::Rgb([p[0], p[1], p[2]])
                } else {
                    image::Rgb([p[2], p[1], p[0]])
                }
            });
            rgb_to_gray(&rgb)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yuyv_keeps_the_luma_bytes() {
        // 2×2 frame, stride 6 (2 padding bytes per line).
        let data = [10, 1, 20, 2, 0, 0, 30, 3, 40, 4, 0, 0];
        let g = frame_to_gray(PixelLayout::Yuyv, 2, 2, 6, &data).unwrap();
        assert_eq!(g.as_raw(), &vec![10, 20, 30, 40]);
    }

    #[test]
    fn bgr_is_swapped_before_weighting() {
        let data = [0, 0, 255, 255, 0, 0]; // BGR red, BGR blue
        let g = frame_to_gray(PixelLayout::Bgr24, 2, 1, 6, &data).unwrap();
        assert_eq!(g.as_raw(), &vec![76, 29]);
        let g = frame_to_gray(PixelLayout::Rgb24, 2, 1, 6, &data).unwrap();
        assert_eq!(g.as_raw(), &vec![29, 76]);
    }

    #[test]
    fn short_frame_is_an_error() {
        assert!(frame_to_gray(PixelLayout::Grey, 4, 4, 4, &[0; 15]).is_err());
        assert!(frame_to_gray(PixelLayout::Grey, 4, 4, 3, &[0; 64]).is_err());
        assert_eq!(PixelLayout::from_fourcc(*b"MJPG"), None);
    }
}

//! The TacTip camera over V4L2 (Linux), through `linuxvideo` (pure Rust: it issues the
//! ioctls itself, so the build needs no libv4l, libclang or kernel headers).
//!
//! Formats: `GREY`, `YUYV` (most USB cameras; the luma bytes are used), `RGB3`, `BGR3`.
//! Compressed formats (MJPG) are not decoded: pick a raw format in the driver.

use super::config::SensorConfig;
use super::preprocess::{preprocess, PreprocessConfig};
use super::sensor::{frame_to_gray, PixelLayout, SensorError, TactileCamera};
use image::GrayImage;
use linuxvideo::format::{PixFormat, PixelFormat};
use linuxvideo::stream::ReadStream;
use linuxvideo::{BufType, Device};
use std::path::PathBuf;

/// A streaming V4L2 capture with the lab's preprocessing.
pub struct V4l2Camera {
    path: PathBuf,
    stream: ReadStream,
    layout: PixelLayout,
    width: u32,
    height: u32,
    stride: usize,
    discard: u32,
    preprocess: PreprocessConfig,
}

impl std::fmt::Debug for V4l2Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("V4l2Camera")
            .field("path", &self.path)
            .field("layout", &self.layout)
            .field("size", &(self.width, self.height))
            .finish()
    }
}

impl V4l2Camera {
    /// Open `cfg.device`, pick the first raw format it offers (GREY, YUYV, RGB3, BGR3 in
    /// that order of preference) at about `cfg.capture_size`, and start streaming.
    pub fn open(cfg: &SensorConfig, preprocess: PreprocessConfig) -> Result<Self, SensorError> {
        preprocess.validate()?;
        let path = cfg.device.clone();
        let dev_err = |detail: String| SensorError::Device {
            path: path.clone(),
            detail,
        };
        let device = Device::open(&path).map_err(|e| dev_err(e.to_string()))?;
        let offered: Vec<PixelFormat> = device
            .formats(BufType::VIDEO_CAPTURE)
            .map(|r| r.map(|f| f.pixel_format()))
            .collect::<Result<_, _>>()
            .map_err(|e| dev_err(format!("listing formats: {e}")))?;
        let wanted = [b"GREY", b"YUYV", b"RGB3", b"BGR3"];
        let chosen = wanted
            .iter()
            .map(|f| PixelFormat::from_fourcc(**f))
            .find(|f| offered.contains(f))
            .ok_or_else(|| {
                let names: Vec<String> = offered
                    .iter()
                    .map(|f| String::from_utf8_lossy(&f.as_fourcc()).into_owned())
                    .collect();
                dev_err(format!(
                    "offers none of GREY, YUYV, RGB3, BGR3 (it offers {})",
                    names.join(", ")
                ))
            })?;
        let [w, h] = cfg.capture_size;
        let capture = device
            .video_capture(PixFormat::new(w, h, chosen))
            .map_err(|e| dev_err(format!("setting the format: {e}")))?;
        let fmt = capture.format();
        let layout = PixelLayout::from_fourcc(fmt.pixel_format().as_fourcc())
            .ok_or_else(|| dev_err("the driver switched to an unsupported format".into()))?;
        let (width, height, stride) = (fmt.width(), fmt.height(), fmt.bytes_per_line() as usize);
        let stream = capture
            .into_stream()
            .map_err(|e| dev_err(format!("starting the stream: {e}")))?;
        Ok(Self {
            path,
            stream,
            layout,
            width,
            height,
            stride,
            discard: cfg.discard_frames,
            preprocess,
        })
    }

    fn raw_frame(&mut self) -> Result<GrayImage, SensorError> {
        let (layout, w, h, stride) = (self.layout, self.width, self.height, self.stride);
        let mut out = None;
        self.stream
            .dequeue(|buf| {
                out = Some(frame_to_gray(layout, w, h, stride, &buf));
                Ok(())
            })
            .map_err(|e| SensorError::Device {
                path: self.path.clone(),
                detail: format!("capture: {e}"),
            })?;
        out.unwrap_or_else(|| Err(SensorError::Frame("no frame".into())))
    }
}

impl TactileCamera for V4l2Camera {
    /// A frame exposed after the call: first every frame the driver already holds (taken
    /// while the arm moved) is dropped, then `discard_frames` more (the one being exposed
    /// when the call came), then one is kept and preprocessed.
    fn capture(&mut self) -> Result<GrayImage, SensorError> {
        let path = self.path.clone();
        let dev = |e: std::io::Error| SensorError::Device {
            path: path.clone(),
            detail: format!("capture: {e}"),
        };
        // At most the stream's buffer count (2) are ready; the bound guards a driver that
        // never reports "would block".
        for _ in 0..16 {
            if self.stream.will_block().map_err(dev)? {
                break;
            }
            self.raw_frame()?;
        }
        for _ in 0..self.discard {
            self.raw_frame()?;
        }
        let gray = self.raw_frame()?;
        Ok(preprocess(&gray, &self.preprocess)?)
    }
}

//! Dataset folders: `DIR/images/NNNNNN.png` (128×128 8-bit gray) and `DIR/targets.csv` with at
//! least the columns `sensor_image` (file name relative to `DIR/images`), `pose_x_mm` and
//! `pose_yaw_deg` (the simulator also writes shear, contour position, shape and seed; they are
//! ignored here). Images are held in memory as bytes (16 KiB each).
//!
//! A lab's own layout loads with [`Dataset::load_with`]: [`Columns`] names the image, x (mm)
//! and yaw (degrees) columns, and a [`PreprocessConfig`] turns images that are not 128×128
//! 8-bit gray into that (gray conversion, crop, area resize, adaptive threshold, mask: the
//! camera's preprocessing, [`crate::preprocess`]).

use crate::config::IMAGE_SIZE;
use crate::error::{EstimatorError, Result};
use image::GrayImage;
use preprocess::{preprocess, rgb_to_gray, PreprocessConfig};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One labelled tactile image.
#[derive(Debug, Clone)]
pub struct Sample {
    /// File name relative to `DIR/images`.
    pub name: String,
    /// Edge-relative x in mm.
    pub x_mm: f64,
    /// Edge-relative yaw in degrees.
    pub yaw_deg: f64,
    /// 128·128 pixel bytes, row-major.
    pub pixels: Vec<u8>,
}

/// Which `targets.csv` columns hold the image file name, x (mm) and yaw (degrees).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Columns {
    /// File name relative to `DIR/images`. Default `sensor_image`.
    pub image: String,
    /// Edge-relative x in mm. Default `pose_x_mm`.
    pub x: String,
    /// Edge-relative yaw in degrees. Default `pose_yaw_deg`.
    pub yaw: String,
}

impl Default for Columns {
    fn default() -> Self {
        Columns {
            image: "sensor_image".into(),
            x: "pose_x_mm".into(),
            yaw: "pose_yaw_deg".into(),
        }
    }
}

impl std::str::FromStr for Columns {
    type Err = String;
    /// `x=COL,yaw=COL,image=COL`, all three keys, in any order.
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let (mut x, mut yaw, mut image) = (None, None, None);
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (k, v) = part
                .split_once('=')
                .map(|(k, v)| (k.trim(), v.trim()))
                .ok_or_else(|| format!("'{part}' is not KEY=COLUMN"))?;
            if v.is_empty() {
                return Err(format!("'{part}': empty column name"));
            }
            let slot = match k {
                "x" => &mut x,
                "yaw" => &mut yaw,
                "image" => &mut image,
                _ => return Err(format!("unknown key '{k}' (expected x, yaw and image)")),
            };
            if slot.replace(v.to_string()).is_some() {
                return Err(format!("'{k}' is mapped twice"));
            }
        }
        let need = |v: Option<String>, k: &str| {
            v.ok_or_else(|| format!("incomplete mapping: no '{k}=COLUMN' (need x, yaw and image)"))
        };
        Ok(Columns {
            x: need(x, "x")?,
            yaw: need(yaw, "yaw")?,
            image: need(image, "image")?,
        })
    }
}

impl std::fmt::Display for Columns {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "x={},yaw={},image={}", self.x, self.yaw, self.image)
    }
}

/// How to read a dataset folder: its column names and what to do with images that are not
/// 128×128 8-bit gray (`None`: refuse them, the default).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DatasetLayout {
    pub columns: Columns,
    pub preprocess: Option<PreprocessConfig>,
}

/// A loaded dataset folder.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub dir: PathBuf,
    pub samples: Vec<Sample>,
}

/// Check that a decoded image is 128×128 8-bit gray and return its bytes; `what` names it.
pub fn check_image(img: &image::DynamicImage, what: &str) -> Result<Vec<u8>> {
    let bad = |message: String| EstimatorError::BadImage {
        what: what.to_string(),
        message,
    };
    if img.width() as usize != IMAGE_SIZE || img.height() as usize != IMAGE_SIZE {
        return Err(bad(format!(
            "image is {}×{}, expected {IMAGE_SIZE}×{IMAGE_SIZE}",
            img.width(),
            img.height()
        )));
    }
    match img {
        image::DynamicImage::ImageLuma8(g) => Ok(g.as_raw().clone()),
        other => Err(bad(format!(
            "image has pixel format {:?}, expected 8-bit grayscale (1 channel)",
            other.color()
        ))),
    }
}

/// Check a `GrayImage` handed in by a caller (size only: the type fixes the format).
pub fn check_gray(img: &GrayImage, what: &str) -> Result<()> {
    if img.width() as usize != IMAGE_SIZE || img.height() as usize != IMAGE_SIZE {
        return Err(EstimatorError::BadImage {
            what: what.to_string(),
            message: format!(
                "image is {}×{}, expected {IMAGE_SIZE}×{IMAGE_SIZE}",
                img.width(),
                img.height()
            ),
        });
    }
    Ok(())
}

/// The largest side of an image file that is decoded (px): a camera frame is far smaller;
/// the header is read first, so a larger file is refused before its pixels are allocated.
pub const MAX_IMAGE_SIDE_PX: u32 = 8192;

/// Read and decode one image file, errors naming it. The header's size is checked against
/// [`MAX_IMAGE_SIDE_PX`] before decoding.
fn read_image(path: &Path) -> Result<image::DynamicImage> {
    let bytes = std::fs::read(path).map_err(|e| EstimatorError::io(path, e))?;
    let decode_err = |e: image::ImageError| EstimatorError::ImageDecode {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let reader = || {
        image::ImageReader::new(std::io::Cursor::new(&bytes))
            .with_guessed_format()
            .map_err(|e| EstimatorError::io(path, e))
    };
    let (w, h) = reader()?.into_dimensions().map_err(decode_err)?;
    if w > MAX_IMAGE_SIDE_PX || h > MAX_IMAGE_SIDE_PX {
        return Err(EstimatorError::BadImage {
            what: path.display().to_string(),
            message: format!(
                "image is {w}×{h}, larger than the {MAX_IMAGE_SIDE_PX} px a side this reads"
            ),
        });
    }
    reader()?.decode().map_err(decode_err)
}

/// Read and check one PNG file.
pub fn load_image(path: &Path) -> Result<Vec<u8>> {
    check_image(&read_image(path)?, &path.display().to_string())
}

/// A generated dataset's `meta.json` records how many samples it has; a `targets.csv` with
/// another row count (truncated, or from another run) is refused rather than used in part.
/// No meta.json, or one without `count`: nothing to check.
fn check_meta_count(dir: &Path, rows: usize) -> std::result::Result<(), String> {
    let path = dir.join("meta.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(());
    };
    let meta: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| format!("{} is not valid JSON: {e}", path.display()))?;
    match meta.get("count").and_then(|c| c.as_u64()) {
        Some(c) if c as usize != rows => Err(format!(
            "{rows} rows, but {} says count {c}: the dataset is incomplete or mixed; \
             regenerate it (or `generate --resume` to finish it)",
            path.display()
        )),
        _ => Ok(()),
    }
}

/// Read one PNG file as the network's input: 128×128 8-bit gray as it is, anything else
/// through `pre` (gray conversion first: RGB by BT.601, other formats by `image`'s own) when
/// given, else an error naming the file.
pub fn load_image_with(path: &Path, pre: Option<&PreprocessConfig>) -> Result<Vec<u8>> {
    let Some(cfg) = pre else {
        return load_image(path);
    };
    let img = read_image(path)?;
    let what = path.display().to_string();
    if let Ok(px) = check_image(&img, &what) {
        return Ok(px);
    }
    if cfg.size != [IMAGE_SIZE as u32; 2] {
        return Err(EstimatorError::BadImage {
            what,
            message: format!(
                "preprocessing to {}×{}, the network needs {IMAGE_SIZE}×{IMAGE_SIZE}",
                cfg.size[0], cfg.size[1]
            ),
        });
    }
    let gray = match img {
        image::DynamicImage::ImageLuma8(g) => g,
        image::DynamicImage::ImageRgb8(rgb) => rgb_to_gray(&rgb),
        other => rgb_to_gray(&other.to_rgb8()),
    };
    let out = preprocess(&gray, cfg).map_err(|e| EstimatorError::BadImage {
        what,
        message: format!("preprocessing: {e}"),
    })?;
    Ok(out.into_raw())
}

impl Dataset {
    /// Load `dir/targets.csv` and every image it lists (the default layout; as many rows as
    /// `meta.json`'s `count`, where it has one).
    pub fn load(dir: &Path) -> Result<Self> {
        Self::load_with(dir, &DatasetLayout::default())
    }

    /// Load with another column mapping and, optionally, preprocessing of images that are not
    /// 128×128 8-bit gray. A mapped column missing from the header is an error naming it.
    pub fn load_with(dir: &Path, layout: &DatasetLayout) -> Result<Self> {
        let csv_path = dir.join("targets.csv");
        let ds = |message: String| EstimatorError::Dataset {
            path: csv_path.clone(),
            message,
        };
        let file = std::fs::File::open(&csv_path).map_err(|e| EstimatorError::io(&csv_path, e))?;
        let mut rdr = csv::Reader::from_reader(std::io::BufReader::new(file));
        let headers = rdr
            .headers()
            .map_err(|e| ds(format!("cannot read header: {e}")))?
            .clone();
        let cols = &layout.columns;
        let col = |name: &str, what: &str| {
            headers
                .iter()
                .position(|h| h.trim() == name)
                .ok_or_else(|| {
                    let role = if *cols == Columns::default() {
                        String::new()
                    } else {
                        format!(" (mapped to {what})")
                    };
                    ds(format!("missing column '{name}'{role}"))
                })
        };
        let (ci, cx, cy) = (
            col(&cols.image, "image")?,
            col(&cols.x, "x")?,
            col(&cols.yaw, "yaw")?,
        );
        let (name_i, name_x, name_y) = (cols.image.as_str(), cols.x.as_str(), cols.yaw.as_str());
        let mut samples = Vec::new();
        for (row, rec) in rdr.records().enumerate() {
            let line = row + 2;
            let rec = rec.map_err(|e| ds(format!("line {line}: {e}")))?;
            let field = |c: usize, name: &str| {
                rec.get(c)
                    .map(str::trim)
                    .ok_or_else(|| ds(format!("line {line}: missing field '{name}'")))
            };
            let num = |c: usize, name: &str| -> Result<f64> {
                let s = field(c, name)?;
                let v: f64 = s
                    .parse()
                    .map_err(|_| ds(format!("line {line}: {name} = '{s}' is not a number")))?;
                if !v.is_finite() {
                    return Err(ds(format!("line {line}: {name} = {s} is not finite")));
                }
                if v.abs() > crate::config::MAX_LABEL {
                    return Err(ds(format!(
                        "line {line}: {name} = {s} is beyond ±{:e}",
                        crate::config::MAX_LABEL
                    )));
                }
                Ok(v)
            };
            let name = field(ci, name_i)?.to_string();
            if name.is_empty() {
                return Err(ds(format!("line {line}: empty {name_i}")));
            }
            let x_mm = num(cx, name_x)?;
            let yaw_deg = num(cy, name_y)?;
            let pixels =
                load_image_with(&dir.join("images").join(&name), layout.preprocess.as_ref())?;
            samples.push(Sample {
                name,
                x_mm,
                yaw_deg,
                pixels,
            });
        }
        if samples.is_empty() {
            return Err(ds("no samples".into()));
        }
        check_meta_count(dir, samples.len()).map_err(ds)?;
        Ok(Dataset {
            dir: dir.to_path_buf(),
            samples,
        })
    }

    /// Indices of the samples named in `names`, in that order; errors on an unknown name.
    pub fn indices_of(&self, names: &[String]) -> Result<Vec<usize>> {
        let map: std::collections::HashMap<&str, usize> = self
            .samples
            .iter()
            .enumerate()
            .map(|(i, s)| (s.name.as_str(), i))
            .collect();
        names
            .iter()
            .map(|n| {
                map.get(n.as_str())
                    .copied()
                    .ok_or_else(|| EstimatorError::Dataset {
                        path: self.dir.join("targets.csv"),
                        message: format!("image '{n}' of the model's split is not in this dataset"),
                    })
            })
            .collect()
    }
}

/// The seeded train/validation/test split, saved as `split.json` (image names), with an
/// optional calibration split: samples the mean never trains on, for fitting what carries σ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Split {
    pub seed: u64,
    pub train: Vec<String>,
    pub val: Vec<String>,
    pub test: Vec<String>,
    /// Held out from training, validation and test (empty in files written before it).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cal: Vec<String>,
}

impl Split {
    /// Shuffle with `seed` and cut: `val_fraction` and `test_fraction` of the samples (at
    /// least one each when there are ≥ 3 samples), the rest for training.
    pub fn new(ds: &Dataset, seed: u64, val_fraction: f64, test_fraction: f64) -> Result<Self> {
        Self::with_calibration(ds, seed, val_fraction, test_fraction, 0.0)
    }

    /// [`Split::new`] with `cal_fraction` of the samples cut as a calibration split after
    /// the validation and test ones (none for 0, so the other three equal `new`'s).
    pub fn with_calibration(
        ds: &Dataset,
        seed: u64,
        val_fraction: f64,
        test_fraction: f64,
        cal_fraction: f64,
    ) -> Result<Self> {
        for (name, f) in [
            ("val_fraction", val_fraction),
            ("test_fraction", test_fraction),
            ("cal_fraction", cal_fraction),
        ] {
            if !(0.0..0.5).contains(&f) {
                return Err(EstimatorError::invalid(name, f, "must be in [0, 0.5)"));
            }
        }
        let n = ds.samples.len();
        if n < 3 {
            return Err(EstimatorError::Dataset {
                path: ds.dir.join("targets.csv"),
                message: format!("{n} samples: need at least 3 for a train/val/test split"),
            });
        }
        let mut idx: Vec<usize> = (0..n).collect();
        idx.shuffle(&mut ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_5EED));
        let nv = ((n as f64 * val_fraction).round() as usize).max(1);
        let nt = ((n as f64 * test_fraction).round() as usize).max(1);
        let nc = (n as f64 * cal_fraction).round() as usize;
        if nv + nt + nc >= n {
            return Err(EstimatorError::Dataset {
                path: ds.dir.join("targets.csv"),
                message: format!(
                    "{n} samples leave none for training after {nv} validation, {nt} test and {nc} calibration samples"
                ),
            });
        }
        let names = |r: &[usize]| r.iter().map(|&i| ds.samples[i].name.clone()).collect();
        Ok(Split {
            seed,
            val: names(&idx[..nv]),
            test: names(&idx[nv..nv + nt]),
            cal: names(&idx[nv + nt..nv + nt + nc]),
            train: names(&idx[nv + nt + nc..]),
        })
    }
}

/// Write a small synthetic dataset in the `generate` format, for tests and demos (no physics):
/// a bright disc whose column follows x (−4..4 mm) and whose row follows yaw (−30..30°), on a
/// sparse dot pattern. Labels are drawn uniformly from `seed`.
pub fn write_synthetic(dir: &Path, n: usize, seed: u64) -> Result<()> {
    use rand::Rng;
    let img_dir = dir.join("images");
    std::fs::create_dir_all(&img_dir).map_err(|e| EstimatorError::io(&img_dir, e))?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut csv = String::from(
        "sensor_image,pose_x_mm,pose_yaw_deg,shear_x_mm,shear_y_mm,shear_yaw_deg,contour_s_mm,shape,seed\n",
    );
    for i in 0..n {
        let x: f64 = rng.random_range(-4.0..4.0);
        let yaw: f64 = rng.random_range(-30.0..30.0);
        let (cx, cy) = (64.0 + 10.0 * x, 64.0 + 1.2 * yaw);
        let img = GrayImage::from_fn(IMAGE_SIZE as u32, IMAGE_SIZE as u32, |c, r| {
            let (dx, dy) = (c as f64 - cx, r as f64 - cy);
            let on = dx * dx + dy * dy < 18.0 * 18.0 || (c % 16 == 0 && r % 16 == 0);
            image::Luma([if on { 255 } else { 0 }])
        });
        let name = format!("{i:06}.png");
        let path = img_dir.join(&name);
        img.save(&path)
            .map_err(|e| EstimatorError::io(&path, std::io::Error::other(e.to_string())))?;
        csv.push_str(&format!(
            "{name},{x:.4},{yaw:.4},0,0,0,0,synthetic,{seed}\n"
        ));
    }
    let p = dir.join("targets.csv");
    std::fs::write(&p, csv).map_err(|e| EstimatorError::io(&p, e))
}

#[cfg(test)]
mod tests {
    use crate::config::*;
    use crate::data::Dataset;
    use crate::test_util::{err_string, synth, R};

    #[test]
    fn label_normalisation_round_trips() {
        let l = LabelRanges::from_labels([(-3.0, -40.0), (5.0, 20.0), (1.0, 0.0)].into_iter());
        assert_eq!(l.x_mm.normalise(-3.0), -1.0);
        assert_eq!(l.x_mm.normalise(5.0), 1.0);
        assert_eq!(l.yaw_deg.normalise(-40.0), -1.0);
        for v in [-3.0, -1.234, 0.0, 4.99] {
            assert!((l.x_mm.denormalise(l.x_mm.normalise(v)) - v).abs() < 1e-12);
        }
        for v in [-40.0, 7.5, 20.0] {
            assert!((l.yaw_deg.denormalise(l.yaw_deg.normalise(v)) - v).abs() < 1e-12);
        }
    }

    #[test]
    fn bad_images_are_named() -> R {
        let (d, _) = synth(3, 15)?;
        let p = d.path().join("images").join("000001.png");
        image::GrayImage::new(100, 128).save(&p)?;
        let e = err_string(Dataset::load(d.path()));
        assert!(e.contains("000001.png") && e.contains("100×128"), "{e}");
        image::RgbImage::new(128, 128).save(&p)?;
        let e = err_string(Dataset::load(d.path()));
        assert!(e.contains("000001.png") && e.contains("grayscale"), "{e}");
        std::fs::remove_file(&p)?;
        let e = err_string(Dataset::load(d.path()));
        assert!(e.contains("000001.png"), "{e}");
        Ok(())
    }

    #[test]
    fn column_mappings_parse_and_incomplete_ones_name_the_gap() {
        use crate::data::Columns;
        let c: Columns = "yaw=pose_6, x=pose_2,image=img".parse().unwrap();
        assert_eq!(
            (c.x.as_str(), c.yaw.as_str(), c.image.as_str()),
            ("pose_2", "pose_6", "img")
        );
        assert_eq!(c.to_string().parse::<Columns>().unwrap(), c);
        for (text, needle) in [
            ("x=pose_2,image=img", "no 'yaw=COLUMN'"),
            ("x=pose_2,yaw=pose_6", "no 'image=COLUMN'"),
            ("x=pose_2,yaw=pose_6,image=img,z=q", "unknown key 'z'"),
            ("x=a,x=b,yaw=c,image=d", "'x' is mapped twice"),
            ("x=,yaw=c,image=d", "empty column name"),
            ("x", "not KEY=COLUMN"),
        ] {
            let e = text.parse::<Columns>().unwrap_err();
            assert!(e.contains(needle), "{text}: {e}");
        }
    }

    #[test]
    fn a_lab_layout_loads_with_its_columns_and_preprocessing() -> R {
        use crate::data::{Columns, DatasetLayout};
        use preprocess::{preprocess, rgb_to_gray, PreprocessConfig};
        let (d, ds) = synth(4, 18)?;
        // The lab's column names (and order), one RGB 200×160 frame.
        let t = d.path().join("targets.csv");
        let csv = std::fs::read_to_string(&t)?;
        let csv = csv.replacen(
            "sensor_image,pose_x_mm,pose_yaw_deg",
            "frame,pose_2,pose_6",
            1,
        );
        std::fs::write(&t, csv)?;
        let frame = image::RgbImage::from_fn(200, 160, |x, y| {
            image::Rgb([(x % 251) as u8, ((x + y) % 253) as u8, (y * 3 % 255) as u8])
        });
        frame.save(d.path().join("images").join("000002.png"))?;
        let columns: Columns = "x=pose_2,yaw=pose_6,image=frame".parse()?;
        let lab = DatasetLayout {
            columns: columns.clone(),
            preprocess: Some(PreprocessConfig::default()),
        };
        let got = Dataset::load_with(d.path(), &lab)?;
        assert_eq!(got.samples.len(), 4);
        for (a, b) in got.samples.iter().zip(&ds.samples) {
            assert_eq!((a.x_mm, a.yaw_deg, &a.name), (b.x_mm, b.yaw_deg, &b.name));
        }
        // 128×128 gray images are used as they are; the frame went through the camera path.
        assert_eq!(got.samples[0].pixels, ds.samples[0].pixels);
        let want = preprocess(&rgb_to_gray(&frame), &PreprocessConfig::default())?;
        assert_eq!(got.samples[2].pixels, want.into_raw());
        // Without preprocessing the frame is refused, naming it.
        let plain = DatasetLayout {
            columns,
            preprocess: None,
        };
        let e = err_string(Dataset::load_with(d.path(), &plain));
        assert!(e.contains("000002.png") && e.contains("200×160"), "{e}");
        // A mapped column that is not in the file is named, with its role.
        let missing = DatasetLayout {
            columns: "x=pose_2,yaw=pose_9,image=frame".parse()?,
            preprocess: None,
        };
        let e = err_string(Dataset::load_with(d.path(), &missing));
        assert!(
            e.contains("missing column 'pose_9' (mapped to yaw)") && !e.contains('\n'),
            "{e}"
        );
        // A preprocessing that does not give 128×128 is refused.
        let small = DatasetLayout {
            preprocess: Some(PreprocessConfig {
                size: [64, 64],
                ..Default::default()
            }),
            ..lab
        };
        let e = err_string(Dataset::load_with(d.path(), &small));
        assert!(e.contains("64×64"), "{e}");
        Ok(())
    }

    #[test]
    fn bad_targets_are_reported() -> R {
        let (d, _) = synth(3, 16)?;
        let t = d.path().join("targets.csv");
        let good = std::fs::read_to_string(&t)?;
        std::fs::write(&t, good.replace("pose_yaw_deg", "yaw"))?;
        let e = err_string(Dataset::load(d.path()));
        assert!(e.contains("missing column 'pose_yaw_deg'"), "{e}");
        let mut lines: Vec<String> = good.lines().map(String::from).collect();
        let f: Vec<&str> = lines[2].split(',').collect();
        let mut f: Vec<String> = f.into_iter().map(String::from).collect();
        f[1] = "NaN".into();
        lines[2] = f.join(",");
        std::fs::write(&t, lines.join("\n"))?;
        let e = err_string(Dataset::load(d.path()));
        assert!(e.contains("line 3") && e.contains("pose_x_mm"), "{e}");
        Ok(())
    }

    #[test]
    fn targets_with_fewer_rows_than_meta_count_are_refused() -> R {
        let (d, _) = synth(3, 17)?;
        std::fs::write(d.path().join("meta.json"), "{\"count\": 3}")?;
        Dataset::load(d.path())?;
        let t = d.path().join("targets.csv");
        let good = std::fs::read_to_string(&t)?;
        let short: Vec<&str> = good.lines().take(3).collect();
        std::fs::write(&t, short.join("\n") + "\n")?;
        let e = err_string(Dataset::load(d.path()));
        assert!(e.contains("2 rows") && e.contains("count 3"), "{e}");
        Ok(())
    }
}

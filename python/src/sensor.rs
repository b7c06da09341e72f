//! `tactile_bench.Sensor`: the simulated TacTip over one object, taking images the way the
//! `render` command and a dataset sample do (place at the sheared pose, press, slide to the
//! labelled edge pose, render), and sliding on from there in contact.

use crate::array::image_to_py;
use crate::error::{lib_err, value};
use numpy::PyArray2;
use pyo3::prelude::*;
use shapes::{EdgePose, Pose2};
use sim::TactileSensor;
use std::path::PathBuf;

/// A range check with the CLI's bounds and message (`tactile_bench::args::check`).
pub fn in_range(name: &str, v: f64, lo: f64, hi: f64) -> PyResult<f64> {
    tactile_bench::args::check(v, lo, hi).map_err(|m| value(format!("{name} = {v}: {m}")))
}

/// The sensor config of `config` (a sim TOML file; the defaults when `None`) and `scenario`
/// (`ideal`, `lab`; `None`: the config's own, else `lab`), as `render --scenario`.
pub fn sensor_config(
    config: Option<PathBuf>,
    scenario: Option<&str>,
) -> PyResult<sim::SensorConfig> {
    let scenario = scenario
        .map(|s| tactile_bench::args::scenario(s).map_err(|m| value(format!("scenario: {m}"))))
        .transpose()?;
    Ok(
        tactile_bench::generate::load_config_in(config.as_deref(), scenario)
            .map_err(lib_err)?
            .sensor,
    )
}

/// A simulated TacTip (`sim::TactileSensor`) over one object.
///
/// `config`: a simulator TOML (configs/sim-default.toml's keys; the defaults when omitted);
/// `scenario`: a named sensor set-up (`ideal`, `lab`: docs/scenarios.md); `seed`: the
/// per-frame camera noise seed, as `render --noise-seed` (`None`: the noiseless image; the
/// per-sensor variation of `noise.sensor_seed` is part of the sensor and always there);
/// `shape`: disk, clover, teardrop, or an x_mm,y_mm outline CSV.
#[pyclass(module = "tactile_bench")]
pub struct Sensor {
    sensor: TactileSensor,
    seed: Option<u64>,
    /// Images since the last press (the slow drift's clock of the next slide image).
    frame: u64,
}

impl Sensor {
    fn noise(&self) -> Option<u64> {
        self.seed
    }
}

#[pymethods]
impl Sensor {
    #[new]
    #[pyo3(signature = (config=None, scenario=None, seed=Some(0), shape="disk"))]
    fn new(
        config: Option<PathBuf>,
        scenario: Option<&str>,
        seed: Option<u64>,
        shape: &str,
    ) -> PyResult<Self> {
        let cfg = sensor_config(config, scenario)?;
        let object = tactile_bench::generate::load_shape(shape).map_err(lib_err)?;
        Ok(Self {
            sensor: TactileSensor::new(&cfg, object).map_err(lib_err)?,
            seed,
            frame: 0,
        })
    }

    /// Press at edge pose (`x_mm`, `yaw_deg`) of the contour point at arc length `s_mm` and
    /// return the 128×128 `uint8` image (0/255). As `render`: the lifted sensor is placed at
    /// the pose composed with `shear` (`(x_mm, y_mm, yaw_deg)` in the pose's frame, default
    /// none), pressed to `depth_mm` (default the config's `contact.depth_mm`), slid to the
    /// pose and rendered with the noise of `seed`. The same arguments and seed give the same
    /// bytes as `tactile-bench render --noise-seed SEED`.
    #[pyo3(signature = (x_mm, yaw_deg, depth_mm=None, shear=None, s_mm=0.0))]
    fn press<'py>(
        &mut self,
        py: Python<'py>,
        x_mm: f64,
        yaw_deg: f64,
        depth_mm: Option<f64>,
        shear: Option<(f64, f64, f64)>,
        s_mm: f64,
    ) -> PyResult<Bound<'py, PyArray2<u8>>> {
        in_range("x_mm", x_mm, -20.0, 20.0)?;
        in_range("yaw_deg", yaw_deg, -180.0, 180.0)?;
        in_range("s_mm", s_mm, -1e6, 1e6)?;
        if let Some(d) = depth_mm {
            in_range("depth_mm", d, 0.0, 10.0)?;
        }
        let (sx, sy, syaw) = shear.unwrap_or((0.0, 0.0, 0.0));
        in_range("shear x_mm", sx, -20.0, 20.0)?;
        in_range("shear y_mm", sy, -20.0, 20.0)?;
        in_range("shear yaw_deg", syaw, -90.0, 90.0)?;
        let noise = self.noise();
        let sensor = &mut self.sensor;
        let img = py
            .detach(|| -> Result<_, sim::SimError> {
                let b = sensor.object().point_at(s_mm);
                let target = Pose2::from_edge(&b, EdgePose::new(x_mm, yaw_deg));
                sensor.try_place(target.compose(&Pose2::new(sx, sy, syaw)))?;
                match depth_mm {
                    Some(d) => sensor.press_to(d)?,
                    None => sensor.press()?,
                };
                sensor.slide_to(target)?;
                Ok(sensor.render(noise))
            })
            .map_err(lib_err)?;
        self.frame = 1;
        image_to_py(py, img)
    }

    /// Slide in contact (keeping the depth) to edge pose (`x_mm`, `yaw_deg`) of the contour
    /// point at arc length `s_mm` (default: the point closest to the sensor now) and return
    /// the image. The skin keeps the shear of the path since the last `press`; the k-th
    /// slide image after a press is frame k of the noise's drift clock. Needs a press first.
    #[pyo3(signature = (x_mm, yaw_deg, s_mm=None))]
    fn slide<'py>(
        &mut self,
        py: Python<'py>,
        x_mm: f64,
        yaw_deg: f64,
        s_mm: Option<f64>,
    ) -> PyResult<Bound<'py, PyArray2<u8>>> {
        in_range("x_mm", x_mm, -20.0, 20.0)?;
        in_range("yaw_deg", yaw_deg, -180.0, 180.0)?;
        if let Some(s) = s_mm {
            in_range("s_mm", s, -1e6, 1e6)?;
        }
        if !self.sensor.is_pressed() {
            return Err(value("slide needs a pressed sensor: call press() first"));
        }
        let (noise, frame) = (self.noise(), self.frame);
        let sensor = &mut self.sensor;
        let img = py
            .detach(|| -> Result<_, sim::SimError> {
                let object = sensor.object().clone();
                let s = s_mm.unwrap_or_else(|| object.arc_length_of(sensor.pose().position()));
                let target = Pose2::from_edge(&object.point_at(s), EdgePose::new(x_mm, yaw_deg));
                sensor.slide_to(target)?;
                Ok(sensor.render_frame(noise, frame, None))
            })
            .map_err(lib_err)?;
        self.frame += 1;
        image_to_py(py, img)
    }

    /// Lift the sensor off (contact ends, the skin relaxes).
    fn lift(&mut self, py: Python<'_>) -> PyResult<()> {
        let sensor = &mut self.sensor;
        py.detach(|| sensor.lift()).map_err(lib_err)?;
        Ok(())
    }

    /// The sensor's pose in the work frame, `(x_mm, y_mm, yaw_deg)`.
    #[getter]
    fn pose(&self) -> (f64, f64, f64) {
        let p = self.sensor.pose();
        (p.x_mm, p.y_mm, p.yaw_deg)
    }

    /// The true edge pose (the label) where the sensor is, `(x_mm, yaw_deg)`.
    #[getter]
    fn edge_pose(&self) -> (f64, f64) {
        let e = self.sensor.edge_pose();
        (e.x_mm, e.yaw_deg)
    }

    /// Whether the sensor is pressed.
    #[getter]
    fn pressed(&self) -> bool {
        self.sensor.is_pressed()
    }

    /// Pins with positive indentation.
    #[getter]
    fn pressed_pins(&self) -> usize {
        self.sensor.pressed_pin_count()
    }

    /// The noise seed (`None`: noiseless images).
    #[getter]
    fn seed(&self) -> Option<u64> {
        self.seed
    }

    fn __repr__(&self) -> String {
        format!(
            "Sensor(shape={:?}, seed={:?}, pressed={})",
            self.sensor.object().name(),
            self.seed,
            self.sensor.is_pressed()
        )
    }
}

//! Print each pressed-side pin's signed distance from the edge, indentation and displacement
//! after a press at x = −1 mm, yaw 15°: `cargo run --release -p sim --example profile`.
use shapes::{Contour, Disk, EdgePose, Pose2};
use sim::{SensorConfig, TactileSensor};
use std::sync::Arc;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let disk: Arc<dyn Contour> = Arc::new(Disk::default());
    let cfg = SensorConfig::default();
    let mut s = TactileSensor::new(&cfg, disk.clone())?;
    let pose = Pose2::from_edge(&disk.point_at(0.0), EdgePose::new(-1.0, 15.0));
    s.place(pose);
    s.press()?;
    let iso = pose.isometry();
    let mut rows: Vec<_> = s
        .pins()
        .into_iter()
        .map(|p| (disk.signed_distance(iso * p.rest_mm), p))
        .filter(|(sd, p)| sd.abs() < 5.0 && p.rest_mm.coords.norm() < 12.0)
        .collect();
    rows.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (sd, p) in rows {
        let d = p.displacement_mm();
        println!(
            "sd {sd:6.2}  r {:5.2}  δ {:5.3}  disp ({:6.3}, {:6.3}) |{:.3}|",
            p.rest_mm.coords.norm(),
            p.indentation_mm,
            d.x,
            d.y,
            d.norm()
        );
    }
    Ok(())
}

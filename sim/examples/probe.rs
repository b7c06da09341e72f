//! Press, slide and lift once over the default disk and print what happened: settle steps,
//! pressed pins, the mean lag of the pressed pins, and timings. `cargo run --release -p sim --example probe`
use shapes::{Contour, Disk, EdgePose, Pose2};
use sim::{SensorConfig, TactileSensor};
use std::sync::Arc;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let disk: Arc<dyn Contour> = Arc::new(Disk::default());
    let cfg = SensorConfig::default();
    let mut s = TactileSensor::new(&cfg, disk.clone())?;
    let b = disk.point_at(0.0);
    let target = Pose2::from_edge(&b, EdgePose::new(-1.0, 0.0));
    let t0 = Instant::now();
    let n = 200;
    let mut steps = (0, 0, 0);
    for k in 0..n {
        let start = target.compose(&Pose2::new(0.0, if k % 2 == 0 { 4.0 } else { -4.0 }, 3.0));
        s.place(start);
        let p = s.press()?;
        let sl = s.slide_to(target)?;
        let l = s.lift()?;
        steps.0 += p.steps;
        steps.1 += sl.steps;
        steps.2 += l.steps;
        if k < 2 {
            println!("press {p:?}\nslide {sl:?}\nlift {l:?}");
        }
    }
    let dt = t0.elapsed().as_secs_f64() / n as f64;
    println!(
        "per sample {:.3} ms; mean steps press {} slide {} lift {}",
        dt * 1e3,
        steps.0 / n,
        steps.1 / n,
        steps.2 / n
    );
    s.place(target);
    s.press()?;
    println!("pressed pins {}", s.pressed_pin_count());
    let maxd = s
        .pins()
        .iter()
        .map(|p| p.displacement_mm().norm())
        .fold(0.0, f64::max);
    println!("max displacement after press {maxd:.3} mm");
    for len in [0.25, 0.5, 1.0, 2.0, 4.0, 8.0] {
        s.place(target.compose(&Pose2::new(0.0, -len, 0.0)));
        s.press()?;
        s.slide_to(target)?;
        let pins = s.pins();
        let lag: Vec<f64> = pins
            .iter()
            .filter(|p| p.indentation_mm > 0.5)
            .map(|p| -p.displacement_mm().y)
            .collect();
        println!(
            "slide {len} mm: mean lag {:.3} mm over {} pins",
            lag.iter().sum::<f64>() / lag.len() as f64,
            lag.len()
        );
    }
    let t1 = Instant::now();
    let mut bytes = 0;
    for k in 0..1000 {
        let img = s.render(Some(k));
        bytes += sim::encode_png(&img)?.len();
    }
    println!(
        "render+png {:.1} us, {} B",
        t1.elapsed().as_secs_f64() * 1e3,
        bytes / 1000
    );
    s.render(Some(1)).save("/tmp/probe.png")?;
    s.render(None).save("/tmp/probe_clean.png")?;
    Ok(())
}

//! Regression tests from issue 38 (reliability, second round) against the binary: no
//! command destroys a model or writes into another command's folder, grids are sized before
//! they are allocated, values read from files are range-checked, and interruptions leave a
//! status. Each test's comment says what broke.

mod common;
use common::{assert_one_line_error, bench, s, tiny_training};

type R = Result<(), Box<dyn std::error::Error>>;

const TINY: &str = "epochs = 1\nbatch_size = 8\nseed = 3\nval_fraction = 0.2\n\
                    test_fraction = 0.2\n[net]\nwidth = 2\nstem_stride = 4\nhidden = 16\n";

#[test]
fn train_never_overwrites_a_model_and_force_replaces_it_whole() -> R {
    // Broke: `train --out` into a copy of results/model replaced its weights, kept the old
    // mc.json and then failed: the model was gone.
    let tmp = tempfile::tempdir()?;
    let (data, cfg, model) = tiny_training(tmp.path(), 30, 4, TINY)?;
    let train = |extra: &[&str]| {
        let mut a = vec![
            "train",
            "--data",
            s(&data),
            "--out",
            s(&model),
            "--config",
            s(&cfg),
        ];
        a.extend_from_slice(extra);
        bench(&a)
    };
    let r = train(&[]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    // A stale file of the old model (as a tuned model's mc.json).
    std::fs::write(model.join("mc.json"), b"stale")?;
    let before = std::fs::read(model.join("model.safetensors"))?;
    let r = train(&[]);
    assert_one_line_error(&r, "holds a model");
    assert_eq!(
        std::fs::read(model.join("model.safetensors"))?,
        before,
        "untouched"
    );
    // --force trains beside it and swaps the whole folder in: no stale file survives.
    let r = train(&["--force"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(
        !model.join("mc.json").exists(),
        "the old folder was replaced whole"
    );
    assert!(model.join("model.json").exists());
    let left: Vec<_> = std::fs::read_dir(tmp.path())?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(left.is_empty(), "no temporary folder left: {left:?}");
    Ok(())
}

#[test]
fn a_command_refuses_a_folder_of_another_kind() -> R {
    // Broke: `evaluate --out` into a servo run folder wrote there (exit 0).
    let tmp = tempfile::tempdir()?;
    let run = tmp.path().join("run");
    std::fs::create_dir(&run)?;
    std::fs::write(run.join("trajectory.csv"), "step\n")?;
    std::fs::write(run.join("metrics.json"), "{}")?;
    let r = bench(&["evaluate", "--data", "nowhere", "--out", s(&run)]);
    assert_one_line_error(&r, "a servo run");
    let model = tmp.path().join("model");
    std::fs::create_dir(&model)?;
    std::fs::write(model.join("model.json"), "{}")?;
    let r = bench(&["generate", "--samples", "1", "--force", "--out", s(&model)]);
    assert_one_line_error(&r, "a model");
    assert!(model.join("model.json").exists());
    Ok(())
}

#[test]
fn a_montage_grid_is_capped_before_it_is_allocated() {
    // Broke: `montage --xs`/`--yaws` of 2000 values each grew to 16.2 GB.
    let values = vec!["1"; 2000].join(",");
    let r = bench(&[
        "montage", "--xs", &values, "--yaws", &values, "--out", "m.png",
    ]);
    assert_one_line_error(&r, "--xs: 2000 values");
}

#[test]
fn a_sweep_past_the_run_cap_is_refused_while_parsing() {
    // Broke: an experiment of 10⁴ × 10⁴ runs with --max-runs 100000000 aborted on a failed
    // allocation of 67 GB.
    let r = bench(&[
        "experiment",
        "c.toml",
        "--out",
        "o",
        "--max-runs",
        "100000000",
    ]);
    assert_one_line_error(&r, "--max-runs");
}

#[test]
fn file_values_have_the_flags_ranges() -> R {
    // Broke: servo.pi.step_mm = 1e-9 made a lap of ≈ 10¹² steps; kp_x = 1e6 or −1 and an
    // oracle sd of 1e308 were accepted.
    let tmp = tempfile::tempdir()?;
    for (key, line, field) in [
        ("step", "[servo.pi]\nstep_mm = 1e-9", "pi.step_mm"),
        ("kp", "[servo.pi]\nkp_x = 1e6", "pi.kp_x"),
        ("kpneg", "[servo.pi]\nkp_x = -1", "pi.kp_x"),
        ("sd", "[oracle]\nsd_x_mm = 1e308", "oracle.sd_x_mm"),
    ] {
        let cfg = tmp.path().join(format!("{key}.toml"));
        std::fs::write(
            &cfg,
            format!("shape = \"disk\"\nestimator = \"oracle\"\n{line}\n"),
        )?;
        let out = tmp.path().join(key);
        let r = bench(&["servo", "--config", s(&cfg), "--out", s(&out)]);
        assert_one_line_error(&r, field);
    }
    Ok(())
}

#[test]
fn servo_refuses_a_robot_address_with_the_simulator() {
    // Broke: `servo --robot` with the sim backend was silently ignored.
    let r = bench(&[
        "servo",
        "--estimator",
        "oracle",
        "--shape",
        "disk",
        "--robot",
        "127.0.0.1:5000",
        "--out",
        "never",
    ]);
    assert_one_line_error(&r, "robot");
    assert!(!std::path::Path::new("never").exists());
}

#[test]
fn a_missing_required_argument_is_named() {
    // Broke: "the following required arguments were not provided: (see --help)" without
    // naming the argument (predict, servo, render).
    let r = bench(&["render", "--x", "0", "--yaw", "0"]);
    assert_one_line_error(&r, "--out");
}

#[cfg(unix)]
#[test]
fn a_fifo_shape_is_refused_instead_of_blocking() -> R {
    // Broke: `servo --shape FIFO` blocked on the read and ignored SIGTERM.
    let tmp = tempfile::tempdir()?;
    let fifo = tmp.path().join("shape.csv");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status()?;
    assert!(made.success());
    let r = bench(&[
        "servo",
        "--estimator",
        "oracle",
        "--shape",
        s(&fifo),
        "--out",
        s(&tmp.path().join("o")),
    ]);
    assert_one_line_error(&r, "not a regular file");
    Ok(())
}

#[test]
fn bench_estimator_counts_have_ranges() {
    // Broke: `bench estimator --iters 0` and `--threads 0` ran; `--threads 100000` hung.
    for (flag, v) in [
        ("--iters", "0"),
        ("--threads", "0"),
        ("--threads", "100000"),
    ] {
        let r = bench(&["bench", "estimator", flag, v]);
        assert_one_line_error(&r, flag);
    }
}

#[test]
fn metrics_refuses_rows_out_of_step_order_or_truncated() -> R {
    // Broke: `metrics` on shuffled rows gave S100 0.010 % instead of 95.584 % (the step
    // column was ignored); duplicate steps and a truncated row were accepted.
    let tmp = tempfile::tempdir()?;
    let row = |i: usize| {
        let a = (i as f64 * 10.0).to_radians();
        format!("{i},{},{},0", 25.0 * a.cos(), 25.0 * a.sin())
    };
    let header = "step,x_mm,y_mm,yaw_deg";
    let good: Vec<String> = (0..36).map(row).collect();
    let write = |name: &str, rows: &[String]| -> std::io::Result<std::path::PathBuf> {
        let p = tmp.path().join(name);
        std::fs::write(&p, format!("{header}\n{}\n", rows.join("\n")))?;
        Ok(p)
    };
    let ok = write("ok.csv", &good)?;
    assert!(
        bench(&["metrics", "--trajectory", s(&ok), "--shape", "disk"])
            .status
            .success()
    );
    let mut shuffled = good.clone();
    shuffled.swap(3, 20);
    let p = write("shuffled.csv", &shuffled)?;
    assert_one_line_error(
        &bench(&["metrics", "--trajectory", s(&p), "--shape", "disk"]),
        "step order",
    );
    let mut dup = good.clone();
    dup[5] = row(4);
    let p = write("dup.csv", &dup)?;
    assert_one_line_error(
        &bench(&["metrics", "--trajectory", s(&p), "--shape", "disk"]),
        "line 7",
    );
    let mut cut = good;
    cut.push("36,25.0".into());
    let p = write("cut.csv", &cut)?;
    assert_one_line_error(
        &bench(&["metrics", "--trajectory", s(&p), "--shape", "disk"]),
        "truncated",
    );
    Ok(())
}

#[test]
fn generate_resume_remakes_an_image_of_the_wrong_size() -> R {
    // Broke: `generate --resume` kept a valid 1×1 PNG in place of a sample (train then
    // failed on it).
    let tmp = tempfile::tempdir()?;
    let out = tmp.path().join("data");
    let gen = |extra: &[&str]| {
        let mut a = vec![
            "generate",
            "--samples",
            "2",
            "--seed",
            "1",
            "--out",
            s(&out),
        ];
        a.extend_from_slice(extra);
        bench(&a)
    };
    assert!(gen(&[]).status.success());
    let img = out.join("images").join("000001.png");
    image::GrayImage::new(1, 1).save(&img)?;
    let r = gen(&["--resume"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let back = image::open(&img)?;
    assert_eq!((back.width(), back.height()), (128, 128));
    Ok(())
}

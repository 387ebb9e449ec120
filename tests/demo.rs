//! The main job end to end on a tiny budget (`dino-sd demo`): every report section is written, the
//! checkpoint is one that infer / eval / resume accept, and the runnable API examples work.

mod common;
use common::*;

#[test]
fn demo_writes_every_report_section_and_a_usable_checkpoint() {
    let Some(dev) = dev() else { return };
    let out = std::env::temp_dir().join(format!("dino-sd-demo-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let mut args: Vec<std::ffi::OsString> = ["demo", "--samples", "3", "--size", "56x42"]
        .into_iter()
        .chain(["--steps", "4", "--eval-samples", "1", "--out"])
        .map(Into::into)
        .collect();
    args.push(out.clone().into_os_string());
    let stdout = dino_sd(&args);
    assert!(stdout.contains("training: 4 steps (--steps)"), "{stdout}");
    assert!(stdout.contains(" over 4 steps"), "{stdout}");
    assert!(stdout.contains("mRR: trained "), "{stdout}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for section in [
        "## Samples",
        "## Training loss",
        "## Robustness (paper Table 2 layout)",
        "## Untrained beside trained",
        "| jpeg_compression | 3 |",
        "img/sample_0.png",
    ] {
        assert!(md.contains(section), "report.md lacks {section:?}");
    }
    // Clean plus the 18 corruptions, for each of the three evaluations, each with its mRR.
    let robustness =
        &md[md.find("## Robustness").unwrap()..md.find("## Untrained beside").unwrap()];
    let rows = robustness
        .lines()
        .filter(|l| l.starts_with("| clean | - |") || l.contains(" | 3 | "))
        .count();
    assert_eq!(rows, 3 * 19, "{robustness}");
    assert_eq!(robustness.matches("\nmRR ").count(), 3, "{robustness}");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    for part in [
        "<table>",
        "img/sample_1.png",
        "img/loss.svg",
        "img/abs_rel.svg",
    ] {
        assert!(html.contains(part), "report.html lacks {part:?}");
    }
    assert!(md.contains("img/loss.svg") && md.contains("img/abs_rel.svg"));
    let loss = std::fs::read_to_string(out.join("img/loss.svg")).unwrap();
    for part in ["<svg", "optimizer step", "SILog", "total (weighted sum)"] {
        assert!(loss.contains(part), "loss.svg lacks {part:?}");
    }
    let bars = std::fs::read_to_string(out.join("img/abs_rel.svg")).unwrap();
    for part in [
        "<svg",
        "jpeg_compression (s3)",
        "untrained",
        "trained+pipeline",
    ] {
        assert!(bars.contains(part), "abs_rel.svg lacks {part:?}");
    }
    for f in [
        "img/sample_0.png",
        "img/loss.svg",
        "img/abs_rel.svg",
        "model.safetensors",
        "metrics.jsonl",
    ] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let logged = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
    assert_eq!(logged.lines().count(), 4, "one metrics line per step");
    // The checkpoint resumes training and loads for prediction.
    let mut tr = dino_sd::train::Trainer::resume(dev, &out.join("model.safetensors")).unwrap();
    assert_eq!(tr.steps_taken(), 4);
    tr.set_total_steps(5);
    let data =
        dino_sd::data::dataset::SurroundDataset::open(&out.join("data"), "train", None).unwrap();
    tr.step(&data).unwrap();
    let pred =
        dino_sd::infer::Predictor::from_checkpoint(dev, &out.join("model.safetensors")).unwrap();
    let views: Vec<image::RgbImage> = data
        .sample(0)
        .unwrap()
        .views
        .into_iter()
        .map(|v| v.image)
        .collect();
    assert_eq!(pred.predict(&views).unwrap().len(), 6);
    std::fs::remove_dir_all(&out).unwrap();
}

/// A budget that cannot train is refused before anything runs, with the option named.
#[test]
fn a_zero_training_budget_is_refused() {
    let out = dino_sd_output(&["demo", "--train-budget", "0", "--out", "/nonexistent/demo"]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("training budget"), "{e}");
}

#[test]
fn api_example_runs() {
    run_example("surround_depth");
}

/// The worker-thread example: a camera thread, a depth thread and a planner thread share one model.
#[test]
fn worker_thread_example_runs() {
    run_example("worker_thread");
}

fn run_example(name: &str) {
    if dev().is_none() {
        return;
    }
    // `cargo test` builds the examples next to the test binaries: target/<profile>/examples/.
    let exe = std::env::current_exe().unwrap();
    let profile_dir = exe.parent().and_then(|p| p.parent()).unwrap();
    let example = profile_dir
        .join("examples")
        .join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    assert!(example.is_file(), "{} was not built", example.display());
    let out = std::process::Command::new(&example).output().unwrap();
    assert!(
        out.status.success(),
        "the example {name} failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

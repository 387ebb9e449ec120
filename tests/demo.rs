//! The main job end to end on a tiny budget: every report section is written, the checkpoint is
//! one that infer / eval / resume accept, and the runnable API example works.

mod common;
use common::*;
use dino_sd::demo::{run, DemoOptions};

#[test]
fn demo_writes_every_report_section_and_a_usable_checkpoint() {
    let Some(dev) = dev() else { return };
    let out = std::env::temp_dir().join(format!("dino-sd-demo-{}", std::process::id()));
    let opts = DemoOptions {
        out: out.clone(),
        samples: 3,
        size: (56, 42),
        steps: Some(4),
        eval_samples: 1,
        ..DemoOptions::default()
    };
    let s = run(dev, &opts, &dino_sd::progress::Silent).unwrap();
    assert_eq!(s.losses.len(), 4);
    // Clean plus the 18 corruptions, for each of the three evaluations.
    for rep in [&s.untrained, &s.trained, &s.trained_pipeline] {
        assert_eq!(rep.rows.len(), 19);
        assert!(rep.mrr.is_some());
    }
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

/// Without --steps the run is sized to the budget from the measured step time, within 20-200 steps,
/// and says so.
#[test]
fn budget_sizes_the_training_run() {
    use dino_sd::demo::{StepsChosen, BUDGET_STEPS};
    assert_eq!(StepsChosen::from_budget(240.0, 1.5).steps(), 160);
    assert_eq!(StepsChosen::from_budget(240.0, 0.1).steps(), BUDGET_STEPS.1);
    assert_eq!(
        StepsChosen::from_budget(240.0, 60.0).steps(),
        BUDGET_STEPS.0
    );
    let d = StepsChosen::from_budget(240.0, 1.5).describe();
    assert!(
        d.starts_with("160 steps, sized to a 240 s training budget from a measured 1.50 s"),
        "{d}"
    );
    assert_eq!(StepsChosen::Fixed(7).describe(), "7 steps (--steps)");
    let bad = DemoOptions {
        train_budget_s: 0.0,
        ..DemoOptions::default()
    };
    let e = dino_sd::demo::validate(&bad).unwrap_err().to_string();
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

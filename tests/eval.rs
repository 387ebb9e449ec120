//! The evaluation protocol and `dino-sd eval` end to end on synthetic data: clean and corrupted
//! conditions, the test-time pipeline, flip TTA, the RoboDrive folder layout, mCE against a
//! baseline run, and the bad-input messages.

mod common;
use common::*;
use dino_sd::data::synth::{write_dataset, SynthConfig, WriteOptions};
use dino_sd::model::dinosd::{DinoSd, DinoSdConfig};
use dino_sd::train::{TrainConfig, Trainer};
use std::path::{Path, PathBuf};

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dino-sd-eval-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A synthetic dataset and an (untrained) checkpoint of the tiny model.
fn fixture(dir: &Path, dev: &dino_sd::Device) -> PathBuf {
    let mut sc = SynthConfig::new(3);
    (sc.width, sc.height) = (56, 42);
    write_dataset(&sc, &dir.join("data"), 5, WriteOptions::default()).unwrap();
    let cfg = TrainConfig {
        model: DinoSdConfig::tiny(),
        ..TrainConfig::default()
    };
    let tr = Trainer::new(dev, cfg.clone(), DinoSd::fresh(dev, &cfg.model, 1).unwrap()).unwrap();
    let ckpt = dir.join("model.safetensors");
    tr.save(&ckpt).unwrap();
    ckpt
}

fn eval(args: &[&str]) -> std::process::Output {
    dino_sd_output(&[&["eval"][..], args].concat())
}

#[test]
fn eval_command_prints_table_and_writes_json() {
    let Some(dev) = dev() else { return };
    let dir = scratch("cli");
    let ckpt = fixture(&dir, dev);
    let (data, out) = (dir.join("data"), dir.join("out"));
    let json_path = out.join("eval.json");
    let (ckpt_s, data_s) = (ckpt.to_str().unwrap(), data.to_str().unwrap());
    let run = |extra: &[&str]| {
        let mut args = vec![
            "--weights",
            ckpt_s,
            "--data",
            data_s,
            "--corruptions",
            "fog,pixelate",
            "--severity",
            "1,3",
        ];
        args.extend(["--denoise", "nlm", "--equalize", "cv2"]);
        args.extend(extra);
        eval(&args)
    };
    let o = run(&["--out", out.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    for row in [
        "| clean | - | nlm+cv2 |",
        "| fog | 1 |",
        "| pixelate | 3 |",
        "mRR",
        "Ground truth:",
    ] {
        assert!(stdout.contains(row), "missing {row:?} in\n{stdout}");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json_path).unwrap()).unwrap();
    assert_eq!(json["rows"].as_array().unwrap().len(), 5);
    let abs = json["rows"][0]["metrics"]["abs_rel"].as_f64().unwrap();
    assert!(abs.is_finite() && abs > 0.0);
    // mCE of the run against itself is exactly 100%.
    let o = run(&["--baseline", json_path.to_str().unwrap()]);
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("mCE 100.00%"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The defaults follow the RoboDrive track-4 protocol and the authors' test runner: relative depth
/// (per-image median scaling) and flip TTA, unless `--scale-aware` / `--no-flip-tta`; eval.json
/// carries both protocols of the same predictions either way.
#[test]
fn eval_scores_relative_depth_with_flip_tta_by_default() {
    let Some(dev) = dev() else { return };
    let dir = scratch("defaults");
    let ckpt = fixture(&dir, dev);
    let data = dir.join("data");
    let run = |tag: &str, extra: &[&str]| -> (serde_json::Value, String) {
        let out = dir.join(tag);
        let mut args = vec![
            "--weights",
            ckpt.to_str().unwrap(),
            "--data",
            data.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(extra);
        let o = eval(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let json = std::fs::read_to_string(out.join("eval.json")).unwrap();
        (
            serde_json::from_str(&json).unwrap(),
            String::from_utf8_lossy(&o.stdout).to_string(),
        )
    };
    let (default, text) = run("default", &[]);
    let (metric, _) = run("scale-aware", &["--scale-aware"]);
    let (no_flip, no_flip_text) = run("no-flip", &["--no-flip-tta"]);
    let row = |v: &serde_json::Value| v["rows"][0].clone();
    let abs = |m: &serde_json::Value| m["abs_rel"].as_f64().unwrap();
    let (d, m) = (row(&default), row(&metric));
    assert_eq!(d["protocol"], "relative");
    assert_eq!(m["protocol"], "scale-aware");
    // The checkpoint's recipe (paper) picks the test-time pipeline.
    assert_eq!(d["pipeline"], "wavelet-visu-gated+cv2");
    assert_eq!(d["metrics"], d["relative"]);
    assert_eq!(m["metrics"], m["scale_aware"]);
    // One set of predictions, two scores: the runs agree protocol by protocol.
    assert_eq!(d["relative"], m["relative"]);
    assert_eq!(d["scale_aware"], m["scale_aware"]);
    assert!(
        (abs(&d["relative"]) - abs(&d["scale_aware"])).abs() > 1e-6,
        "median scaling changed nothing: {d}"
    );
    assert!(text.contains("relative (per-image median scaling") && text.contains("flip TTA on"));
    // A reference-recipe checkpoint gets the authors' gated NL-means.
    let cfg = TrainConfig {
        model: DinoSdConfig::tiny(),
        recipe: dino_sd::train::Recipe::Reference,
        ..TrainConfig::default()
    };
    let tr = Trainer::new(dev, cfg.clone(), DinoSd::fresh(dev, &cfg.model, 1).unwrap()).unwrap();
    let reference = dir.join("reference.safetensors");
    tr.save(&reference).unwrap();
    let out = dir.join("reference-out");
    let o = eval(&[
        "--weights",
        reference.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("eval.json")).unwrap()).unwrap();
    assert_eq!(r["rows"][0]["pipeline"], "nlm+cv2");
    assert!(no_flip_text.contains("flip TTA off"));
    assert!(
        (abs(&row(&no_flip)["relative"]) - abs(&d["relative"])).abs() > 1e-9,
        "--no-flip-tta changed nothing"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn robodrive_folders_and_bad_inputs() {
    let Some(dev) = dev() else { return };
    let dir = scratch("robodrive");
    let ckpt = fixture(&dir, dev);
    let data = dir.join("data");
    // A RoboDrive-style root: <root>/<corruption>/samples/CAM_*/<image>.
    let root = dir.join("robodrive");
    for name in ["brightness", "dark"] {
        let kind = dino_sd::data::corrupt::Kind::from_name(name).unwrap();
        for entry in std::fs::read_dir(data.join("samples")).unwrap() {
            let cam = entry.unwrap().path();
            if !cam
                .file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("CAM_")
            {
                continue;
            }
            let dst = root
                .join(name)
                .join("samples")
                .join(cam.file_name().unwrap());
            std::fs::create_dir_all(&dst).unwrap();
            for img in std::fs::read_dir(&cam).unwrap() {
                let p = img.unwrap().path();
                let c = dino_sd::data::corrupt::corrupt(
                    &dino_sd::data::io::read_rgb(&p).unwrap(),
                    kind,
                    3,
                    0,
                )
                .unwrap();
                c.save(dst.join(p.file_name().unwrap())).unwrap();
            }
        }
    }
    let o = eval(&[
        "--weights",
        ckpt.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--robodrive",
        root.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success()
            && stdout.contains("| brightness | - |")
            && stdout.contains("| dark | - |"),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let bad = eval(&[
        "--weights",
        ckpt.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--corruptions",
        "haze",
    ]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && err.contains("haze") && err.contains("jpeg_compression"),
        "{err}"
    );
    let bad = eval(&[
        "--weights",
        ckpt.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--corruptions",
        "fog",
        "--severity",
        "6",
    ]);
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains('6'));
    std::fs::remove_dir_all(&dir).unwrap();
}

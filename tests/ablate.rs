//! Table 1 in one run, small: three tiny models (attention none, self, adjacent) trained two steps
//! each on a synthetic set, six rows scored under two corruptions; the test-time rows reuse the
//! self-attention model, and the tables are written whole.

mod common;
use common::*;
use dino_sd::config::DataSource;
use dino_sd::data::synth::{write_dataset, SynthConfig};
use dino_sd::model::dinosd::DinoSdConfig;
use dino_sd::train::TrainConfig;
use std::ffi::OsString;
use std::path::{Path, PathBuf};

/// A fresh `root` holding a synthetic set of five 56x42 samples (synthesis seed `seed`) and the
/// training config file the ablation reads: the tiny model, `steps` steps, no AugMix.
fn setup(root: &Path, seed: u64, steps: u64) -> PathBuf {
    let _ = std::fs::remove_dir_all(root);
    let data = root.join("data");
    let sc = SynthConfig {
        width: 56,
        height: 42,
        ..SynthConfig::new(seed)
    };
    write_dataset(&sc, &data, 5, Default::default()).unwrap();
    let train = TrainConfig {
        data: Some(DataSource::Dir {
            path: data,
            split: "train".into(),
            size: None,
        }),
        model: DinoSdConfig::tiny(),
        steps,
        augmix: false,
        ..TrainConfig::default()
    };
    let cfg_path = root.join("train.json");
    std::fs::write(&cfg_path, serde_json::to_string(&train).unwrap()).unwrap();
    cfg_path
}

/// `dino-sd ablate --config CFG --out OUT` and `extra`.
fn ablate_args(cfg: &Path, out: &Path, extra: &[&str]) -> Vec<OsString> {
    let mut args: Vec<OsString> = vec!["ablate".into(), "--config".into(), cfg.into()];
    args.extend(["--out".into(), out.into()]);
    args.extend(extra.iter().map(Into::into));
    args
}

#[test]
fn ablation_trains_three_models_and_scores_six_rows() {
    if dev().is_none() {
        return;
    }
    let root = std::env::temp_dir().join(format!("dino-sd-ablate-{}", std::process::id()));
    let cfg = setup(&root, 6, 2);
    let out = root.join("out");
    let extra = [
        "--split",
        "val",
        "--corruptions",
        "gaussian_noise,fog",
        "--severity",
        "3",
    ];
    dino_sd(&ablate_args(&cfg, &out, &extra));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("ablation.json")).unwrap()).unwrap();
    let rows = json.as_array().unwrap();
    assert_eq!(rows.len(), 6);
    // Three trained models; rows 1 to 4 share the self-attention one.
    let models: std::collections::BTreeSet<_> =
        rows.iter().map(|r| r["model"].to_string()).collect();
    assert_eq!(models.len(), 3, "{models:?}");
    for r in &rows[2..5] {
        assert_eq!(r["model"], rows[1]["model"]);
    }
    assert_ne!(rows[0]["model"], rows[1]["model"]);
    assert_ne!(rows[5]["model"], rows[1]["model"]);
    let abs_rel = |c: &serde_json::Value| c["relative"]["abs_rel"].as_f64().unwrap();
    for r in rows {
        let conditions = r["conditions"].as_array().unwrap();
        assert_eq!(conditions.len(), 3, "clean and the two corruptions");
        assert!(conditions.iter().all(|c| c["protocol"] == "relative"));
        let a = r["metrics"]["abs_rel"].as_f64().unwrap();
        assert!(a.is_finite() && a > 0.0, "{}: AbsRel {a}", r["name"]);
        // The row's figure is the mean over the two corrupted conditions.
        let mean = (abs_rel(&conditions[1]) + abs_rel(&conditions[2])) / 2.0;
        assert!((a - mean).abs() < 1e-12);
    }
    // The denoiser changes what the self-attention model sees under Gaussian noise.
    let noisy = |i: usize| abs_rel(&rows[i]["conditions"][1]);
    assert_eq!(rows[1]["conditions"][1]["condition"], "gaussian_noise");
    assert_ne!(noisy(1), noisy(2), "denoising changed nothing under noise");
    assert_eq!(rows[2]["pipeline"], "wavelet-visu-gated+none");
    assert_eq!(rows[4]["pipeline"], "wavelet-visu-gated+cv2");

    let md = std::fs::read_to_string(out.join("ablation.md")).unwrap();
    for r in rows {
        let name = r["name"].as_str().unwrap();
        assert!(md.contains(&format!("| {name} |")), "{md}");
    }
    assert_eq!(rows[5]["paper_abs_rel"], 0.187);
    let _ = std::fs::remove_dir_all(&root);
}

/// The command: a config file in, Table 1 printed and written.
#[test]
fn ablate_command_prints_table_one() {
    let Some(_) = dev() else { return };
    let root = std::env::temp_dir().join(format!("dino-sd-ablate-cli-{}", std::process::id()));
    let cfg = setup(&root, 8, 1);
    let out = root.join("out");
    let o = dino_sd_output(&ablate_args(&cfg, &out, &["--corruptions", "snow"]));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        stdout.matches("| + ").count() + stdout.matches("| DINOv2 + DPT |").count(),
        6,
        "{stdout}"
    );
    assert!(out.join("ablation.json").is_file() && out.join("ablation.md").is_file());
    let _ = std::fs::remove_dir_all(&root);
}

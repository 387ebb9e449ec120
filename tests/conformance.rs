//! DINOv2 and Depth Anything against Hugging Face transformers: every case under
//! tests/fixtures/conform (written by tools/gen_golden.py) must match within the default tolerance,
//! and bad checkpoints or inputs must fail with errors that name the problem.

mod common;
use common::*;
use dino_sd::model::config::Dinov2Config;
use dino_sd::model::dinov2::Dinov2;
use dino_sd::weights::WeightStore;
use dino_sd::{Error, Tensor};
use std::path::{Path, PathBuf};

fn cases() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/conform");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    v.sort();
    assert!(
        v.len() >= 5,
        "expected at least 5 conformance cases in {}",
        root.display()
    );
    v
}

#[test]
fn every_case_matches_transformers() {
    if dev().is_none() {
        return;
    }
    for dir in cases() {
        assert_conforms(&dir);
    }
}

#[test]
fn conform_command_exits_zero_and_prints_one_line_per_tensor() {
    if dev().is_none() {
        return;
    }
    let dir = cases()
        .into_iter()
        .find(|d| d.ends_with("dinov2_nonsquare"))
        .expect("dinov2_nonsquare case");
    let stdout = dino_sd(&[std::ffi::OsStr::new("conform"), dir.as_os_str()]);
    assert!(
        stdout
            .lines()
            .any(|l| l.starts_with("last_hidden_state ") && l.ends_with(" ok")),
        "{stdout}"
    );
    // A tolerance no float computation can meet must fail the command.
    let strict = dino_sd_output(&[
        "conform".as_ref(),
        dir.as_os_str(),
        "--tol".as_ref(),
        "1e-12".as_ref(),
    ] as &[&std::ffi::OsStr]);
    assert!(!strict.status.success());
    assert!(String::from_utf8_lossy(&strict.stdout).contains("FAIL"));
}

/// The native-square Dinov2 case: its directory and config.json.
fn native_square() -> (PathBuf, serde_json::Value) {
    let dir = cases()
        .into_iter()
        .find(|d| d.ends_with("dinov2_native_square"))
        .unwrap();
    let cfg =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    (dir, cfg)
}

fn tiny_store(dir: &Path) -> WeightStore {
    WeightStore::open(dir).unwrap()
}

#[test]
fn missing_key_names_the_closest_present_key() {
    let Some(dev) = dev() else { return };
    let (dir, cfg_json) = native_square();
    let mut cfg = Dinov2Config::from_json(&cfg_json).unwrap();
    cfg.num_hidden_layers += 1; // asks for a block the checkpoint lacks
    let err = Dinov2::load(&tiny_store(&dir), dev, &cfg, "")
        .err()
        .expect("loading must fail");
    let msg = err.to_string();
    assert!(matches!(err, Error::MissingKey { .. }), "{msg}");
    let last = cfg.num_hidden_layers - 1;
    assert!(
        msg.contains(&format!("encoder.layer.{last}."))
            && msg.contains("closest present key")
            && msg.contains("encoder.layer."),
        "{msg}"
    );
}

#[test]
fn shape_mismatch_names_key_and_both_shapes() {
    let Some(dev) = dev() else { return };
    let (dir, cfg_json) = native_square();
    let mut cfg = Dinov2Config::from_json(&cfg_json).unwrap();
    let d = cfg.hidden_size;
    cfg.hidden_size = d * 2;
    cfg.num_attention_heads *= 2;
    let msg = Dinov2::load(&tiny_store(&dir), dev, &cfg, "")
        .err()
        .expect("must fail")
        .to_string();
    assert!(
        msg.contains("embeddings.cls_token")
            && msg.contains(&format!("[1, 1, {d}]"))
            && msg.contains(&format!("[1, 1, {}]", 2 * d)),
        "{msg}"
    );
}

#[test]
fn input_not_a_multiple_of_the_patch_names_valid_sizes() {
    let Some(dev) = dev() else { return };
    let (dir, cfg_json) = native_square();
    let cfg = Dinov2Config::from_json(&cfg_json).unwrap();
    let model = Dinov2::load(&tiny_store(&dir), dev, &cfg, "").unwrap();
    let px = Tensor::zeros(dev, &[1, 3, 50, 30]).unwrap();
    let msg = model
        .forward(&px)
        .err()
        .expect("50x30 is not a multiple of 14")
        .to_string();
    assert!(
        msg.contains("50x30") && msg.contains("42x28") && msg.contains("56x42"),
        "{msg}"
    );
}

#[test]
fn bad_files_name_themselves() {
    let dir = std::env::temp_dir().join(format!("dino-sd-badfile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("model.safetensors");
    std::fs::write(&f, b"not a safetensors file").unwrap();
    let msg = WeightStore::open(&dir).err().unwrap().to_string();
    assert!(
        msg.contains(&f.display().to_string()) && msg.contains("not a safetensors file"),
        "{msg}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

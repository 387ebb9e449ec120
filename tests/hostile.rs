//! Hostile and unlucky inputs to the `dino-sd` binary: each ends with a non-zero exit and one
//! clear error line (no backtrace, whatever `RUST_BACKTRACE` says), and nothing lands on or
//! outside what the user named: `infer --out` equal to `--dir` is refused before the images are
//! touched, a sample token that leaves `--out` is refused, a checkpoint whose metadata has 0
//! heads or whose weights hold NaN is refused naming the field or tensor, and a learning rate of
//! 3e38 or `epochs = 0` is refused by the config check.

mod common;
use common::*;
use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_dino-sd"));
    c.env("RUST_BACKTRACE", "1");
    c
}

/// Runs `cmd`, which must fail with one `error:` line naming every word of `words`; returns it.
fn fails(cmd: &mut Command, words: &[&str]) -> String {
    let out = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "must fail; stderr:\n{err}");
    assert_eq!(
        out.status.code(),
        Some(1),
        "an error exits 1, not a panic: {err}"
    );
    let line = err
        .lines()
        .find(|l| l.starts_with("error: ") && !l.contains("XDG_RUNTIME_DIR"))
        .unwrap_or_else(|| panic!("no error line in:\n{err}"))
        .to_string();
    assert!(
        !err.contains("Stack backtrace"),
        "no backtrace for a user error:\n{err}"
    );
    for w in words {
        assert!(line.contains(w), "the error names {w:?}: {line}");
    }
    line
}

fn views_dir(root: &Path) -> PathBuf {
    let dir = root.join("views");
    std::fs::create_dir_all(&dir).unwrap();
    for cam in dino_sd::data::sample::Camera::RING {
        let img = image::RgbImage::from_pixel(56, 28, image::Rgb([90, 120, 150]));
        img.save(dir.join(format!("{}_color.png", cam.name())))
            .unwrap();
    }
    dir
}

fn tiny_checkpoint(root: &Path) -> PathBuf {
    let dev = dev().expect("a GPU adapter (tools/setup.sh installs lavapipe)");
    let mut sc = dino_sd::data::synth::SynthConfig::new(3);
    (sc.width, sc.height) = (56, 28);
    let ckpt = root.join("model.safetensors");
    train_tiny_checkpoint(dev, &sc, &ckpt);
    ckpt
}

#[test]
fn infer_refuses_to_write_into_its_input_folder() {
    let root = scratch_dir("hostile", "overlap");
    let dir = views_dir(&root);
    let ckpt = tiny_checkpoint(&root);
    let before: Vec<Vec<u8>> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| std::fs::read(e.unwrap().path()).unwrap())
        .collect();
    fails(
        bin()
            .arg("infer")
            .arg("--weights")
            .arg(&ckpt)
            .arg("--dir")
            .arg(&dir)
            .arg("--out")
            .arg(&dir),
        &["--out", "overlaps the input"],
    );
    // --out inside --dir is refused as well.
    fails(
        bin()
            .arg("infer")
            .arg("--weights")
            .arg(&ckpt)
            .arg("--dir")
            .arg(&dir)
            .arg("--out")
            .arg(dir.join("sub")),
        &["overlaps the input"],
    );
    let after: Vec<Vec<u8>> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| std::fs::read(e.unwrap().path()).unwrap())
        .collect();
    assert_eq!(before, after, "the input images are untouched");
}

/// A checkpoint's metadata rewritten by `edit`, its tensors by `tensor_edit`.
fn rewritten(
    src: &Path,
    dst: &Path,
    edit: impl Fn(&mut serde_json::Value),
    tensor_edit: impl Fn(&str, &mut Vec<f32>),
) {
    let bytes = std::fs::read(src).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta: serde_json::Value =
        serde_json::from_str(&header.metadata().as_ref().unwrap()["dino_sd"]).unwrap();
    edit(&mut meta);
    let data: Vec<(String, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| {
            let mut f: Vec<f32> = bytemuck::pod_collect_to_vec(v.data());
            tensor_edit(&n, &mut f);
            (n, v.shape().to_vec(), bytemuck::cast_slice(&f).to_vec())
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView)> = data
        .iter()
        .map(|(n, s, b)| {
            let v = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b);
            (n.clone(), v.unwrap())
        })
        .collect();
    let m = [("dino_sd".to_string(), meta.to_string())]
        .into_iter()
        .collect();
    std::fs::write(dst, safetensors::serialize(views, Some(m)).unwrap()).unwrap();
}

#[test]
fn bad_checkpoints_are_refused_naming_the_field_or_the_tensor() {
    let root = scratch_dir("hostile", "checkpoints");
    let dir = views_dir(&root);
    let ckpt = tiny_checkpoint(&root);
    let infer = |w: &Path, out: &str| {
        let mut c = bin();
        c.arg("infer")
            .arg("--weights")
            .arg(w)
            .arg("--dir")
            .arg(&dir)
            .arg("--out")
            .arg(root.join(out));
        c
    };
    let zero_heads = root.join("heads0.safetensors");
    rewritten(
        &ckpt,
        &zero_heads,
        |m| m["model"]["heads"] = 0.into(),
        |_, _| {},
    );
    fails(
        &mut infer(&zero_heads, "o1"),
        &["heads0.safetensors", "heads"],
    );
    let nan = root.join("nan.safetensors");
    rewritten(
        &ckpt,
        &nan,
        |_| {},
        |n, v| {
            if n == "head.conv3.weight" {
                v[0] = f32::NAN;
            }
        },
    );
    fails(
        &mut infer(&nan, "o2"),
        &["nan.safetensors", "head.conv3.weight", "non-finite"],
    );
    let partial = root.join("partial.safetensors");
    rewritten(
        &ckpt,
        &partial,
        |m| {
            m["model"].as_object_mut().unwrap().remove("attention");
        },
        |_, _| {},
    );
    fails(
        &mut infer(&partial, "o3"),
        &["partial.safetensors", "attention"],
    );
    assert!(!root.join("o1").exists() && !root.join("o2").exists());
}

#[test]
fn config_numbers_out_of_range_are_refused_by_key() {
    let root = scratch_dir("hostile", "config");
    for (body, words) in [
        ("lr_decoder = 3e38\n", &["lr_decoder", "3"][..]),
        ("epochs = 0\n", &["epochs"][..]),
        ("lr_encoder = -1.0\n", &["lr_encoder"][..]),
    ] {
        let cfg = root.join("train.toml");
        std::fs::write(
            &cfg,
            format!(
                "steps = 2\nout = \"{}\"\n{body}",
                root.join("run").display()
            ),
        )
        .unwrap();
        fails(bin().arg("train").arg("--config").arg(&cfg), words);
        assert!(!root.join("run").join("model.safetensors").exists());
    }
}

#[test]
fn long_errors_are_one_cut_line() {
    let root = scratch_dir("hostile", "long");
    let cfg = root.join("deep.toml");
    // A deeply nested TOML: the parser's message may echo it; the line stays short.
    let deep = format!("x = {}1{}\n", "[".repeat(20000), "]".repeat(20000));
    std::fs::write(&cfg, deep).unwrap();
    let line = fails(bin().arg("train").arg("--config").arg(&cfg), &["deep.toml"]);
    assert!(line.len() < 2200, "{} characters", line.len());
}

/// Links planted in an output folder are never written through: the lock file and the training
/// log refuse to open a link, and the target keeps its bytes.
#[test]
fn planted_links_in_the_output_folder_are_not_followed() {
    let root = scratch_dir("hostile", "links");
    let dir = views_dir(&root);
    let ckpt = tiny_checkpoint(&root);
    let target = root.join("precious.txt");
    std::fs::write(&target, b"keep me").unwrap();
    let out = root.join("out");
    std::fs::create_dir_all(&out).unwrap();
    std::os::unix::fs::symlink(&target, out.join(".dino-sd.lock")).unwrap();
    fails(
        bin()
            .arg("infer")
            .arg("--weights")
            .arg(&ckpt)
            .arg("--dir")
            .arg(&dir)
            .arg("--out")
            .arg(&out),
        &[".dino-sd.lock"],
    );
    assert_eq!(std::fs::read(&target).unwrap(), b"keep me");

    let data = small_dataset(&root);
    let run = root.join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::os::unix::fs::symlink(&target, run.join("metrics.jsonl")).unwrap();
    let cfg = root.join("train.toml");
    std::fs::write(
        &cfg,
        format!(
            "steps = 1\nout = \"{}\"\n[data]\nkind = \"dir\"\npath = \"{}\"\n[model]\nencoder = \"custom\"\nhidden_size = 32\nlayers = 4\nheads = 2\nimage_size = 56\nneck = [8, 16, 32, 32]\nfeatures = 16\nhead_hidden = 8\n",
            run.display(),
            data.display()
        ),
    )
    .unwrap();
    fails(
        bin().arg("train").arg("--config").arg(&cfg),
        &["metrics.jsonl"],
    );
    assert_eq!(std::fs::read(&target).unwrap(), b"keep me");
}

/// Sizes are bounded before anything is allocated: a synthetic or demo size past 8192 on a side,
/// a corruption of an image past it (fog squares the longer side), a config that is a device, a
/// safetensors header past 16 MiB; each an error, never an abort.
#[test]
fn declared_sizes_are_refused_before_allocating() {
    let root = scratch_dir("hostile", "sizes");
    fails(
        bin()
            .args([
                "synth",
                "--samples",
                "1",
                "--seed",
                "1",
                "--size",
                "100000x100000",
                "--out",
            ])
            .arg(root.join("synth")),
        &["100000x100000", "8192"],
    );
    fails(
        bin()
            .args(["demo", "--steps", "1", "--size", "140000x140000", "--out"])
            .arg(root.join("demo")),
        &["140000x140000"],
    );
    let wide = root.join("wide.png");
    image::RgbImage::from_pixel(10000, 8, image::Rgb([1, 2, 3]))
        .save(&wide)
        .unwrap();
    fails(
        bin()
            .args(["corrupt", "--kind", "fog", "--severity", "3"])
            .arg(&wide)
            .arg(root.join("fog.png")),
        &["wide.png", "8192"],
    );
    let cfg = root.join("zero.toml");
    std::os::unix::fs::symlink("/dev/zero", &cfg).unwrap();
    fails(
        bin().arg("train").arg("--config").arg(&cfg),
        &["zero.toml", "regular file"],
    );
    // A header declaring 17 MiB, all present.
    let n: u64 = 17 << 20;
    let mut big = n.to_le_bytes().to_vec();
    big.push(b'{');
    big.resize(8 + n as usize - 1, b' ');
    big.push(b'}');
    let st = root.join("big.safetensors");
    std::fs::write(&st, big).unwrap();
    let e = dino_sd::weights::WeightStore::open(&st)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("big.safetensors") && e.contains(&(16u64 << 20).to_string()),
        "{e}"
    );
}

/// A JSON config's wrong type names its key, and a key given twice is refused (as TOML does).
#[test]
fn json_configs_name_the_key_and_refuse_duplicates() {
    let root = scratch_dir("hostile", "json");
    let cfg = root.join("train.json");
    std::fs::write(&cfg, r#"{"steps": 2, "model": {"features": "sixteen"}}"#).unwrap();
    fails(
        bin().arg("train").arg("--config").arg(&cfg),
        &["train.json", "model.features"],
    );
    std::fs::write(&cfg, r#"{"steps": 2, "steps": 3}"#).unwrap();
    fails(
        bin().arg("train").arg("--config").arg(&cfg),
        &["train.json", "steps", "twice"],
    );
    let toml = root.join("train.toml");
    std::fs::write(&toml, "steps = 2\n[model]\nfeatures = \"sixteen\"\n").unwrap();
    fails(
        bin().arg("train").arg("--config").arg(&toml),
        &["train.toml", "model.features"],
    );
}

//! Killed processes and shared output folders, with real processes: `dino-sd train` on the tiny
//! model is killed with SIGKILL at many points (some at chosen times, some the moment a checkpoint
//! write is seen in progress), resumed from its checkpoint each time, and must end with the weights
//! of an uninterrupted run; a checkpoint on disk is always whole, and the partial files of killed
//! writes are cleared by the next run. `eval` and `infer` killed mid-run leave only whole files.
//! A second process given a folder in use stops with an error that names the first.

mod common;
use common::*;
use dino_sd::config::DataSource;
use dino_sd::model::dinosd::DinoSdConfig;
use dino_sd::train::TrainConfig;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const STEPS: u64 = 30;

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_dino-sd"));
    c.stdout(Stdio::null()).stderr(Stdio::piped());
    c
}

fn tmp(name: &str) -> PathBuf {
    scratch_dir("crash", name)
}

fn dataset(root: &Path) -> PathBuf {
    small_dataset(root)
}

/// A training config of the tiny model writing to `out`, checkpointing after every step.
fn config(root: &Path, data: &Path, out: &Path) -> PathBuf {
    let cfg = TrainConfig {
        data: Some(DataSource::Dir {
            path: data.to_path_buf(),
            split: "train".into(),
            size: None,
        }),
        model: DinoSdConfig::tiny(),
        steps: STEPS,
        checkpoint_every: 1,
        out: out.to_path_buf(),
        seed: 11,
        ..TrainConfig::default()
    };
    let path = root.join(format!(
        "{}.json",
        out.file_name().unwrap().to_string_lossy()
    ));
    std::fs::write(&path, serde_json::to_string(&cfg).unwrap()).unwrap();
    path
}

/// Starts training: from the config, or from the checkpoint in `out` where there is one.
fn start_train(cfg: &Path, out: &Path) -> Child {
    let ckpt = out.join("checkpoint.safetensors");
    let mut c = bin();
    match ckpt.exists() {
        true => c.arg("train").arg("--resume").arg(&ckpt),
        false => c.arg("train").arg("--config").arg(cfg),
    };
    c.spawn().unwrap()
}

fn finish(child: Child, what: &str) {
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{what} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The partial files (`.NAME.partial-PID`) in `dir` and its subfolders.
fn partials(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            found.extend(partials(&p));
        } else if e.file_name().to_string_lossy().contains(".partial-") {
            found.push(p);
        }
    }
    found
}

/// The tensors of a safetensors file by name (the file must parse whole).
fn tensors(path: &Path) -> Vec<(String, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .unwrap_or_else(|e| panic!("{}: not a whole safetensors file: {e}", path.display()));
    let mut v: Vec<(String, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(k, t)| (k, t.data().to_vec()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// Waits until `cond` holds (polling every 100 us) or the child exits; true if `cond` held.
fn wait_for(child: &mut Child, limit: Duration, cond: impl Fn() -> bool) -> bool {
    let t = Instant::now();
    while t.elapsed() < limit {
        if cond() {
            return true;
        }
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        std::thread::sleep(Duration::from_micros(100));
    }
    false
}

#[test]
fn killed_training_resumes_to_the_weights_of_an_uninterrupted_run() {
    let Some(_) = dev() else { return };
    let root = tmp("train");
    let data = dataset(&root);

    let clean_out = root.join("clean");
    let t = Instant::now();
    finish(
        start_train(&config(&root, &data, &clean_out), &clean_out),
        "the uninterrupted run",
    );
    let whole = t.elapsed();
    let want = tensors(&clean_out.join("model.safetensors"));

    let out = root.join("killed");
    let cfg = config(&root, &data, &out);
    let ckpt = out.join("checkpoint.safetensors");
    let (mut timed, mut in_write, mut left_partial) = (0, 0, 0);
    // Kills at chosen fractions of an uninterrupted run's time (start-up included), alternating
    // with kills the moment a checkpoint write is seen under way; at most 24, then a last run to
    // the end.
    let fractions = [0.12, 0.3, 0.2, 0.4, 0.15, 0.35, 0.25, 0.45];
    for k in 0..24 {
        let mut child = start_train(&cfg, &out);
        let pid = child.id();
        let partial = out.join(format!(".checkpoint.safetensors.partial-{pid}"));
        let killed = if k % 2 == 0 {
            let at = whole.mul_f64(fractions[(k / 2) % fractions.len()]);
            std::thread::sleep(at);
            child.try_wait().unwrap().is_none() && {
                timed += 1;
                true
            }
        } else {
            wait_for(&mut child, whole * 2, || partial.exists()) && {
                in_write += 1;
                true
            }
        };
        if !killed {
            finish(child, "a run that was not killed");
            break;
        }
        child.kill().unwrap(); // SIGKILL
        let _ = child.wait();
        if partial.exists() {
            left_partial += 1;
        }
        if ckpt.exists() {
            tensors(&ckpt); // whole, never a partial write
        }
    }
    if !out.join("model.safetensors").exists() {
        finish(start_train(&cfg, &out), "the last resumed run");
    }
    println!(
        "{} kills ({timed} at chosen times, {in_write} during checkpoint writes, {left_partial} of \
         them leaving a partial file); uninterrupted run {:.1} s",
        timed + in_write,
        whole.as_secs_f64()
    );
    assert!(
        timed + in_write >= 6,
        "only {} kills landed",
        timed + in_write
    );
    assert!(
        left_partial >= 1,
        "no kill landed inside a checkpoint write ({in_write} tried)"
    );
    let got = tensors(&out.join("model.safetensors"));
    assert_eq!(got.len(), want.len());
    for ((name, a), (_, b)) in got.iter().zip(&want) {
        assert!(a == b, "{name} differs from the uninterrupted run's");
    }
    assert!(
        partials(&out).is_empty(),
        "partial files left: {:?}",
        partials(&out)
    );
    let _ = std::fs::remove_dir_all(&root);
}

/// `eval` and `infer --data` killed while they run: every file they leave is whole (JSON parses,
/// PNG and npy decode), and a later run into the same folder clears the partial files.
#[test]
fn killed_eval_and_infer_leave_only_whole_files() {
    let Some(_) = dev() else { return };
    let root = tmp("outputs");
    let data = dataset(&root);
    let train_out = root.join("model");
    let mut cfg = TrainConfig {
        data: Some(DataSource::Dir {
            path: data.clone(),
            split: "train".into(),
            size: None,
        }),
        model: DinoSdConfig::tiny(),
        steps: 1,
        out: train_out.clone(),
        ..TrainConfig::default()
    };
    cfg.augmix = false;
    let cfg_path = root.join("train.json");
    std::fs::write(&cfg_path, serde_json::to_string(&cfg).unwrap()).unwrap();
    finish(
        bin()
            .args(["train", "--config"])
            .arg(&cfg_path)
            .spawn()
            .unwrap(),
        "training",
    );
    let weights = train_out.join("model.safetensors");

    let eval = |out: &Path| {
        let mut c = bin();
        c.arg("eval")
            .arg("--weights")
            .arg(&weights)
            .arg("--data")
            .arg(&data)
            .args(["--split", "val", "--corruptions", "all", "--severity", "3"])
            .arg("--out")
            .arg(out);
        c
    };
    let infer = |out: &Path| {
        let mut c = bin();
        c.arg("infer")
            .arg("--weights")
            .arg(&weights)
            .arg("--data")
            .arg(&data)
            .args(["--split", "train"])
            .arg("--out")
            .arg(out);
        c
    };
    for (name, command) in [
        ("eval", &eval as &dyn Fn(&Path) -> Command),
        ("infer", &infer),
    ] {
        let out = root.join(name);
        let t = Instant::now();
        finish(command(&out).spawn().unwrap(), name);
        let whole = t.elapsed();
        let _ = std::fs::remove_dir_all(&out);
        for f in [0.3, 0.6, 0.8, 0.9] {
            let mut child = command(&out).spawn().unwrap();
            std::thread::sleep(whole.mul_f64(f));
            let _ = child.kill();
            let _ = child.wait();
            check_whole(&out);
        }
        finish(command(&out).spawn().unwrap(), name);
        check_whole(&out);
        assert!(partials(&out).is_empty(), "{name}: {:?}", partials(&out));
    }
    let _ = std::fs::remove_dir_all(&root);
}

/// Every visible file under `dir` decodes whole by its kind.
fn check_whole(dir: &Path) {
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().to_string();
        if p.is_dir() {
            check_whole(&p);
            continue;
        }
        if name.starts_with('.') {
            continue;
        }
        match p.extension().and_then(|x| x.to_str()) {
            Some("json") => {
                let text = std::fs::read_to_string(&p).unwrap();
                serde_json::from_str::<serde_json::Value>(&text)
                    .unwrap_or_else(|e| panic!("{}: not whole JSON: {e}", p.display()));
            }
            Some("png") => {
                image::open(&p).unwrap_or_else(|e| panic!("{}: not a whole PNG: {e}", p.display()));
            }
            Some("npy") => {
                dino_sd::data::io::read_npy(&p)
                    .unwrap_or_else(|e| panic!("{}: not a whole npy: {e}", p.display()));
            }
            _ => {}
        }
    }
}

/// Two processes, one output folder: the second stops at once with an error that names the first,
/// and the first finishes as if alone.
#[test]
fn a_second_process_on_a_folder_in_use_stops_with_an_error() {
    let Some(_) = dev() else { return };
    let root = tmp("shared");
    let data = dataset(&root);
    let out = root.join("run");
    let cfg = config(&root, &data, &out);
    let mut first = start_train(&cfg, &out);
    let lock = out.join(".dino-sd.lock");
    let pid = first.id().to_string();
    assert!(
        wait_for(&mut first, Duration::from_secs(60), || {
            std::fs::read_to_string(&lock).is_ok_and(|s| s.contains(&pid))
        }),
        "the first run never took its folder"
    );
    let second = bin()
        .args(["train", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success(), "the second run was let in");
    assert!(
        err.contains("in use by dino-sd train") && err.contains(&pid),
        "{err}"
    );
    finish(first, "the first run");
    assert!(out.join("model.safetensors").is_file());
    let lines = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
    assert_eq!(lines.lines().count() as u64, STEPS, "{lines}");
    let _ = std::fs::remove_dir_all(&root);
}

/// Lines in the metrics log so far (steps taken).
fn logged_steps(out: &Path) -> usize {
    std::fs::read_to_string(out.join("metrics.jsonl"))
        .map(|s| s.lines().count())
        .unwrap_or(0)
}

/// SIGINT and SIGTERM during `train` (with no periodic checkpoint): the run saves a whole
/// checkpoint after its current step, prints the exact resume command, exits 130 / 143, and the
/// resumed run finishes.
#[test]
fn train_saves_and_says_how_to_resume_on_sigint_and_sigterm() {
    let Some(_) = dev() else { return };
    for (signal, code) in [("INT", 130), ("TERM", 143)] {
        let root = tmp(&format!("signal-{signal}"));
        let data = dataset(&root);
        let out = root.join("run");
        let cfg = TrainConfig {
            data: Some(DataSource::Dir {
                path: data.clone(),
                split: "train".into(),
                size: None,
            }),
            model: DinoSdConfig::tiny(),
            steps: 60,
            checkpoint_every: 100_000,
            out: out.clone(),
            seed: 11,
            ..TrainConfig::default()
        };
        let cfg_path = root.join("train.json");
        std::fs::write(&cfg_path, serde_json::to_string(&cfg).unwrap()).unwrap();
        let child = bin()
            .arg("train")
            .arg("--config")
            .arg(&cfg_path)
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        while logged_steps(&out) < 2 {
            assert!(t0.elapsed() < Duration::from_secs(300), "no step in 300 s");
            std::thread::sleep(Duration::from_millis(50));
        }
        let kill = Command::new("kill")
            .arg(format!("-{signal}"))
            .arg(child.id().to_string())
            .status()
            .unwrap();
        assert!(kill.success());
        let done = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&done.stderr).to_string();
        assert_eq!(done.status.code(), Some(code), "SIG{signal}: {err}");
        // Off a terminal the progress is plain lines: a start line, no control characters.
        assert!(err.contains("train: started (0/60 done)"), "{err}");
        assert!(!err.contains(['\r', '\x1b']), "control characters: {err:?}");
        let ckpt = out.join("checkpoint.safetensors");
        assert!(
            err.contains(&format!(
                "resume with: dino-sd train --resume {}",
                ckpt.display()
            )),
            "{err}"
        );
        assert!(ckpt.exists() && partials(&out).is_empty());
        let steps = logged_steps(&out);
        assert!(steps < 60, "stopped early, at {steps}");
        // Resume to a short end: the run continues from the saved step.
        let resumed = bin()
            .args(["train", "--resume"])
            .arg(&ckpt)
            .output()
            .unwrap();
        // (The config asks for 60 steps; the resumed run is interrupted by nobody and finishes.)
        assert!(
            resumed.status.success(),
            "{}",
            String::from_utf8_lossy(&resumed.stderr)
        );
        assert_eq!(logged_steps(&out), 60);
        assert!(out.join("model.safetensors").exists());
    }
}

//! Data-parallel training over MPI, with real `mpirun` jobs of the dino-sd binary on lavapipe
//! (`cargo test --release --features mpi --test mpi`; `.ci/run` installs Open MPI): the exchanges
//! against one device (`selfcheck --ranks`), 2 ranks x 1 sample against 1 rank accumulating 2
//! samples, a 2-rank run resumed on 1 rank, and a rank that dies or hangs stopping the job.
//! Without the feature, the binary refuses to start as one of several ranks.

mod common;

#[cfg(not(feature = "mpi"))]
#[test]
fn a_build_without_mpi_refuses_to_run_as_one_of_several_ranks() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dino-sd"))
        .args(["train", "--config", "unused.toml"])
        .env("OMPI_COMM_WORLD_RANK", "0")
        .env("OMPI_COMM_WORLD_SIZE", "2")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("one of 2 ranks") && err.contains("--features mpi"),
        "{err}"
    );
}

#[cfg(feature = "mpi")]
mod with_mpi {
    use super::common::*;
    use dino_sd::config::DataSource;
    use dino_sd::model::dinosd::DinoSdConfig;
    use dino_sd::train::TrainConfig;
    use std::path::{Path, PathBuf};
    use std::process::{Child, Command, Output, Stdio};
    use std::sync::Mutex;
    use std::time::{Duration, Instant};

    /// One mpirun job at a time: the machine has two cores.
    static JOBS: Mutex<()> = Mutex::new(());

    fn mpirun(np: usize) -> Command {
        let mut c = Command::new("mpirun");
        c.args([
            "--allow-run-as-root",
            "--oversubscribe",
            "--bind-to",
            "none",
        ])
        .args(["-np", &np.to_string()])
        .arg(env!("CARGO_BIN_EXE_dino-sd"));
        c
    }

    fn single() -> Command {
        Command::new(env!("CARGO_BIN_EXE_dino-sd"))
    }

    fn run(mut c: Command, what: &str) -> Output {
        let out = c.output().unwrap();
        assert!(
            out.status.success(),
            "{what} failed: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        out
    }

    fn tmp(name: &str) -> PathBuf {
        scratch_dir("mpi", name)
    }

    fn dataset(root: &Path) -> PathBuf {
        small_dataset(root)
    }

    /// The tiny model, 1 sample per micro-batch, 2 micro-batches per step, AugMix on.
    fn config(root: &Path, data: &Path, name: &str, edit: impl Fn(&mut TrainConfig)) -> PathBuf {
        let mut cfg = TrainConfig {
            data: Some(DataSource::Dir {
                path: data.to_path_buf(),
                split: "train".into(),
                size: None,
            }),
            model: DinoSdConfig::tiny(),
            steps: 5,
            samples_per_step: 1,
            grad_accum: 2,
            out: root.join(name),
            seed: 11,
            ..TrainConfig::default()
        };
        cfg.augmix = true;
        edit(&mut cfg);
        let path = root.join(format!("{name}.json"));
        std::fs::write(&path, serde_json::to_string(&cfg).unwrap()).unwrap();
        path
    }

    fn tensors(path: &Path) -> Vec<(String, Vec<f32>)> {
        let bytes = std::fs::read(path).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let mut names: Vec<String> = st.names().into_iter().map(|n| n.to_string()).collect();
        names.sort();
        names
            .into_iter()
            .filter(|n| st.tensor(n).unwrap().dtype() == safetensors::Dtype::F32)
            .map(|n| {
                let v = bytemuck::pod_collect_to_vec(st.tensor(&n).unwrap().data());
                (n, v)
            })
            .collect()
    }

    /// The largest difference between two checkpoints' f32 tensors, which must have the same
    /// names and sizes.
    fn max_diff(a: &Path, b: &Path) -> f32 {
        let (ta, tb) = (tensors(a), tensors(b));
        assert_eq!(ta.len(), tb.len(), "{} and {}", a.display(), b.display());
        assert!(ta.len() > 100, "only {} tensors", ta.len());
        let mut worst = 0f32;
        for ((na, va), (nb, vb)) in ta.iter().zip(&tb) {
            assert_eq!((na, va.len()), (nb, vb.len()));
            for (x, y) in va.iter().zip(vb) {
                worst = worst.max((x - y).abs());
            }
        }
        worst
    }

    fn losses(out: &Path) -> Vec<f64> {
        std::fs::read_to_string(out.join("metrics.jsonl"))
            .unwrap()
            .lines()
            .map(|l| {
                serde_json::from_str::<serde_json::Value>(l).unwrap()["loss"]
                    .as_f64()
                    .unwrap()
            })
            .collect()
    }

    #[test]
    fn selfcheck_ranks_matches_one_device() {
        let Some(_) = dev() else { return };
        let _job = JOBS.lock().unwrap_or_else(|e| e.into_inner());
        for np in [2, 3] {
            let mut c = mpirun(np);
            c.args(["selfcheck", "--ranks"]);
            let out = run(c, "selfcheck --ranks");
            let text = String::from_utf8_lossy(&out.stdout);
            for r in 0..np {
                assert!(
                    text.contains(&format!("rank {r}: SyncBN input gradient ({np} x 2 views)")),
                    "{text}"
                );
            }
            assert_eq!(text.matches(" ok\n").count(), 7 * np, "{text}");
        }
    }

    /// 2 ranks x 1 sample per step against 1 rank accumulating 2 samples per step: the same
    /// samples, the same augmentations, and the same weights after 5 steps; rank 0 alone logs.
    #[test]
    fn two_ranks_train_the_weights_of_one_rank_accumulating() {
        let Some(_) = dev() else { return };
        let _job = JOBS.lock().unwrap_or_else(|e| e.into_inner());
        let root = tmp("equal");
        let data = dataset(&root);
        let one = config(&root, &data, "one", |_| {});
        let two = config(&root, &data, "two", |_| {});
        let mut c = single();
        c.args(["train", "--config"]).arg(&one);
        run(c, "1-rank training");
        let mut c = mpirun(2);
        c.args(["train", "--check-every", "1", "--config"])
            .arg(&two);
        let out = run(c, "2-rank training");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("over 2 ranks"), "{text}");
        assert_eq!(
            text.matches("training 5 steps").count(),
            1,
            "rank 0 alone prints: {text}"
        );
        let d = max_diff(
            &root.join("one/model.safetensors"),
            &root.join("two/model.safetensors"),
        );
        eprintln!("2 ranks vs 1 rank accumulating: max |weight difference| {d:e}");
        assert!(d <= 1e-5, "max |weight difference| {d}");
        let (l1, l2) = (losses(&root.join("one")), losses(&root.join("two")));
        assert_eq!(l2.len(), 5, "one log line per step, from rank 0 alone");
        for (a, b) in l1.iter().zip(&l2) {
            assert!((a - b).abs() <= 1e-5 * a.abs(), "losses {l1:?} vs {l2:?}");
        }

        // Evaluation sharded over 2 ranks scores what one process scores.
        let eval = |mut c: Command, out: &str| {
            c.args(["eval", "--weights"])
                .arg(root.join("one/model.safetensors"))
                .arg("--data")
                .arg(&data)
                .args([
                    "--split",
                    "train",
                    "--corruptions",
                    "fog,gaussian_noise",
                    "--severity",
                    "3",
                ])
                .arg("--out")
                .arg(root.join(out));
            run(c, out);
            let text = std::fs::read_to_string(root.join(out).join("eval.json")).unwrap();
            serde_json::from_str::<serde_json::Value>(&text).unwrap()
        };
        let (e1, e2) = (eval(single(), "eval-one"), eval(mpirun(2), "eval-two"));
        let rows = |e: &serde_json::Value| e["rows"].as_array().unwrap().clone();
        assert_eq!(rows(&e1).len(), 3);
        for (a, b) in rows(&e1).iter().zip(&rows(&e2)) {
            assert_eq!(a["images"], b["images"], "{a} vs {b}");
            for m in ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"] {
                let (x, y) = (
                    a["metrics"][m].as_f64().unwrap(),
                    b["metrics"][m].as_f64().unwrap(),
                );
                assert!((x - y).abs() <= 1e-9 * x.abs().max(1.0), "{m}: {x} vs {y}");
            }
        }
        let _ = std::fs::remove_dir_all(&root);
    }

    /// BatchNorm trained on 2 ranks normalises with both ranks' statistics (SyncBN), so its
    /// running statistics stay equal on both: the weight check, every step, compares them too.
    #[test]
    fn batch_norm_statistics_stay_equal_across_ranks() {
        let Some(_) = dev() else { return };
        let _job = JOBS.lock().unwrap_or_else(|e| e.into_inner());
        let root = tmp("syncbn");
        let data = dataset(&root);
        let cfg = config(&root, &data, "bn", |c| {
            c.model.batch_norm = true;
            c.steps = 3;
            c.augmix = false;
        });
        let mut c = mpirun(2);
        c.args(["train", "--check-every", "1", "--config"])
            .arg(&cfg);
        run(c, "2-rank training with BatchNorm");
        let names: Vec<String> = tensors(&root.join("bn/model.safetensors"))
            .into_iter()
            .map(|(n, _)| n)
            .filter(|n| n.ends_with("running_var"))
            .collect();
        assert!(names.len() >= 8, "BatchNorm layers saved: {names:?}");
        let _ = std::fs::remove_dir_all(&root);
    }

    /// A 2-rank run checkpointed at step 3 and resumed on 1 rank ends where the 2-rank run did.
    #[test]
    fn a_two_rank_run_resumes_on_one_rank() {
        let Some(_) = dev() else { return };
        let _job = JOBS.lock().unwrap_or_else(|e| e.into_inner());
        let root = tmp("resume");
        let data = dataset(&root);
        let two = config(&root, &data, "two", |c| c.checkpoint_every = 3);
        let mut c = mpirun(2);
        c.args(["train", "--config"]).arg(&two);
        run(c, "2-rank training");
        let out = root.join("two");
        std::fs::rename(
            out.join("model.safetensors"),
            root.join("two-ranks.safetensors"),
        )
        .unwrap();
        let mut c = single();
        c.args(["train", "--resume"])
            .arg(out.join("checkpoint.safetensors"));
        let text = run(c, "1-rank resume");
        assert!(
            String::from_utf8_lossy(&text.stdout).contains("from step 3"),
            "{}",
            String::from_utf8_lossy(&text.stdout)
        );
        let d = max_diff(
            &out.join("model.safetensors"),
            &root.join("two-ranks.safetensors"),
        );
        eprintln!("2-rank run resumed on 1 rank: max |weight difference| {d:e}");
        assert!(d <= 1e-5, "max |weight difference| {d}");
        let _ = std::fs::remove_dir_all(&root);
    }

    /// The rank processes of a running mpirun, by rank (read from their environment).
    fn ranks_of(mpirun: &Child, np: usize) -> Vec<u32> {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let mut found = vec![0u32; np];
            let tasks = format!("/proc/{}/task", mpirun.id());
            for task in std::fs::read_dir(&tasks).into_iter().flatten().flatten() {
                let kids =
                    std::fs::read_to_string(task.path().join("children")).unwrap_or_default();
                for pid in kids
                    .split_whitespace()
                    .filter_map(|p| p.parse::<u32>().ok())
                {
                    let env = std::fs::read(format!("/proc/{pid}/environ")).unwrap_or_default();
                    for var in env.split(|&b| b == 0) {
                        if let Some(r) = var.strip_prefix(b"OMPI_COMM_WORLD_RANK=") {
                            let r: usize = String::from_utf8_lossy(r).parse().unwrap();
                            found[r] = pid;
                        }
                    }
                }
            }
            if found.iter().all(|&p| p != 0) {
                return found;
            }
            assert!(Instant::now() < deadline, "no rank processes under mpirun");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Starts a long 2-rank run, waits for its first logged step, does `fault` to rank 1 and
    /// returns how long the job took to stop after it, with its stderr.
    fn fault_rank_one(name: &str, signal: &str, timeout_s: u32) -> (Duration, String) {
        let root = tmp(name);
        let data = dataset(&root);
        let cfg = config(&root, &data, "run", |c| {
            c.steps = 100_000;
            c.augmix = false;
        });
        let mut c = mpirun(2);
        c.args([
            "train",
            "--collective-timeout",
            &timeout_s.to_string(),
            "--config",
        ])
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
        let mut job = c.spawn().unwrap();
        let pids = ranks_of(&job, 2);
        let log = root.join("run/metrics.jsonl");
        let deadline = Instant::now() + Duration::from_secs(120);
        while std::fs::read_to_string(&log).map_or(true, |t| t.lines().count() < 2) {
            assert!(Instant::now() < deadline, "no step logged");
            std::thread::sleep(Duration::from_millis(50));
        }
        let sent = Instant::now();
        let kill = Command::new("kill")
            .args([signal, &pids[1].to_string()])
            .status()
            .unwrap();
        assert!(kill.success());
        let limit = Duration::from_secs(timeout_s as u64 + 60);
        let status = loop {
            if let Some(s) = job.try_wait().unwrap() {
                break s;
            }
            if sent.elapsed() > limit {
                let _ = job.kill();
                let _ = Command::new("kill")
                    .args(["-KILL", &pids[0].to_string(), &pids[1].to_string()])
                    .status();
                panic!("the job still runs {limit:?} after {signal} to rank 1");
            }
            std::thread::sleep(Duration::from_millis(100));
        };
        let took = sent.elapsed();
        let mut err = String::new();
        std::io::Read::read_to_string(job.stderr.as_mut().unwrap(), &mut err).unwrap();
        assert!(
            !status.success(),
            "the job ended with {status} after {signal}"
        );
        for pid in pids {
            let gone = Instant::now() + Duration::from_secs(10);
            while Path::new(&format!("/proc/{pid}/stat")).exists()
                && !std::fs::read_to_string(format!("/proc/{pid}/stat"))
                    .unwrap_or_default()
                    .contains(") Z")
            {
                assert!(Instant::now() < gone, "rank process {pid} outlived the job");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        let _ = std::fs::remove_dir_all(&root);
        (took, err)
    }

    #[test]
    fn a_dead_rank_stops_the_job() {
        let Some(_) = dev() else { return };
        let _job = JOBS.lock().unwrap_or_else(|e| e.into_inner());
        let (took, err) = fault_rank_one("dead", "-KILL", 30);
        eprintln!("SIGKILL to rank 1: the job stopped {took:?} later");
        assert!(
            err.contains("signal 9") || err.contains("exited on signal"),
            "{err}"
        );
    }

    #[test]
    fn a_hung_rank_stops_the_job_after_the_timeout() {
        let Some(_) = dev() else { return };
        let _job = JOBS.lock().unwrap_or_else(|e| e.into_inner());
        let (took, err) = fault_rank_one("hung", "-STOP", 8);
        eprintln!("SIGSTOP to rank 1: the job stopped {took:?} later");
        assert!(
            took >= Duration::from_secs(8),
            "stopped before the timeout: {took:?}"
        );
        assert!(
            err.contains("rank 0 of 2") && err.contains("waited 8 s"),
            "{err}"
        );
    }
}

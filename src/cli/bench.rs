//! `dino-sd bench kernels` and `dino-sd bench model` (with the PyTorch peer `tools/torch_peer.py`).

use crate::bench::model::{self, Decoder, Mode, ModelBench, ModelBenchResult};
use crate::Device;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::process::Command;

#[derive(clap::Subcommand)]
pub enum BenchCmd {
    /// Kernel cases: one line per case with op, shape, median ms and GFLOP/s.
    Kernels {
        #[arg(long)]
        json: bool,
        /// Fewer iterations.
        #[arg(long)]
        quick: bool,
    },
    /// Model latency: the DINOv2 encoder or the whole DINO-SD, inference and a training step.
    Model(ModelArgs),
    /// Under `mpirun -np N`: one training step's gradient exchange (readback, MPI all-reduce,
    /// upload) at a preset's parameter count.
    Exchange {
        /// tiny, vits14, vitb14, vitl14 or vitg14.
        #[arg(long, default_value = "vits14")]
        preset: String,
        #[arg(long, value_enum, default_value = "dino-sd")]
        decoder: DecoderArg,
        #[arg(long, default_value_t = 5)]
        iters: usize,
        #[arg(long, default_value_t = 1)]
        warmup: usize,
        #[arg(long)]
        json: bool,
    },
    /// Long runs of the tiny model (training steps, then inference calls through a Predictor),
    /// sampling the resident set, the pool's bytes and the buffers it has created.
    Soak {
        /// Training steps.
        #[arg(long, default_value_t = 2000)]
        steps: u64,
        /// Inference calls after training.
        #[arg(long, default_value_t = 5000)]
        infer: u64,
        /// Sample every N iterations of each phase.
        #[arg(long, default_value_t = 100)]
        every: u64,
        /// View size HxW (multiples of 14; the demo's 56x112).
        #[arg(long, default_value = "56x112")]
        size: String,
        /// One JSON line per sample.
        #[arg(long)]
        json: bool,
    },
}

#[derive(clap::ValueEnum, Clone, Copy)]
pub enum DecoderArg {
    /// The Depth Anything widths of the encoder's size (vits14: neck 48..384, 64 features).
    DepthAnything,
    /// DINO-SD's neck [256, 512, 1024, 1024] with 256 features.
    DinoSd,
}

#[derive(clap::Args)]
pub struct ModelArgs {
    /// tiny, vits14, vitb14, vitl14 or vitg14 (optionally with _reg).
    #[arg(long, default_value = "vits14")]
    preset: String,
    /// Input size HxW per view (multiples of 14).
    #[arg(long, default_value = "294x532")]
    size: String,
    #[arg(long, default_value_t = 6)]
    views: usize,
    /// Timed runs (the median is reported).
    #[arg(long, default_value_t = 3)]
    iters: usize,
    #[arg(long, default_value_t = 1)]
    warmup: usize,
    /// Time the DINOv2 encoder alone (views x 3 x H x W).
    #[arg(long)]
    encoder_only: bool,
    /// Also time one training step (forward, backward, AdamW; one sample of 6 views, no AugMix).
    #[arg(long)]
    train: bool,
    /// Train on the views plus two AugMix copies (3x the images, with the JSD term), as the paper
    /// (whole model only).
    #[arg(long)]
    augmix: bool,
    /// Activation checkpointing of every encoder block while training.
    #[arg(long)]
    checkpoint: bool,
    /// Store the activations a training step saves for its backward pass as f16.
    #[arg(long)]
    f16_saved: bool,
    /// Profile one more inference and training step per op after timing (stderr; each node
    /// synchronised).
    #[arg(long)]
    profile: bool,
    /// Build one training step's graph and report what its tape saves, without running it (an
    /// estimate for configurations too slow for this adapter); with --peer, beside what PyTorch's
    /// autograd saves for the same step.
    #[arg(long)]
    tape_only: bool,
    #[arg(long, value_enum, default_value = "depth-anything")]
    decoder: DecoderArg,
    /// Peak GFLOP/s of the adapter for the % of peak (default: 95 per core on a CPU adapter).
    #[arg(long)]
    peak_gflops: Option<f64>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A Python with torch and transformers: also run tools/torch_peer.py with the same arguments
    /// (after the engine, so they do not share the cores) and print the ratio engine / peer.
    #[arg(long)]
    peer: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

pub fn run(cmd: BenchCmd) -> Result<()> {
    match cmd {
        BenchCmd::Kernels { json, quick } => kernels(json, quick),
        BenchCmd::Model(a) => model_cmd(a),
        BenchCmd::Exchange {
            preset,
            decoder,
            iters,
            warmup,
            json,
        } => exchange(&preset, decoder, warmup, iters, json),
        BenchCmd::Soak {
            steps,
            infer,
            every,
            size,
            json,
        } => soak(steps, infer, every, &size, json),
    }
}

fn exchange(
    preset: &str,
    decoder: DecoderArg,
    warmup: usize,
    iters: usize,
    json: bool,
) -> Result<()> {
    let dev = super::ranks::device(crate::dist::DEFAULT_TIMEOUT_S)?;
    super::ranks::or_abort(&dev, || {
        let comm = dev.collective();
        if comm.size() == 1 {
            bail!("bench exchange times an mpirun job: run `mpirun -np 2 dino-sd bench exchange`");
        }
        let decoder = match decoder {
            DecoderArg::DepthAnything => Decoder::DepthAnything,
            DecoderArg::DinoSd => Decoder::DinoSd,
        };
        let cfg = model::preset_config(preset, decoder)?;
        let r = crate::bench::exchange::run(&dev, &cfg, warmup, iters)?;
        if comm.rank() != 0 {
            return Ok(());
        }
        if json {
            println!(
                "{}",
                serde_json::json!({"preset": preset, "adapter": dev.info().name, "result": r})
            );
        } else {
            println!(
                "{preset}: {} ranks, {:.1} M parameters ({:.0} MB): exchange {:.1} ms, of which the all-reduce {:.1} ms",
                r.ranks,
                r.parameters as f64 / 1e6,
                r.bytes as f64 / 1e6,
                r.total_ms,
                r.all_reduce_ms
            );
        }
        Ok(())
    })
}

fn kernels(json: bool, quick: bool) -> Result<()> {
    let dev = Device::new()?;
    let name = dev.info().name.clone();
    if !json {
        println!("adapter: {name}");
    }
    for r in crate::bench::kernels(&dev, quick)? {
        if json {
            println!("{}", r.json(&name));
        } else {
            let gpu = r.gpu_ms.map_or("-".to_string(), |g| format!("{g:.3}"));
            println!(
                "{:<15} {:<18} {:>10.3} ms (gpu {:>9} ms) {:>8.2} {}",
                r.op, r.shape, r.median_ms, gpu, r.gflops, r.unit
            );
        }
    }
    Ok(())
}

fn soak(steps: u64, infer: u64, every: u64, size: &str, json: bool) -> Result<()> {
    let (h, w) = parse_size(size)?;
    if h % 14 != 0 || w % 14 != 0 || h == 0 || w == 0 {
        bail!("--size {size}: both sides must be positive multiples of 14");
    }
    let dev = Device::new()?;
    let mib = |b: u64| b as f64 / 1048576.0;
    let samples = crate::bench::soak::soak(
        &dev,
        (steps, infer, every),
        (w as u32, h as u32),
        |s| {
            if json {
                println!("{}", serde_json::to_string(s).unwrap_or_default());
            } else {
                println!(
                    "{:<5} {:>6}  rss {:>8.1} MiB  pool in use {:>7.1} / allocated {:>7.1} / peak {:>7.1} MiB  buffers created {:>5}  textures {:>6.1} MiB",
                    s.phase,
                    s.iteration,
                    s.rss_bytes.map_or(f64::NAN, mib),
                    mib(s.pool_in_use_bytes),
                    mib(s.pool_allocated_bytes),
                    mib(s.pool_peak_bytes),
                    s.buffers_created,
                    mib(s.texture_bytes)
                );
            }
        },
    )?;
    if !json {
        // Start after warm-up (the first sample past iteration 0) against the end, per phase.
        for phase in ["train", "infer"] {
            let run: Vec<_> = samples
                .iter()
                .filter(|s| s.phase == phase && s.iteration > 0)
                .collect();
            if let (Some(a), Some(b)) = (run.first(), run.last()) {
                println!(
                    "{phase}: from iteration {} to {}: rss {:+.1} MiB, pool allocated {:+.1} MiB, buffers created {:+}",
                    a.iteration,
                    b.iteration,
                    mib(b.rss_bytes.unwrap_or(0)) - mib(a.rss_bytes.unwrap_or(0)),
                    mib(b.pool_allocated_bytes) - mib(a.pool_allocated_bytes),
                    b.buffers_created as i64 - a.buffers_created as i64
                );
            }
        }
    }
    Ok(())
}

fn parse_size(s: &str) -> Result<(usize, usize)> {
    let (h, w) = s
        .split_once('x')
        .with_context(|| format!("--size {s:?}: write HxW, e.g. 294x532"))?;
    Ok((
        h.trim()
            .parse()
            .with_context(|| format!("--size {s:?}: bad height"))?,
        w.trim()
            .parse()
            .with_context(|| format!("--size {s:?}: bad width"))?,
    ))
}

/// The peer script beside the sources this binary was built from.
fn peer_script() -> Result<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tools")
        .join("torch_peer.py");
    if !p.is_file() {
        bail!(
            "{} not found: --peer needs the dino-sd source tree this binary was built from",
            p.display()
        );
    }
    Ok(p)
}

fn model_cmd(a: ModelArgs) -> Result<()> {
    let (h, w) = parse_size(&a.size)?;
    // Check the peer before the long engine run.
    if let Some(py) = &a.peer {
        peer_script()?;
        let ok = Command::new(py)
            .arg("-c")
            .arg("import torch, transformers")
            .status()
            .with_context(|| format!("--peer {}: cannot run it", py.display()))?;
        if !ok.success() {
            bail!("--peer {}: this Python cannot import torch and transformers (use the venv of tools/requirements.txt)", py.display());
        }
    }
    let dev = Device::new()?;
    let decoder = match a.decoder {
        DecoderArg::DepthAnything => Decoder::DepthAnything,
        DecoderArg::DinoSd => Decoder::DinoSd,
    };
    let b = ModelBench {
        preset: a.preset.clone(),
        h,
        w,
        views: a.views,
        iters: a.iters,
        warmup: a.warmup,
        mode: if a.encoder_only {
            Mode::Encoder
        } else {
            Mode::Model
        },
        train: a.train,
        augmix: a.augmix,
        checkpoint: a.checkpoint,
        f16_saved: a.f16_saved,
        profile: a.profile,
        decoder,
        seed: a.seed,
        peak_gflops: a.peak_gflops.or_else(|| model::default_peak_gflops(&dev)),
    };
    if a.tape_only {
        let t = model::tape_estimate(&dev, &b)?;
        drop(dev);
        // The peer's autograd saves for the same step, counted the same way (tools/torch_peer.py
        // --saved-only).
        let peer = match &a.peer {
            Some(py) => {
                if !a.train {
                    bail!("--tape-only --peer compares one training step's saved tensors: add --train");
                }
                let line = run_peer(py, &a, decoder, &["--saved-only"])?;
                let v: serde_json::Value = serde_json::from_str(&line)
                    .with_context(|| format!("tools/torch_peer.py --saved-only printed {line}"))?;
                Some(v)
            }
            None => None,
        };
        if a.json {
            println!("{}", serde_json::to_string(&t)?);
            if let Some(v) = &peer {
                println!("{v}");
            }
        } else {
            let gb = |x: u64| x as f64 / 1e9;
            println!(
                "dino-sd tape of one training step, {} ({} decoder) x{} {}{}{}{}: saved {:.2} GB in {} nodes, parameters {:.2} GB, saved + 4 x parameters {:.2} GB",
                t.preset, t.decoder, t.views, t.size,
                if t.augmix { " + 2 AugMix copies" } else { "" },
                if t.checkpoint { ", checkpointed blocks" } else { "" },
                if t.f16_saved { ", f16 saved" } else { "" },
                gb(t.saved_bytes), t.tape_nodes, gb(t.param_bytes), gb(t.resident_bytes)
            );
            println!("largest saved (the op whose rule saved them, their shape):");
            for g in &t.largest_saved {
                println!(
                    "  {:>8.1} MB {:>4}x  {}",
                    g.bytes as f64 / 1e6,
                    g.count,
                    g.what
                );
            }
            if let Some(v) = &peer {
                let saved = v["saved_bytes"].as_f64().unwrap_or(f64::NAN);
                println!(
                    "pytorch {} autograd saves {:.2} GB in {} storages (saved_tensors_hooks, parameters excluded); ratio dino-sd/pytorch {:.2}x",
                    v["torch"].as_str().unwrap_or("?"),
                    saved / 1e9,
                    v["saved_storages"],
                    t.saved_bytes as f64 / saved
                );
            }
        }
        return Ok(());
    }
    let r = model::run(&dev, &b)?;
    // Free the engine's memory before the peer runs: a vits14 training step holds gigabytes.
    drop(dev);
    print_result(&serde_json::to_string(&r)?, a.json)?;
    if let Some(py) = &a.peer {
        let line = run_peer(py, &a, decoder, &[])?;
        let peer = print_result(&line, a.json)?;
        print_ratio(&r, &peer, a.json);
    }
    Ok(())
}

/// Runs the peer with `a`'s arguments (and `extra`); its JSON line.
fn run_peer(py: &Path, a: &ModelArgs, decoder: Decoder, extra: &[&str]) -> Result<String> {
    let mut cmd = Command::new(py);
    cmd.arg(peer_script()?).args([
        "--preset",
        &a.preset,
        "--size",
        &a.size,
        "--views",
        &a.views.to_string(),
    ]);
    cmd.args([
        "--iters",
        &a.iters.to_string(),
        "--warmup",
        &a.warmup.to_string(),
        "--seed",
        &a.seed.to_string(),
    ]);
    cmd.args(["--decoder", model::decoder_name(decoder), "--json"]);
    cmd.args(extra);
    if a.encoder_only {
        cmd.arg("--encoder-only");
    }
    for (on, flag) in [
        (a.train, "--train"),
        (a.augmix, "--augmix"),
        (a.checkpoint, "--checkpoint"),
        (a.f16_saved, "--f16-saved"),
    ] {
        if on {
            cmd.arg(flag);
        }
    }
    let out = cmd
        .stderr(std::process::Stdio::inherit())
        .output()
        .context("running tools/torch_peer.py")?;
    if !out.status.success() {
        bail!(
            "tools/torch_peer.py failed ({}); its messages are above",
            out.status
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .context("tools/torch_peer.py printed no JSON line")?;
    Ok(line.trim().to_string())
}

fn ms(v: &serde_json::Value, k: &str) -> Option<f64> {
    v.get(k).and_then(|x| x.as_f64())
}

/// Prints one result line (as it is with `--json`, else a human summary); the parsed line.
fn print_result(line: &str, json: bool) -> Result<serde_json::Value> {
    let v: serde_json::Value =
        serde_json::from_str(line).with_context(|| format!("not a JSON result: {line}"))?;
    if json {
        println!("{line}");
        return Ok(v);
    }
    let s = |k: &str| {
        v.get(k).map_or(String::new(), |x| {
            x.as_str().map_or(x.to_string(), str::to_string)
        })
    };
    let opt = |k: &str| ms(&v, k).map_or("-".to_string(), |x| format!("{x:.1}"));
    let mib = |k: &str| {
        v.get(k)
            .and_then(|x| x.as_f64())
            .map_or("-".to_string(), |b| format!("{:.1} MiB", b / 1048576.0))
    };
    let (mut peak, mut train_peak) = (mib("peak_bytes"), mib("train_peak_bytes"));
    if v.get("texture_bytes")
        .and_then(|x| x.as_f64())
        .is_some_and(|t| t > 0.0)
    {
        peak += &format!(
            " ({} with operand textures)",
            mib("peak_with_textures_bytes")
        );
        train_peak += &format!(
            " ({} with operand textures)",
            mib("train_peak_with_textures_bytes")
        );
    }
    if v.get("rss_growth_bytes").is_some_and(|x| !x.is_null()) {
        peak += &format!(", resident set +{}", mib("rss_growth_bytes"));
        if v.get("train_rss_growth_bytes")
            .is_some_and(|x| !x.is_null())
        {
            train_peak += &format!(", resident set +{}", mib("train_rss_growth_bytes"));
        }
    }
    if v.get("train_live_peak_bytes").is_some_and(|x| !x.is_null()) {
        train_peak += &format!(", tensors alive at most {}", mib("train_live_peak_bytes"));
    }
    if v.get("live_peak_bytes").is_some_and(|x| !x.is_null()) {
        peak += &format!(", tensors alive at most {}", mib("live_peak_bytes"));
    }
    let launches = |run: &str| match (
        v.get(&format!("{run}_dispatches")).and_then(|x| x.as_u64()),
        v.get(&format!("{run}_submissions"))
            .and_then(|x| x.as_u64()),
    ) {
        (Some(d), Some(s)) => {
            let groups = v
                .get(&format!("{run}_bind_groups"))
                .and_then(|x| x.as_u64());
            let record = ms(&v, &format!("{run}_record_ms"));
            match groups.zip(record) {
                Some((g, r)) => format!(
                    " ({d} dispatches, {s} submissions, {g} new bind groups, {r:.1} ms recording)"
                ),
                None => format!(" ({d} dispatches, {s} submissions)"),
            }
        }
        _ => String::new(),
    };
    let who = if s("engine") == "pytorch" {
        format!(
            "{} ({}, {} threads, {} attention)",
            s("adapter"),
            s("device"),
            s("threads"),
            s("attn")
        )
    } else {
        s("adapter")
    };
    println!(
        "{} {} {} x{} {}: infer {} ms (gpu {} ms){}, peak {peak}; train step {} ms{}, peak {train_peak}; {:.1} GFLOP, {} GFLOP/s",
        s("engine"),
        who,
        s("preset"),
        s("views"),
        s("size") + " " + &s("mode"),
        opt("infer_ms"),
        opt("infer_gpu_ms"),
        launches("infer"),
        opt("train_step_ms"),
        launches("train"),
        ms(&v, "gflop").unwrap_or(0.0),
        opt("infer_gflops"),
    );
    Ok(v)
}

fn print_ratio(r: &ModelBenchResult, peer: &serde_json::Value, json: bool) {
    let ratio = |ours: Option<f64>, k: &str| ours.zip(ms(peer, k)).map(|(a, b)| a / b);
    let infer = ratio(Some(r.infer_ms), "infer_ms");
    let train = ratio(r.train_step_ms, "train_step_ms");
    // Memory beside the peer's peak (on a CPU its resident-set growth): ours as the pool's peak
    // with the operand textures alive at that moment, and as the same resident-set growth.
    let bytes = |b: Option<u64>| b.map(|b| b as f64);
    let train_peak = ratio(bytes(r.train_peak_with_textures_bytes), "train_peak_bytes");
    let train_rss = ratio(bytes(r.train_rss_growth_bytes), "train_peak_bytes");
    // Like for like: the pool's peak (every tensor the step holds, parameters and optimizer state
    // included) beside the most bytes the peer's tensors held at once.
    let train_live = ratio(
        bytes(r.train_peak_with_textures_bytes),
        "train_live_peak_bytes",
    );
    let infer_live = ratio(bytes(Some(r.peak_with_textures_bytes)), "live_peak_bytes");
    if json {
        println!(
            "{}",
            serde_json::json!({"ratio": "dino-sd/pytorch", "infer": infer, "train_step": train,
                "train_peak_pool_and_textures": train_peak, "train_rss_growth": train_rss,
                "train_live_peak": train_live, "infer_live_peak": infer_live})
        );
    } else {
        let f = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{x:.2}x"));
        println!(
            "ratio dino-sd/pytorch: infer {}, train step {}; train memory: pool peak + textures {} of the peer's resident-set growth, {} of its tensors' peak; resident-set growth {}; inference memory: {} of the peer's tensors' peak",
            f(infer),
            f(train),
            f(train_peak),
            f(train_live),
            f(train_rss),
            f(infer_live)
        );
    }
}

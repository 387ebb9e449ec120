//! Shared test support: one device per test binary, a deterministic generator, a host-side strided
//! array for naive CPU references (f64), the tolerance helper, and the finite-difference checker.
#![allow(dead_code)]

use dino_sd::{Device, Tensor};
use std::sync::OnceLock;

static DEVICE: OnceLock<Result<Device, String>> = OnceLock::new();

/// The environment variable that lets the GPU tests skip on a machine with no adapter.
pub const SKIP_VAR: &str = "DINO_SD_SKIP_GPU_TESTS";

/// The shared device. Without an adapter every GPU test fails with a message that names the set-up
/// step, unless DINO_SD_SKIP_GPU_TESTS=1 (never under CI=true): then the test returns early and says
/// so on the terminal (not captured by the harness), with the count of GPU tests skipped so far in
/// this test binary.
pub fn dev() -> Option<&'static Device> {
    static SKIPPED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let why = match DEVICE.get_or_init(|| Device::new().map_err(|e| e.to_string())) {
        Ok(d) => return Some(d),
        Err(e) => e,
    };
    let ci = std::env::var("CI").is_ok_and(|v| v == "true");
    let opt_out = std::env::var(SKIP_VAR).is_ok_and(|v| v == "1");
    if !opt_out || ci {
        panic!(
            "no GPU adapter: {why}\n\
             The GPU tests need a Vulkan driver: run `bash tools/setup.sh` (installs Mesa lavapipe \
             and the Vulkan loader where no driver is present), or set {SKIP_VAR}=1 to skip them{}.",
            if ci { " (not honoured under CI=true)" } else { "" }
        );
    }
    let n = SKIPPED.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
    let name = std::thread::current().name().unwrap_or("?").to_string();
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "SKIPPED {name}: no GPU adapter ({SKIP_VAR}=1); {n} GPU test(s) skipped in this binary"
    );
    None
}

/// Deterministic values in [-1, 1).
pub fn rand_vec(seed: u64, n: usize) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E3779B97F4A7C15) ^ 0xD1B54A32D192ED03;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// Values in [lo, hi).
pub fn rand_range(seed: u64, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    rand_vec(seed, n)
        .into_iter()
        .map(|v| lo + (hi - lo) * (v + 1.0) * 0.5)
        .collect()
}

/// A host array for references: row-major f64 data with a shape.
#[derive(Clone, Debug)]
pub struct Host {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

pub fn strides(shape: &[usize]) -> Vec<usize> {
    let mut s = vec![1; shape.len()];
    for i in (0..shape.len().saturating_sub(1)).rev() {
        s[i] = s[i + 1] * shape[i + 1];
    }
    s
}

pub fn unravel(mut i: usize, shape: &[usize]) -> Vec<usize> {
    let mut c = vec![0; shape.len()];
    for d in (0..shape.len()).rev() {
        c[d] = i % shape[d];
        i /= shape[d];
    }
    c
}

impl Host {
    pub fn new(data: &[f32], shape: &[usize]) -> Host {
        assert_eq!(data.len(), shape.iter().product::<usize>());
        Host {
            shape: shape.to_vec(),
            data: data.iter().map(|&v| v as f64).collect(),
        }
    }
    pub fn numel(&self) -> usize {
        self.data.len()
    }
    pub fn get(&self, idx: &[usize]) -> f64 {
        let s = strides(&self.shape);
        self.data[idx.iter().zip(&s).map(|(i, s)| i * s).sum::<usize>()]
    }
    /// Builds a new array by evaluating `f` at every coordinate of `shape`.
    pub fn from_fn(shape: &[usize], f: impl Fn(&[usize]) -> f64) -> Host {
        let n = shape.iter().product();
        Host {
            shape: shape.to_vec(),
            data: (0..n).map(|i| f(&unravel(i, shape))).collect(),
        }
    }
    pub fn permute(&self, perm: &[usize]) -> Host {
        let shape: Vec<usize> = perm.iter().map(|&p| self.shape[p]).collect();
        Host::from_fn(&shape, |c| {
            let mut src = vec![0; c.len()];
            for (i, &p) in perm.iter().enumerate() {
                src[p] = c[i];
            }
            self.get(&src)
        })
    }
    /// NumPy broadcasting of `self` to `shape`.
    pub fn expand(&self, shape: &[usize]) -> Host {
        let lead = shape.len() - self.shape.len();
        Host::from_fn(shape, |c| {
            let src: Vec<usize> = (0..self.shape.len())
                .map(|i| if self.shape[i] == 1 { 0 } else { c[lead + i] })
                .collect();
            self.get(&src)
        })
    }
    pub fn slice(&self, axis: usize, start: usize, end: usize) -> Host {
        let mut shape = self.shape.clone();
        shape[axis] = end - start;
        Host::from_fn(&shape, |c| {
            let mut s = c.to_vec();
            s[axis] += start;
            self.get(&s)
        })
    }
    pub fn map(&self, f: impl Fn(f64) -> f64) -> Host {
        Host {
            shape: self.shape.clone(),
            data: self.data.iter().map(|&v| f(v)).collect(),
        }
    }
}

/// Named tolerances: |got - want| <= abs + rel * |want|.
#[derive(Clone, Copy, Debug)]
pub struct Tol {
    pub abs: f64,
    pub rel: f64,
}

impl Tol {
    /// Elementwise maths on f32.
    pub const ELEMENTWISE: Tol = Tol {
        abs: 1e-6,
        rel: 1e-5,
    };
    /// Reductions and products over up to a few thousand terms.
    pub const ACCUM: Tol = Tol {
        abs: 1e-5,
        rel: 1e-4,
    };
    /// Transcendentals near their f32 limits, long accumulations.
    pub const LOOSE: Tol = Tol {
        abs: 1e-4,
        rel: 1e-3,
    };
}

/// Compares element by element, skipping non-finite references, and panics with the worst index,
/// its values and the maximum error.
#[track_caller]
pub fn assert_close(what: &str, got: &[f32], want: &[f64], tol: Tol) {
    assert_eq!(
        got.len(),
        want.len(),
        "{what}: {} values, expected {}",
        got.len(),
        want.len()
    );
    let mut worst: Option<(usize, f64)> = None;
    let mut max_err = 0f64;
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        if !w.is_finite() {
            continue;
        }
        let err = (g as f64 - w).abs();
        let excess = err - (tol.abs + tol.rel * w.abs());
        max_err = max_err.max(if err.is_nan() { f64::INFINITY } else { err });
        if (excess > 0.0 || g.is_nan()) && worst.is_none_or(|(_, e)| excess > e) {
            worst = Some((i, if g.is_nan() { f64::INFINITY } else { excess }));
        }
    }
    if let Some((i, _)) = worst {
        panic!(
            "{what}: mismatch at index {i}: got {}, expected {}, max abs error {max_err:.3e} (tol abs {:.0e} + rel {:.0e})",
            got[i], want[i], tol.abs, tol.rel
        );
    }
}

pub fn upload(dev: &Device, h: &Host) -> Tensor {
    let v: Vec<f32> = h.data.iter().map(|&x| x as f32).collect();
    Tensor::from_slice(dev, &v, &h.shape).unwrap()
}

/// Finite-difference check of every input's gradient for a scalar loss built by `f`.
/// The loss is sum(f(x) * r) with a fixed random r, so gradients are not all alike. Checks up to
/// `samples` elements of each input with central differences (step `eps`).
#[track_caller]
pub fn grad_check(
    name: &str,
    dev: &Device,
    inputs: &[Host],
    f: &dyn Fn(&[Tensor]) -> Tensor,
    eps: f64,
    tol: f64,
) {
    let leaves: Vec<Tensor> = inputs
        .iter()
        .map(|h| upload(dev, h).requires_grad())
        .collect();
    let y = f(&leaves);
    let r = Tensor::from_slice(dev, &rand_vec(977, y.numel()), y.shape()).unwrap();
    let loss = y.mul(&r).sum_all();
    loss.backward().unwrap();
    let rv = r.to_vec().unwrap();
    let eval = |xs: &[Host]| -> f64 {
        let _g = dino_sd::no_grad();
        let ts: Vec<Tensor> = xs.iter().map(|h| upload(dev, h)).collect();
        let out = f(&ts).to_vec().unwrap();
        out.iter()
            .zip(&rv)
            .map(|(a, b)| *a as f64 * *b as f64)
            .sum()
    };
    for (k, leaf) in leaves.iter().enumerate() {
        let grad = leaf
            .grad()
            .unwrap_or_else(|| panic!("{name}: input {k} got no gradient"))
            .to_vec()
            .unwrap();
        let n = inputs[k].numel();
        let samples = 12.min(n);
        for s in 0..samples {
            let i = if samples == n { s } else { (s * 7919 + 13) % n };
            let mut plus = inputs.to_vec();
            plus[k].data[i] += eps;
            let mut minus = inputs.to_vec();
            minus[k].data[i] -= eps;
            let num = (eval(&plus) - eval(&minus)) / (2.0 * eps);
            let ana = grad[i] as f64;
            let err = (num - ana).abs();
            assert!(
                err <= tol * (1.0 + num.abs()),
                "{name}: d/d input{k}[{i}]: analytic {ana:.6}, finite difference {num:.6} (error {err:.2e})"
            );
        }
    }
}

/// Six views of h x w random pixels, with random depth in [2, 40) everywhere: a training sample
/// for the tests that count memory or kernels rather than learn.
pub fn random_train_sample(seed: u64, h: usize, w: usize) -> dino_sd::data::source::TrainSample {
    dino_sd::data::source::TrainSample {
        views: (0..6)
            .map(|v| {
                let px = rand_range(seed * 10 + v, 3 * h * w, 0.0, 255.0);
                image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
                    let i = 3 * (y as usize * w + x as usize);
                    image::Rgb([px[i] as u8, px[i + 1] as u8, px[i + 2] as u8])
                })
            })
            .collect(),
        gt: rand_range(seed, 6 * h * w, 2.0, 40.0),
        gt_h: h,
        gt_w: w,
    }
}

/// Trains the tiny DINO-SD two steps (decoder rate 1e-3, no AugMix) on two synthetic frames of
/// `synth` (its width and height are the training size, with dense ground truth) and saves it to
/// `path`: a small real checkpoint for the commands that load one.
pub fn train_tiny_checkpoint(
    dev: &Device,
    synth: &dino_sd::data::synth::SynthConfig,
    path: &std::path::Path,
) {
    use dino_sd::data::source::{InMemory, TrainSample};
    use dino_sd::model::dinosd::{DinoSd, DinoSdConfig};
    use dino_sd::train::{TrainConfig, Trainer};
    let samples = (0..2)
        .map(|i| {
            let s = dino_sd::data::synth::frame(synth, i).sample;
            let gt = s
                .views
                .iter()
                .flat_map(|v| v.dense_depth.as_ref().unwrap().data.clone())
                .collect();
            TrainSample {
                views: s.views.into_iter().map(|v| v.image).collect(),
                gt,
                gt_h: synth.height as usize,
                gt_w: synth.width as usize,
            }
        })
        .collect();
    let cfg = TrainConfig {
        model: DinoSdConfig::tiny(),
        steps: 2,
        lr_decoder: Some(1e-3),
        augmix: false,
        ..TrainConfig::default()
    };
    let mut tr =
        Trainer::new(dev, cfg.clone(), DinoSd::fresh(dev, &cfg.model, 0).unwrap()).unwrap();
    let data = InMemory(samples);
    tr.step(&data).unwrap();
    tr.step(&data).unwrap();
    tr.save(path).unwrap();
}

/// A fresh scratch folder for one test: `<tmp>/dino-sd-<group>-<pid>-<name>`.
pub fn scratch_dir(group: &str, name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("dino-sd-{group}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A small synthetic dataset under `root/data`: 5 samples of 56x42 views (4 train, 1 val).
pub fn small_dataset(root: &std::path::Path) -> std::path::PathBuf {
    use dino_sd::data::synth::{write_dataset, SynthConfig};
    let data = root.join("data");
    let sc = SynthConfig {
        width: 56,
        height: 42,
        ..SynthConfig::new(4)
    };
    write_dataset(&sc, &data, 5, Default::default()).unwrap();
    data
}

/// Runs the `dino-sd` command with `args` and returns its stdout; panics with both streams where
/// it fails.
pub fn dino_sd<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> String {
    let out = dino_sd_output(args);
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "dino-sd {:?} failed:\n{stdout}{}",
        args.iter().map(|a| a.as_ref()).collect::<Vec<_>>(),
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// Runs the `dino-sd` command with `args`, whatever its exit status.
pub fn dino_sd_output<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_dino-sd"))
        .args(args)
        .output()
        .expect("the dino-sd binary runs")
}

/// `dino-sd conform DIR`: every compared output of a transformers case within 1e-4.
pub fn assert_conforms(dir: &std::path::Path) {
    let out = dino_sd(&[std::ffi::OsStr::new("conform"), dir.as_os_str()]);
    let lines: Vec<&str> = out.lines().collect();
    assert!(!lines.is_empty(), "{}: no compared outputs", dir.display());
    for l in lines {
        assert!(l.ends_with(" ok"), "{}: {l}", dir.display());
    }
}

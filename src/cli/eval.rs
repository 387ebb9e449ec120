//! `dino-sd eval`: the SurroundDepth protocol under the RoboDepth corruptions, with DINO-SD's
//! test-time pipeline; prints the Table 2 layout and writes eval.json / eval.md.

use crate::data::dataset::SurroundDataset;
use crate::data::preprocess::{Denoise, Equalize, Pipeline};
use crate::eval::metrics::EvalOptions;
use crate::eval::protocol::{conditions, markdown_table, run_suite, ProtocolOptions, SuiteReport};
use crate::infer::{InputSize, Predictor};
use crate::Device;
use anyhow::{bail, Context, Result};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub weights: super::weights::WeightsArgs,
    /// SurroundDepth-layout dataset root (`dino-sd synth` writes one).
    #[arg(long)]
    pub data: PathBuf,
    #[arg(long, default_value = "val")]
    pub split: String,
    /// Corruptions applied on the fly: all, none, or a comma list of the 18 names.
    #[arg(long, default_value = "none")]
    pub corruptions: String,
    /// Severities (1..=5), comma separated.
    #[arg(long, value_delimiter = ',', default_value = "3")]
    pub severity: Vec<u8>,
    /// Pre-corrupted RoboDrive root (`<root>/<corruption>/samples/CAM_*`): evaluate each folder.
    #[arg(long)]
    pub robodrive: Option<PathBuf>,
    /// Test-time denoiser: none, wavelet-bayes, wavelet-visu, wavelet-visu-gated, nlm, or
    /// `recipe`: the checkpoint's recipe's (paper: wavelet-visu-gated, reference: nlm; none for a
    /// per-view Depth Anything model).
    #[arg(long, default_value = "recipe")]
    pub denoise: String,
    /// Test-time equaliser: none, cv2, pil, or `recipe` (cv2 in both recipes).
    #[arg(long, default_value = "recipe")]
    pub equalize: String,
    /// Relative depth: per-image median scaling, the RoboDrive track-4 protocol (the default;
    /// eval.json carries both protocols either way).
    #[arg(long, conflicts_with = "scale_aware")]
    pub median_scaling: bool,
    /// Score metric depth as predicted instead of relative depth.
    #[arg(long)]
    pub scale_aware: bool,
    /// Turn off flip test-time augmentation (on by default, as the authors' test runner applies it).
    #[arg(long)]
    pub no_flip_tta: bool,
    /// Multiply depth by fx / F, with fx the focal length at the network input (the authors'
    /// focal scaling with F = 500).
    #[arg(long)]
    pub focal_scale: Option<f32>,
    #[arg(long, default_value_t = 0.1)]
    pub min_depth: f32,
    #[arg(long, default_value_t = 80.0)]
    pub max_depth: f32,
    /// Model input WxH (multiples of 14); default: the checkpoint's training size.
    #[arg(long)]
    pub input_size: Option<String>,
    /// A previous eval.json to compute mCE against.
    #[arg(long)]
    pub baseline: Option<PathBuf>,
    /// Directory for eval.json and eval.md.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Under mpirun: stop the whole job when a rank waits longer than this for the others.
    #[arg(long, default_value_t = crate::dist::DEFAULT_TIMEOUT_S, value_name = "SECONDS")]
    pub collective_timeout: f64,
}

/// "532x294" -> (532, 294).
pub fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s
        .split_once('x')
        .with_context(|| format!("size {s:?} is not WxH"))?;
    let (w, h): (u32, u32) = (
        w.trim()
            .parse()
            .with_context(|| format!("bad width in {s:?}"))?,
        h.trim()
            .parse()
            .with_context(|| format!("bad height in {s:?}"))?,
    );
    check_size_limit(s, w, h)?;
    Ok((w, h))
}

/// The largest side a size argument may give: the image reader's limit (8192 x 8192 pixels),
/// checked before anything is allocated for it.
pub const MAX_SIDE: u32 = 8192;

/// Refuses a WxH argument with a side of 0 or above [`MAX_SIDE`], or more pixels than an image
/// may hold.
pub fn check_size_limit(s: &str, w: u32, h: u32) -> Result<()> {
    let pixels = w as u64 * h as u64;
    if w == 0
        || h == 0
        || w > MAX_SIDE
        || h > MAX_SIDE
        || pixels > crate::data::io::MAX_IMAGE_PIXELS
    {
        bail!(
            "size {s}: each side must be from 1 to {MAX_SIDE} pixels (at most {} pixels in all)",
            crate::data::io::MAX_IMAGE_PIXELS
        );
    }
    Ok(())
}

/// Under `mpirun -np N` each rank scores every N-th sample and rank 0 writes the reduced metrics.
pub fn run(a: EvalArgs) -> Result<()> {
    let dev = super::ranks::device(a.collective_timeout)?;
    super::ranks::or_abort(&dev, || eval(dev.clone(), a))
}

fn eval(dev: Device, a: EvalArgs) -> Result<()> {
    let comm = dev.collective();
    let lead = comm.rank() == 0;
    if a.median_scaling && a.scale_aware {
        bail!("--median-scaling and --scale-aware exclude each other");
    }
    let conditions = conditions(a.robodrive.as_deref(), &a.corruptions, &a.severity)?;
    let baseline = a.baseline.as_deref().map(read_baseline).transpose()?;
    let _lock = match (&a.out, lead) {
        (Some(out), true) => Some(crate::data::outdir::lock(out, "eval")?),
        _ => None,
    };
    let data = SurroundDataset::open(&a.data, &a.split, None)?;
    let pred = predictor(&dev, &a)?;
    let opts = ProtocolOptions {
        metrics: EvalOptions {
            min_depth: a.min_depth,
            max_depth: a.max_depth,
            median_scaling: !a.scale_aware,
            pred_scale: 1.0,
        },
        focal_scale: a.focal_scale,
        seed: a.seed,
    };
    // In an mpirun job each rank scores every size-th sample.
    let mine = crate::dist::rank_share(data.tokens.len(), comm.rank(), comm.size()).len();
    let total = ((conditions.len() + 1) * mine) as u64;
    let bar = super::progress::bar(total, "eval", lead);
    let (_, report) = run_suite(&pred, &data, &conditions, &opts, baseline.as_ref(), |l| {
        bar.set_message(l.to_string());
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    if !lead {
        return Ok(());
    }
    let md = markdown(&a, &report);
    print!("{md}");
    if let Some(out) = &a.out {
        crate::data::io::write_atomic(
            &out.join("eval.json"),
            serde_json::to_string_pretty(&report)?.as_bytes(),
        )?;
        crate::data::io::write_atomic(&out.join("eval.md"), md.as_bytes())?;
    }
    Ok(())
}

/// A previous run's eval.json (the mCE baseline).
fn read_baseline(p: &std::path::Path) -> Result<SuiteReport> {
    let text =
        std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not an eval.json", p.display()))
}

/// The checkpoint's predictor with the test-time settings asked for: the pipeline (`recipe`
/// takes the checkpoint's, as the authors' test runner always runs its own), flip TTA and the
/// input size.
fn predictor(dev: &Device, a: &EvalArgs) -> Result<Predictor> {
    let pred = a.weights.predictor(dev)?;
    // A per-view model (Depth Anything) has no recipe: `recipe` is then no preprocessing, its
    // zero-shot setting.
    let recipe = match (pred.recipe(), pred.model()) {
        (Some(r), _) => r.pipeline(),
        (None, Some(_)) => crate::config::Recipe::default().pipeline(),
        (None, None) => Pipeline {
            denoise: Denoise::None,
            equalize: Equalize::None,
        },
    };
    let pipeline = Pipeline {
        denoise: match a.denoise.as_str() {
            "recipe" => recipe.denoise,
            name => Denoise::from_name(name)?,
        },
        equalize: match a.equalize.as_str() {
            "recipe" => recipe.equalize,
            name => Equalize::from_name(name)?,
        },
    };
    let mut pred = pred.with_pipeline(pipeline).with_flip_tta(!a.no_flip_tta);
    if let Some(s) = &a.input_size {
        let (w, h) = parse_size(s)?;
        pred = pred.with_input(InputSize::fixed(h as usize, w as usize)?);
    }
    Ok(pred)
}

/// eval.md: the protocol, the Table 2 layout, mRR / mCE and the ground truth's resolution.
fn markdown(a: &EvalArgs, report: &SuiteReport) -> String {
    let protocol = match a.scale_aware {
        true => "scale-aware (metric depth as predicted)",
        false => "relative (per-image median scaling, RoboDrive track 4)",
    };
    let tta = match a.no_flip_tta {
        true => "off",
        false => "on",
    };
    let pct = |name: &str, v: Option<f64>| {
        v.map_or(String::new(), |m| format!("{name} {:.2}%\n", 100.0 * m))
    };
    format!(
        "Depth scored: {protocol}; flip TTA {tta}.\n\n{}\n{}{}\nGround truth: {}.\n",
        markdown_table(&report.rows),
        pct("mRR", report.mrr),
        pct("mCE", report.mce),
        report.resolution_note
    )
}

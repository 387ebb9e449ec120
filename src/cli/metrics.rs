//! `dino-sd metrics --pred P.npy --gt G.npy [--scale-aware] [--min 0.1] [--max 80]`: the seven
//! SurroundDepth metrics of one prediction / ground-truth pair, as one JSON line.

use crate::data::io::read_npy;
use crate::data::sample::DepthMap;
use crate::eval::metrics::{evaluate, EvalOptions, NUSC_MAX_DEPTH, NUSC_MIN_DEPTH};
use anyhow::{bail, Result};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct MetricsArgs {
    /// Predicted depth (.npy, float32/64, H x W; resized bilinearly to the ground truth if needed).
    #[arg(long)]
    pub pred: PathBuf,
    /// Ground-truth depth (.npy, H x W, 0 = no data).
    #[arg(long)]
    pub gt: PathBuf,
    /// Relative depth (the default): multiply the prediction by median(gt) / median(pred) first.
    #[arg(long, conflicts_with = "scale_aware")]
    pub median_scaling: bool,
    /// Score the prediction as metric depth, without median scaling.
    #[arg(long)]
    pub scale_aware: bool,
    /// Lower depth bound (mask and clamp).
    #[arg(long = "min", default_value_t = NUSC_MIN_DEPTH)]
    pub min_depth: f32,
    /// Upper depth bound (mask and clamp).
    #[arg(long = "max", default_value_t = NUSC_MAX_DEPTH)]
    pub max_depth: f32,
}

/// (H, W) of an array that is 2-D once its unit axes are dropped.
fn map_shape(path: &Path, shape: &[usize]) -> Result<(usize, usize)> {
    let dims: Vec<usize> = shape.iter().copied().filter(|&d| d != 1).collect();
    match (dims.as_slice(), shape.len()) {
        ([h, w], _) => Ok((*h, *w)),
        ([w], 2) if shape[0] == 1 => Ok((1, *w)),
        _ => bail!(
            "{}: shape {shape:?} is not a single H x W depth map",
            path.display()
        ),
    }
}

pub fn run(args: MetricsArgs) -> Result<()> {
    let (pred, pshape) = read_npy(&args.pred)?;
    let (gt, gshape) = read_npy(&args.gt)?;
    let (ph, pw) = map_shape(&args.pred, &pshape)?;
    let (gh, gw) = map_shape(&args.gt, &gshape)?;
    let opts = EvalOptions {
        min_depth: args.min_depth,
        max_depth: args.max_depth,
        median_scaling: !args.scale_aware,
        pred_scale: 1.0,
    };
    let e = evaluate(
        &DepthMap {
            width: pw,
            height: ph,
            data: pred.to_vec(),
        },
        &DepthMap {
            width: gw,
            height: gh,
            data: gt.to_vec(),
        },
        &opts,
    )?;
    let mut line = serde_json::to_value(e.metrics)?;
    line["dee"] = e.metrics.dee().into();
    line["ratio"] = serde_json::to_value(e.ratio)?;
    line["valid"] = e.valid.into();
    println!("{line}");
    Ok(())
}

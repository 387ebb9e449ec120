//! The `dino-sd` command line (feature `cli`, on by default): one module per command group, each
//! with its clap argument struct and its `run`, and the indicatif progress display. `src/main.rs`
//! calls [`main`].

mod ablate;
mod bench;
mod conform;
mod convert;
mod corrupt;
mod demo;
mod eval;
mod infer;
mod info;
mod metrics;
mod nuscenes_gt;
mod preprocess;
mod progress;
mod ranks;
mod submit;
mod synth;
mod train;
mod weights;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "dino-sd",
    version,
    about = "DINO-SD surround-view depth on a WGSL compute engine"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// The main job: synthesise data, train a small DINO-SD, evaluate it under the 18 corruptions
    /// with and without the test-time pipeline, and write out/demo/report.html.
    Demo(demo::DemoArgs),
    /// Print adapter, backend, driver, limits and features.
    Info(info::InfoArgs),
    /// Check the kernels (with --all: every variant and every backward rule, with and without
    /// subgroups) against CPU references on this adapter.
    Selfcheck(info::SelfcheckArgs),
    /// Depth for six camera images of any size: 16-bit mm PNG, float32 .npy, turbo PNG per view, and
    /// a fused point cloud with --ply.
    Infer(infer::InferArgs),
    /// Compare a transformers checkpoint directory with its expected outputs.
    Conform(conform::ConformArgs),
    /// Apply one of the 18 RoboDepth corruptions to an image.
    Corrupt(corrupt::CorruptArgs),
    /// Write a synthetic surround data set (nuScenes layout, exact depth).
    Synth(synth::SynthArgs),
    /// Project LIDAR_TOP clouds into the cameras: sparse depth ground truth per image.
    NuscenesGt(nuscenes_gt::NuscenesGtArgs),
    /// Test-time preprocessing of one image: denoise, then equalise.
    Preprocess(preprocess::PreprocessArgs),
    /// Print the per-channel noise sigma of an image (skimage estimate_sigma) as one JSON line.
    EstimateSigma(preprocess::SigmaArgs),
    /// Print the seven SurroundDepth depth metrics of one prediction / ground-truth pair.
    Metrics(metrics::MetricsArgs),
    /// Evaluate a checkpoint with the SurroundDepth protocol, optionally under corruptions.
    Eval(eval::EvalArgs),
    /// Write a RoboDrive track-4 submission (pred.npz: float16 depth per sample and camera, one
    /// key per corruption) with the challenge entry's test-time settings.
    Submit(submit::SubmitArgs),
    /// Any weights infer, eval and submit read (the authors' runner files, Depth Anything, hub ids)
    /// to one dino-sd checkpoint with complete metadata.
    Convert(convert::ConvertArgs),
    /// Train DINO-SD (config file), or resume a run.
    Train(train::TrainArgs),
    /// The paper's Table 1: train without attention, with self- and with adjacent-view attention,
    /// and score the six rows with and without the test-time pipeline.
    Ablate(ablate::AblateArgs),
    /// Headless benchmarks.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCmd,
    },
}

/// Runs the command line: parses the arguments and runs the command they name.
pub fn main() -> Result<()> {
    match Cli::parse().cmd {
        Cmd::Demo(a) => demo::run_cli(a)?,
        Cmd::Info(a) => info::run(a)?,
        Cmd::Selfcheck(a) => info::run_selfcheck(a)?,
        Cmd::Infer(a) => infer::run(a)?,
        Cmd::Conform(a) => conform::run(a)?,
        Cmd::Corrupt(a) => corrupt::run(a)?,
        Cmd::Synth(a) => synth::run(a)?,
        Cmd::NuscenesGt(a) => nuscenes_gt::run(a)?,
        Cmd::Preprocess(a) => preprocess::run(a)?,
        Cmd::EstimateSigma(a) => preprocess::run_sigma(a)?,
        Cmd::Metrics(a) => metrics::run(a)?,
        Cmd::Eval(a) => eval::run(a)?,
        Cmd::Submit(a) => submit::run(a)?,
        Cmd::Convert(a) => convert::run(a)?,
        Cmd::Train(a) => train::run(a)?,
        Cmd::Ablate(a) => ablate::run_ablate(a)?,
        Cmd::Bench { what } => bench::run(what)?,
    }
    Ok(())
}

//! The `dino-sd` command line.

mod cli;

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
    Demo(cli::demo::DemoArgs),
    /// Print adapter, backend, driver, limits and features.
    Info(cli::info::InfoArgs),
    /// Check the kernels (with --all: every variant and every backward rule, with and without
    /// subgroups) against CPU references on this adapter.
    Selfcheck(cli::info::SelfcheckArgs),
    /// Depth for six camera images of any size: 16-bit mm PNG, float32 .npy, turbo PNG per view, and
    /// a fused point cloud with --ply.
    Infer(cli::infer::InferArgs),
    /// Compare a transformers checkpoint directory with its expected outputs.
    Conform(cli::conform::ConformArgs),
    /// Apply one of the 18 RoboDepth corruptions to an image.
    Corrupt(cli::corrupt::CorruptArgs),
    /// Write a synthetic surround data set (nuScenes layout, exact depth).
    Synth(cli::synth::SynthArgs),
    /// Project LIDAR_TOP clouds into the cameras: sparse depth ground truth per image.
    NuscenesGt(cli::nuscenes_gt::NuscenesGtArgs),
    /// Test-time preprocessing of one image: denoise, then equalise.
    Preprocess(cli::preprocess::PreprocessArgs),
    /// Print the per-channel noise sigma of an image (skimage estimate_sigma) as one JSON line.
    EstimateSigma(cli::preprocess::SigmaArgs),
    /// Print the seven SurroundDepth depth metrics of one prediction / ground-truth pair.
    Metrics(cli::metrics::MetricsArgs),
    /// Evaluate a checkpoint with the SurroundDepth protocol, optionally under corruptions.
    Eval(cli::eval::EvalArgs),
    /// Write a RoboDrive track-4 submission (pred.npz: float16 depth per sample and camera, one
    /// key per corruption) with the challenge entry's test-time settings.
    Submit(cli::submit::SubmitArgs),
    /// Train DINO-SD (config file), or resume a run.
    Train(cli::train::TrainArgs),
    /// The paper's Table 1: train without attention, with self- and with adjacent-view attention,
    /// and score the six rows with and without the test-time pipeline.
    Ablate(cli::ablate::AblateArgs),
    /// Headless benchmarks.
    Bench {
        #[command(subcommand)]
        what: cli::bench::BenchCmd,
    },
}

fn main() -> Result<()> {
    match Cli::parse().cmd {
        Cmd::Demo(a) => cli::demo::run_cli(a)?,
        Cmd::Info(a) => cli::info::run(a)?,
        Cmd::Selfcheck(a) => cli::info::run_selfcheck(a)?,
        Cmd::Infer(a) => cli::infer::run(a)?,
        Cmd::Conform(a) => cli::conform::run(a)?,
        Cmd::Corrupt(a) => cli::corrupt::run(a)?,
        Cmd::Synth(a) => cli::synth::run(a)?,
        Cmd::NuscenesGt(a) => cli::nuscenes_gt::run(a)?,
        Cmd::Preprocess(a) => cli::preprocess::run(a)?,
        Cmd::EstimateSigma(a) => cli::preprocess::run_sigma(a)?,
        Cmd::Metrics(a) => cli::metrics::run(a)?,
        Cmd::Eval(a) => cli::eval::run(a)?,
        Cmd::Submit(a) => cli::submit::run(a)?,
        Cmd::Train(a) => cli::train::run(a)?,
        Cmd::Ablate(a) => cli::ablate::run_ablate(a)?,
        Cmd::Bench { what } => cli::bench::run(what)?,
    }
    Ok(())
}

//! One loaded model shared by threads: a camera thread sends surround frames through a channel to
//! a depth thread, which asks a `PredictorHandle` for their depth maps while a planner thread holds
//! a clone of the same handle and asks for depth on its own. No downloads: a fresh tiny DINO-SD and
//! synthetic frames.
//!
//! `cargo run --release --example worker_thread` (a few seconds on lavapipe).

use dino_sd::data::synth::{frame, SynthConfig};
use dino_sd::infer::InputSize;
use dino_sd::model::dinosd::{DinoSd, DinoSdConfig};
use dino_sd::{Predictor, PredictorHandle};
use std::sync::mpsc;
use std::thread;

/// Six synthetic 84x56 views of frame `i`.
fn views(i: usize) -> Vec<image::RgbImage> {
    let cfg = SynthConfig {
        width: 84,
        height: 56,
        ..SynthConfig::new(3)
    };
    frame(&cfg, i)
        .sample
        .views
        .into_iter()
        .map(|v| v.image)
        .collect()
}

/// The range of a set of depth maps in metres.
fn range(depths: &[dino_sd::data::sample::DepthMap]) -> (f32, f32) {
    depths
        .iter()
        .flat_map(|d| d.data.iter().copied())
        .fold((f32::INFINITY, 0f32), |(lo, hi), z| (lo.min(z), hi.max(z)))
}

fn main() -> dino_sd::Result<()> {
    // The model is built on the handle's worker thread, which owns the device.
    let handle = PredictorHandle::spawn(|dev| {
        let model = DinoSd::fresh(dev, &DinoSdConfig::tiny(), 0)?;
        Ok(Predictor::new(dev, model).with_input(InputSize::fixed(56, 84)?))
    })?;

    let (frames, inbox) = mpsc::channel::<(usize, Vec<image::RgbImage>)>();
    let camera = thread::spawn(move || {
        for i in 0..3 {
            frames
                .send((i, views(i)))
                .expect("the depth thread is gone");
        }
    });
    let depth_handle = handle.clone();
    let depth = thread::spawn(move || -> dino_sd::Result<usize> {
        let mut n = 0;
        for (i, v) in inbox {
            let d = depth_handle.predict(v)?;
            let (lo, hi) = range(&d);
            println!(
                "depth thread: frame {i}: {} maps, {lo:.2} .. {hi:.2} m",
                d.len()
            );
            n += 1;
        }
        Ok(n)
    });
    let planner_handle = handle.clone();
    let planner = thread::spawn(
        move || -> dino_sd::Result<Vec<dino_sd::data::sample::DepthMap>> {
            planner_handle.predict(views(0))
        },
    );

    camera.join().expect("camera thread panicked");
    let frames_done = depth.join().expect("depth thread panicked")?;
    let planned = planner.join().expect("planner thread panicked")?;
    // The same frame through the same model gives the same depth from either thread.
    let again = handle.predict(views(0))?;
    let same = planned
        .iter()
        .zip(&again)
        .all(|(a, b)| a.data == b.data && a.width == b.width && a.height == b.height);
    println!("{frames_done} frames from the camera thread; planner and main thread agree: {same}");
    if frames_done != 3 || !same {
        return Err(dino_sd::Error::Worker("the threads' results differ".into()));
    }
    Ok(())
}

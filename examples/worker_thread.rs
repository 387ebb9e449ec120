//! One loaded model used by several threads: a camera thread sends surround frames through a
//! channel to a depth thread that owns an `Arc<Predictor>`, while a planner thread holds another
//! clone of the same `Arc` and asks for depth on its own, at the same time. `Predictor` (like the
//! `Device`, tensors and models) is `Send + Sync`. No downloads: a fresh tiny DINO-SD and
//! synthetic frames.
//!
//! `cargo run --release --example worker_thread` (a few seconds on lavapipe).

use dino_sd::data::sample::DepthMap;
use dino_sd::data::synth::{frame, SynthConfig};
use dino_sd::infer::InputSize;
use dino_sd::model::dinosd::{DinoSd, DinoSdConfig};
use dino_sd::{Device, Predictor};
use std::sync::{mpsc, Arc};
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
fn range(depths: &[DepthMap]) -> (f32, f32) {
    depths
        .iter()
        .flat_map(|d| d.data.iter().copied())
        .fold((f32::INFINITY, 0f32), |(lo, hi), z| (lo.min(z), hi.max(z)))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dev = Device::new()?;
    let model = DinoSd::fresh(&dev, &DinoSdConfig::tiny(), 0)?;
    let predictor = Arc::new(Predictor::new(&dev, model).with_input(InputSize::fixed(56, 84)?));

    let (frames, inbox) = mpsc::channel::<(usize, Vec<image::RgbImage>)>();
    let camera = thread::spawn(move || {
        for i in 0..3 {
            frames
                .send((i, views(i)))
                .expect("the depth thread is gone");
        }
    });
    let depth_model = Arc::clone(&predictor);
    let depth = thread::spawn(move || -> dino_sd::Result<usize> {
        let mut n = 0;
        for (i, v) in inbox {
            let d = depth_model.predict(&v)?;
            let (lo, hi) = range(&d);
            println!(
                "depth thread: frame {i}: {} maps, {lo:.2} .. {hi:.2} m",
                d.len()
            );
            n += 1;
        }
        Ok(n)
    });
    let planner_model = Arc::clone(&predictor);
    let planner = thread::spawn(move || planner_model.predict(&views(0)));

    camera.join().expect("camera thread panicked");
    let frames_done = depth.join().expect("depth thread panicked")?;
    let planned = planner.join().expect("planner thread panicked")?;
    // The same frame through the same model gives the same depth from either thread.
    let again = predictor.predict(&views(0))?;
    let same = planned
        .iter()
        .zip(&again)
        .all(|(a, b)| a.data == b.data && a.width == b.width && a.height == b.height);
    println!("{frames_done} frames from the camera thread; planner and main thread agree: {same}");
    if frames_done != 3 || !same {
        return Err("the threads' results differ".into());
    }
    Ok(())
}

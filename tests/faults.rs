//! Device and memory faults: a pool budget forces an out-of-memory in the middle of a training
//! step, and an injected device loss stops one. Each surfaces as an `Error` (the tensor, its size
//! and the budget named; the loss named), the last checkpoint on disk is untouched and resumes to the
//! step the failed one should have been, and after an out-of-memory the same device still does work
//! that fits. Each test makes its own device: budgets and losses must not reach other tests.

mod common;
use common::*;
use dino_sd::data::source::{InMemory, TrainSample};
use dino_sd::device::Fault;
use dino_sd::model::dinosd::{DinoSd, DinoSdConfig};
use dino_sd::train::{StepLoss, StepOutcome, TrainConfig, Trainer};
use dino_sd::{Device, Error, Tensor};
use std::path::PathBuf;

const H: usize = 28;
const W: usize = 42;

fn sample(seed: u64) -> TrainSample {
    let views = (0..6u64)
        .map(|v| {
            let px = rand_range(seed * 10 + v, H * W * 3, 0.0, 255.0);
            image::RgbImage::from_fn(W as u32, H as u32, |x, y| {
                let i = 3 * (y as usize * W + x as usize);
                image::Rgb([px[i] as u8, px[i + 1] as u8, px[i + 2] as u8])
            })
        })
        .collect();
    let gt = rand_range(seed + 99, 6 * H * W, 2.0, 40.0);
    TrainSample {
        views,
        gt,
        gt_h: H,
        gt_w: W,
    }
}

fn trainer(dev: &Device) -> Trainer {
    let cfg = TrainConfig {
        model: DinoSdConfig::tiny(),
        steps: 10,
        seed: 3,
        ..TrainConfig::default()
    };
    let model = DinoSd::fresh(dev, &cfg.model, 1).unwrap();
    Trainer::new(dev, cfg, model).unwrap()
}

fn applied(o: StepOutcome) -> StepLoss {
    match o {
        StepOutcome::Applied(l) => l,
        StepOutcome::Skipped => panic!("unexpected skipped step"),
    }
}

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("dino-sd-faults-{}-{name}", std::process::id()))
}

/// A trainer one step in, its checkpoint on disk (and the bytes of it), and the loss of the step
/// after it computed from that checkpoint on a device of its own.
fn one_step_in(dev: &Device, data: &InMemory, name: &str) -> (Trainer, PathBuf, Vec<u8>, StepLoss) {
    let mut tr = trainer(dev);
    applied(tr.step(data).unwrap());
    let ckpt = tmp(name);
    tr.save(&ckpt).unwrap();
    let bytes = std::fs::read(&ckpt).unwrap();
    let other = Device::new().unwrap();
    let want = applied(Trainer::resume(&other, &ckpt).unwrap().step(data).unwrap());
    (tr, ckpt, bytes, want)
}

#[test]
fn a_pool_budget_turns_an_oversized_step_into_an_error_and_loses_nothing() {
    let Some(_) = dev() else { return };
    let dev = Device::new().unwrap();
    let data = InMemory(vec![sample(1), sample(2)]);
    let (mut tr, ckpt, saved, want) = one_step_in(&dev, &data, "oom.safetensors");

    // Parameters, gradients and moments fit; the step's activations do not.
    dev.trim_pool();
    let budget = dev.pool_stats().allocated_bytes + (1 << 20);
    dev.set_pool_budget(Some(budget));
    let e = tr.step(&data).unwrap_err();
    let msg = e.to_string();
    match &e {
        Error::OutOfMemory {
            name,
            bytes,
            budget: b,
            ..
        } => {
            assert!(!name.is_empty() && msg.contains(name.as_str()), "{msg}");
            assert!(*bytes > 0 && msg.contains(&bytes.to_string()), "{msg}");
            assert_eq!(*b, budget);
        }
        other => panic!("expected an out-of-memory error, got {other}"),
    }
    println!("{msg}");
    assert!(msg.contains("DINO_SD_POOL_BUDGET_MIB"), "{msg}");
    assert!(dev.pool_stats().allocated_bytes <= budget);
    assert_eq!(tr.steps_taken(), 1, "a failed step must not count");
    assert_eq!(
        std::fs::read(&ckpt).unwrap(),
        saved,
        "the checkpoint changed"
    );

    // Work that fits still runs on the same device, under the budget.
    let x = Tensor::from_slice(&dev, &[1.0, 2.0, 3.0, 4.0], &[4]).unwrap();
    assert_eq!(x.add(&x).to_vec().unwrap(), [2.0, 4.0, 6.0, 8.0]);

    // Lifted, the same trainer takes the step it failed, as the checkpoint does.
    dev.set_pool_budget(None);
    let got = applied(tr.step(&data).unwrap());
    assert_eq!(tr.steps_taken(), 2);
    assert!(
        (got.total - want.total).abs() <= 1e-6 * want.total.abs(),
        "after the failed step the loss is {}, from the checkpoint {}",
        got.total,
        want.total
    );
    let _ = std::fs::remove_file(&ckpt);
}

#[test]
fn a_lost_device_stops_the_step_and_the_last_checkpoint_resumes() {
    let Some(_) = dev() else { return };
    let dev = Device::new().unwrap();
    let data = InMemory(vec![sample(3), sample(4)]);
    let (mut tr, ckpt, saved, want) = one_step_in(&dev, &data, "lost.safetensors");

    dev.inject_fault(Fault::LoseDevice {
        after_dispatches: 40,
    });
    let e = tr.step(&data).unwrap_err();
    assert!(
        matches!(&e, Error::DeviceLost { reason } if reason.contains("simulated")),
        "expected the injected device loss, got {e}"
    );
    // From then on the device refuses work with the same error, and nothing panics.
    let again = Tensor::from_slice(&dev, &[1.0], &[1]).and_then(|t| t.add(&t).to_vec());
    assert!(matches!(again, Err(Error::DeviceLost { .. })), "{again:?}");
    // Saving over the last checkpoint fails (its values cannot be read back) and leaves it whole.
    assert!(tr.save(&ckpt).is_err());
    assert_eq!(
        std::fs::read(&ckpt).unwrap(),
        saved,
        "the checkpoint changed"
    );

    let fresh = Device::new().unwrap();
    let got = applied(Trainer::resume(&fresh, &ckpt).unwrap().step(&data).unwrap());
    assert_eq!(got.total, want.total);
    let _ = std::fs::remove_file(&ckpt);
}

/// The budget's environment setting is checked when a device is made: a bad value names the
/// variable, a good one reaches `pool_budget`.
#[test]
fn the_budget_variable_is_read_and_checked() {
    let Some(_) = dev() else { return };
    let run = |value: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_dino-sd"))
            .arg("info")
            .env("DINO_SD_POOL_BUDGET_MIB", value)
            .output()
            .unwrap()
    };
    let bad = run("lots");
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("DINO_SD_POOL_BUDGET_MIB=\"lots\""), "{err}");
    let good = run("512");
    assert!(
        good.status.success(),
        "{}",
        String::from_utf8_lossy(&good.stderr)
    );
    let out = String::from_utf8_lossy(&good.stdout);
    assert!(out.contains("pool budget: 512 MiB"), "{out}");
}

//! Losses, AdamW and the learning-rate schedule against PyTorch (tools/gen_train_golden.py,
//! torch 2.15.0): values and gradients.

mod common;
use common::*;
use dino_sd::loss::{augmix_jsd, silog, smooth_loss, SilogForm};
use dino_sd::nn::optim::{cosine_warm_restarts, AdamW, AdamWConfig};
use dino_sd::Tensor;
use safetensors::SafeTensors;

fn fixture() -> Vec<u8> {
    std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/train_torch.safetensors"
    ))
    .expect("regenerate with tools/gen_train_golden.py")
}

fn get(st: &SafeTensors, k: &str) -> (Vec<f32>, Vec<usize>) {
    let t = st.tensor(k).unwrap_or_else(|e| panic!("{k}: {e}"));
    (bytemuck::pod_collect_to_vec(t.data()), t.shape().to_vec())
}

fn tensor(dev: &dino_sd::Device, st: &SafeTensors, k: &str) -> Tensor {
    let (v, s) = get(st, k);
    Tensor::from_slice(dev, &v, &s).unwrap()
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

#[test]
fn silog_both_forms_and_gradients() {
    let Some(dev) = dev() else { return };
    let bytes = fixture();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let gt = tensor(dev, &st, "silog.gt");
    for (name, form) in [("paper", SilogForm::PAPER), ("code", SilogForm::REFERENCE)] {
        let pred = tensor(dev, &st, "silog.pred").requires_grad();
        let loss = silog(&pred, &gt, 0.1, 80.0, form).unwrap();
        loss.backward().unwrap();
        assert_close(
            &format!("silog {name}"),
            &[loss.item().unwrap()],
            &f64s(&get(&st, &format!("silog.{name}.loss")).0),
            Tol::ACCUM,
        );
        assert_close(
            &format!("silog {name} grad"),
            &pred.grad().unwrap().to_vec().unwrap(),
            &f64s(&get(&st, &format!("silog.{name}.grad")).0),
            Tol {
                abs: 1e-7,
                rel: 1e-3,
            },
        );
    }
}

#[test]
fn smoothness_and_gradient() {
    let Some(dev) = dev() else { return };
    let bytes = fixture();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let disp = tensor(dev, &st, "smooth.disp").requires_grad();
    let loss = smooth_loss(&disp, &tensor(dev, &st, "smooth.img"));
    loss.backward().unwrap();
    assert_close(
        "smooth",
        &[loss.item().unwrap()],
        &f64s(&get(&st, "smooth.loss").0),
        Tol::ACCUM,
    );
    assert_close(
        "smooth grad",
        &disp.grad().unwrap().to_vec().unwrap(),
        &f64s(&get(&st, "smooth.grad").0),
        Tol {
            abs: 1e-6,
            rel: 1e-3,
        },
    );
}

#[test]
fn augmix_jsd_and_gradients() {
    let Some(dev) = dev() else { return };
    let bytes = fixture();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let d: Vec<Tensor> = (0..3)
        .map(|k| tensor(dev, &st, &format!("jsd.d{k}")).requires_grad())
        .collect();
    let loss = augmix_jsd([&d[0], &d[1], &d[2]]);
    loss.backward().unwrap();
    assert_close(
        "jsd",
        &[loss.item().unwrap()],
        &f64s(&get(&st, "jsd.loss").0),
        Tol {
            abs: 1e-6,
            rel: 1e-3,
        },
    );
    for k in 0..3 {
        assert_close(
            &format!("jsd grad {k}"),
            &d[k].grad().unwrap().to_vec().unwrap(),
            &f64s(&get(&st, &format!("jsd.grad{k}")).0),
            Tol {
                abs: 1e-6,
                rel: 1e-3,
            },
        );
    }
}

#[test]
fn adamw_matches_torch_over_three_steps() {
    let Some(dev) = dev() else { return };
    let bytes = fixture();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let p0 = tensor(dev, &st, "adamw.p0");
    let p1 = tensor(dev, &st, "adamw.p1");
    let mut opt = AdamW::new(
        vec![(0, "p0".into(), p0.clone()), (1, "p1".into(), p1.clone())],
        vec![5e-3, 2e-2],
        AdamWConfig::default(),
    )
    .unwrap();
    for s in 0..3 {
        p0.set_grad(Some(tensor(dev, &st, &format!("adamw.g0.{s}"))));
        p1.set_grad(Some(tensor(dev, &st, &format!("adamw.g1.{s}"))));
        opt.step(&[5e-3, 2e-2]).unwrap();
        assert_close(
            &format!("adamw p0 step {s}"),
            &p0.to_vec().unwrap(),
            &f64s(&get(&st, &format!("adamw.p0.{s}")).0),
            Tol {
                abs: 1e-6,
                rel: 1e-5,
            },
        );
        assert_close(
            &format!("adamw p1 step {s}"),
            &p1.to_vec().unwrap(),
            &f64s(&get(&st, &format!("adamw.p1.{s}")).0),
            Tol {
                abs: 1e-6,
                rel: 1e-5,
            },
        );
    }
}

#[test]
fn cosine_warm_restarts_matches_torch() {
    let bytes = fixture();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let want = get(&st, "sched.lr").0;
    let got: Vec<f32> = (0..want.len() as u64)
        .map(|t| cosine_warm_restarts(1e-3, 1e-6, 3, 2, t))
        .collect();
    assert_close(
        "CosineAnnealingWarmRestarts",
        &got,
        &f64s(&want),
        Tol {
            abs: 1e-9,
            rel: 1e-5,
        },
    );
}

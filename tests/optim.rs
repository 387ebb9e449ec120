//! The optimizer's kernels over many tensors per dispatch (shaders/optim.wgsl): AdamW against a
//! plain f64 loop written from torch.optim.AdamW's update, and the non-finite gradient check,
//! each with six tensors per dispatch and with one.

mod common;
use common::*;
use dino_sd::nn::optim::{AdamW, AdamWConfig};
use dino_sd::Tensor;

/// Held by the tests that switch the device's optimizer slots, so each runs the width it names.
static SLOTS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn widths(dev: &dino_sd::Device) -> Vec<usize> {
    let mut w = vec![1];
    if dev.limits().max_storage_buffers_per_shader_stage >= 25 {
        w.push(6);
    }
    w
}

#[test]
fn adamw_over_many_parameters_matches_a_loop_at_both_widths() {
    let Some(dev) = dev() else { return };
    let _slots = SLOTS.lock().unwrap_or_else(|e| e.into_inner());
    let default = dev.optimizer_slots();
    // Thirteen parameters (three dispatches of six), three groups, one without a gradient and
    // one whose gradient is a view at an offset into a larger buffer.
    let sizes = [3, 320, 1, 130, 49, 4, 200, 6, 33, 17, 64, 5, 1000];
    let lrs = [1e-2f32, 3e-3, 0.1];
    let cfg = AdamWConfig::default();
    let (b1, b2) = (cfg.betas.0 as f64, cfg.betas.1 as f64);
    let (eps, wd) = (cfg.eps as f64, cfg.weight_decay as f64);
    for width in widths(dev) {
        dev.set_optimizer_slots(width);
        let init: Vec<Vec<f32>> = sizes
            .iter()
            .enumerate()
            .map(|(i, &n)| rand_vec(700 + i as u64, n))
            .collect();
        let params: Vec<Tensor> = init
            .iter()
            .map(|v| Tensor::from_slice(dev, v, &[v.len()]).unwrap())
            .collect();
        let named = params
            .iter()
            .enumerate()
            .map(|(i, p)| (i % 3, format!("p{i}"), p.clone()))
            .collect();
        let mut opt = AdamW::new(named, lrs.to_vec(), cfg).unwrap();
        let mut want: Vec<Vec<f64>> = init
            .iter()
            .map(|v| v.iter().map(|&x| x as f64).collect())
            .collect();
        let mut m: Vec<Vec<f64>> = sizes.iter().map(|&n| vec![0.0; n]).collect();
        let mut v = m.clone();
        for step in 1..=3i32 {
            let (bc1, bc2) = (1.0 - b1.powi(step), 1.0 - b2.powi(step));
            for (i, p) in params.iter().enumerate() {
                if i == 4 {
                    continue; // no gradient: left alone, moments too
                }
                let n = sizes[i];
                let g = rand_vec(900 + 31 * step as u64 + i as u64, n + 7);
                let gt = Tensor::from_slice(dev, &g, &[n + 7]).unwrap();
                // Parameter 2 takes its gradient from 7 elements into a larger buffer.
                let (gt, g) = match i {
                    2 => (gt.slice(0, 7, 7 + n), &g[7..]),
                    _ => (gt.slice(0, 0, n), &g[..n]),
                };
                p.set_grad(Some(gt));
                let lr = lrs[i % 3] as f64;
                for e in 0..n {
                    let gi = g[e] as f64;
                    m[i][e] = b1 * m[i][e] + (1.0 - b1) * gi;
                    v[i][e] = b2 * v[i][e] + (1.0 - b2) * gi * gi;
                    let w = want[i][e] * (1.0 - lr * wd);
                    want[i][e] = w - lr / bc1 * m[i][e] / ((v[i][e] / bc2).sqrt() + eps);
                }
            }
            opt.step(&lrs).unwrap();
            opt.zero_grad();
            for (i, p) in params.iter().enumerate() {
                assert_close(
                    &format!(
                        "AdamW parameter {i} ({} elements) step {step}, {width} per dispatch",
                        sizes[i]
                    ),
                    &p.to_vec().unwrap(),
                    &want[i],
                    Tol {
                        abs: 1e-6,
                        rel: 1e-5,
                    },
                );
            }
        }
        for (i, s) in opt.states().iter().enumerate() {
            let got_m = s.m().to_vec().unwrap();
            assert_close(
                &format!("first moment {i}"),
                &got_m,
                &m[i],
                Tol {
                    abs: 1e-6,
                    rel: 1e-5,
                },
            );
        }
    }
    dev.set_optimizer_slots(default);
}

#[test]
fn the_gradient_check_finds_one_bad_element_among_many_tensors() {
    let Some(dev) = dev() else { return };
    let _slots = SLOTS.lock().unwrap_or_else(|e| e.into_inner());
    let default = dev.optimizer_slots();
    let sizes = [5, 64, 1, 300, 9, 12, 40, 3, 77];
    for width in widths(dev) {
        dev.set_optimizer_slots(width);
        // Each tensor a view 3 elements into a buffer of its own, after a NaN the check must not
        // see.
        let make = |bad: Option<(usize, usize, f32)>| -> Vec<Tensor> {
            sizes
                .iter()
                .enumerate()
                .map(|(i, &n)| {
                    let mut v = rand_vec(40 + i as u64, n + 3);
                    v[0] = f32::NAN;
                    if let Some((t, e, x)) = bad {
                        if t == i {
                            v[3 + e] = x;
                        }
                    }
                    Tensor::from_slice(dev, &v, &[n + 3])
                        .unwrap()
                        .slice(0, 3, 3 + n)
                })
                .collect()
        };
        let what = |case: &str| format!("{case}, {width} tensors per dispatch");
        assert!(
            dino_sd::all_finite(&make(None)).unwrap(),
            "{}",
            what("all finite")
        );
        // A bad element in every tensor (every slot of both dispatches) in turn, at its first
        // or its last element.
        let bad = sizes.iter().enumerate().map(|(t, &n)| match t % 3 {
            0 => (t, n - 1, f32::NAN),
            1 => (t, 0, f32::INFINITY),
            _ => (t, n / 2, f32::NEG_INFINITY),
        });
        for (t, e, x) in bad {
            assert!(
                !dino_sd::all_finite(&make(Some((t, e, x)))).unwrap(),
                "{}",
                what(&format!("{x} at element {e} of tensor {t}"))
            );
        }
    }
    dev.set_optimizer_slots(default);
}

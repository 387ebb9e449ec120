//! Tensors across threads: one pending graph realized by several threads at once, graphs built by
//! several threads over shared parameters, and backward passes on several threads, each equal to a
//! host loop. `Predictor` across threads is tested in infer.rs, the worker-thread example in demo.rs.

mod common;
use common::*;
use dino_sd::Tensor;
use std::sync::{Arc, Barrier};

const N: usize = 64 * 37;

/// `f` on `threads` threads released together; their results in thread order.
fn at_once<T: Send + 'static>(
    threads: usize,
    f: impl Fn(usize) -> T + Send + Sync + 'static,
) -> Vec<T> {
    let start = Arc::new(Barrier::new(threads));
    let f = Arc::new(f);
    let handles: Vec<_> = (0..threads)
        .map(|i| {
            let (start, f) = (start.clone(), f.clone());
            std::thread::spawn(move || {
                start.wait();
                f(i)
            })
        })
        .collect();
    handles.into_iter().map(|h| h.join().unwrap()).collect()
}

fn assert_close(got: &[f32], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (*g as f64 - w).abs() <= 1e-5 * (1.0 + w.abs()),
            "{what}: element {i} is {g}, the loop gives {w}"
        );
    }
}

/// A chain of pending nodes shared by four threads that all realize it at the same moment: each
/// reads the loop's values (no node is computed twice into different buffers or read unwritten).
#[test]
fn one_pending_graph_realized_by_four_threads() {
    let dev = dev().expect("thread tests need a GPU adapter");
    let a = rand_vec(1, N);
    let b = rand_vec(2, N);
    for round in 0..3 {
        let x = Tensor::from_slice(dev, &a, &[N]).unwrap();
        let y = Tensor::from_slice(dev, &b, &[N]).unwrap();
        let mut z = x.mul(&y).add(&x);
        for k in 0..6 {
            z = z.relu().scale(0.5 + k as f32).sub(&y);
        }
        let want: Vec<f64> = a
            .iter()
            .zip(&b)
            .map(|(&x, &y)| {
                let (x, y) = (x as f64, y as f64);
                let mut z = x * y + x;
                for k in 0..6 {
                    z = z.max(0.0) * (0.5 + k as f64) - y;
                }
                z
            })
            .collect();
        let z = Arc::new(z);
        let got = at_once(4, {
            let z = z.clone();
            move |_| z.to_vec().unwrap()
        });
        for (t, g) in got.iter().enumerate() {
            assert_close(g, &want, &format!("round {round}, thread {t}"));
        }
    }
}

/// Four threads each build their own graph over the same realized parameter and read it back, and
/// four threads each run a backward pass over their own leaf: values and gradients match loops, and
/// a `no_grad` region on one thread does not stop another from recording.
#[test]
fn graphs_and_backward_passes_on_several_threads() {
    let dev = dev().expect("thread tests need a GPU adapter");
    let w = rand_vec(3, N);
    let shared = Arc::new(Tensor::from_slice(dev, &w, &[N]).unwrap());
    let got = at_once(4, {
        let shared = shared.clone();
        move |t| {
            let _g = (t % 2 == 0).then(dino_sd::no_grad);
            shared
                .scale(t as f32 + 1.0)
                .add_scalar(t as f32)
                .to_vec()
                .unwrap()
        }
    });
    for (t, g) in got.iter().enumerate() {
        let want: Vec<f64> = w
            .iter()
            .map(|&v| v as f64 * (t as f64 + 1.0) + t as f64)
            .collect();
        assert_close(g, &want, &format!("thread {t}'s graph"));
    }

    let grads = at_once(4, move |t| {
        let dev = common::dev().unwrap();
        // Even threads hold a no_grad guard outside the recorded region, to show it is per thread.
        let _outer = (t % 2 == 0).then(dino_sd::no_grad);
        let _record = dino_sd::tensor::enable_grad();
        let x = Tensor::from_slice(dev, &rand_vec(10 + t as u64, N), &[N])
            .unwrap()
            .requires_grad();
        // loss = sum((t+1) * x^2): d/dx = 2 (t+1) x.
        let loss = x.mul(&x).scale(t as f32 + 1.0).sum_all();
        let g = loss.backward().unwrap();
        g.get(&x).unwrap().to_vec().unwrap()
    });
    for (t, g) in grads.iter().enumerate() {
        let want: Vec<f64> = rand_vec(10 + t as u64, N)
            .iter()
            .map(|&v| 2.0 * (t as f64 + 1.0) * v as f64)
            .collect();
        assert_close(g, &want, &format!("thread {t}'s gradient"));
    }
}

//! The kernels' subgroup-free paths (taken on adapters without subgroups): the same checks as the
//! main kernel tests on a device created with subgroups disabled. Its own binary, so its device
//! does not replace the shared one.

mod common;
use common::*;
use dino_sd::{Device, Tensor};
use std::sync::OnceLock;

fn plain_dev() -> Option<&'static Device> {
    static D: OnceLock<Option<Device>> = OnceLock::new();
    D.get_or_init(|| {
        dev()?;
        let d = Device::with_options(
            std::env::var("DINO_SD_ADAPTER")
                .ok()
                .as_deref()
                .filter(|s| !s.is_empty()),
            true,
        )
        .unwrap();
        assert!(!d.caps().subgroups);
        Some(d)
    })
    .as_ref()
}

#[test]
fn matmul_without_subgroups() {
    let Some(dev) = plain_dev() else { return };
    for (m, k, n) in [(37, 29, 45), (64, 64, 64), (33, 128, 20)] {
        let a = Host::new(&rand_vec(1, m * k), &[m, k]);
        let b = Host::new(&rand_vec(2, k * n), &[k, n]);
        let got = upload(dev, &a).matmul(&upload(dev, &b)).to_vec().unwrap();
        let want = Host::from_fn(&[m, n], |c| {
            (0..k).map(|l| a.get(&[c[0], l]) * b.get(&[l, c[1]])).sum()
        });
        assert_close(&format!("matmul {m}x{k}x{n}"), &got, &want.data, Tol::ACCUM);
    }
}

#[test]
fn attention_without_subgroups() {
    let Some(dev) = plain_dev() else { return };
    for (b, nq, nk, d) in [(2, 7, 7, 64), (2, 197, 197, 64), (3, 13, 29, 32)] {
        let q = Host::new(&rand_vec(3, b * nq * d), &[b, nq, d]).map(|x| 2.0 * x);
        let k = Host::new(&rand_vec(4, b * nk * d), &[b, nk, d]);
        let v = Host::new(&rand_vec(5, b * nk * d), &[b, nk, d]);
        let scale = 1.0 / (d as f64).sqrt();
        let got = upload(dev, &q)
            .attention(&upload(dev, &k), &upload(dev, &v), scale as f32)
            .to_vec()
            .unwrap();
        // Reference through the composed path on the CPU.
        let want = Host::from_fn(&[b, nq, d], |c| {
            let s: Vec<f64> = (0..nk)
                .map(|j| {
                    (0..d)
                        .map(|e| q.get(&[c[0], c[1], e]) * k.get(&[c[0], j, e]))
                        .sum::<f64>()
                        * scale
                })
                .collect();
            let m = s.iter().cloned().fold(f64::MIN, f64::max);
            let z: f64 = s.iter().map(|x| (x - m).exp()).sum();
            (0..nk)
                .map(|j| (s[j] - m).exp() / z * v.get(&[c[0], j, c[2]]))
                .sum()
        });
        assert_close(
            &format!("attention b{b} nq{nq} nk{nk} d{d}"),
            &got,
            &want.data,
            Tol::ACCUM,
        );
    }
    let t = Tensor::zeros(dev, &[1, 4, 8]).unwrap();
    assert_eq!(t.attention(&t, &t, 1.0).shape(), [1, 4, 8]);
}

/// `dino-sd selfcheck --all`: every kernel variant and backward rule, with both kernel shapes
/// (CPU and GPU adapters'), with and without subgroups.
#[test]
fn selfcheck_all_passes() {
    if dev().is_none() {
        return;
    }
    let out = dino_sd_output(&["selfcheck", "--all"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let checks: Vec<&str> = stdout.lines().filter(|l| l.starts_with("check ")).collect();
    let failed: Vec<&&str> = checks.iter().filter(|l| !l.ends_with(" ok")).collect();
    assert!(
        checks.len() > 100,
        "only {} checks:\n{stdout}",
        checks.len()
    );
    assert!(failed.is_empty(), "failed: {failed:#?}");
    assert!(
        checks
            .iter()
            .any(|l| l.contains("attention") && l.contains(" shapes)")),
        "no attention check with the other kernel shapes:\n{stdout}"
    );
    assert!(
        out.status.success(),
        "selfcheck --all failed:\n{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

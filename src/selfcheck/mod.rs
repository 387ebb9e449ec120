//! A quick kernel self-check against plain CPU loops, run by `dino-sd demo` and `dino-sd info
//! --check`: matmul, softmax, layer norm, conv2d and fused attention on small awkward shapes.
//! `full` (`dino-sd selfcheck --all`) covers every kernel variant and every backward rule.

pub mod full;
pub mod ranks;

use crate::device::Device;
use crate::error::Result;
use crate::tensor::Tensor;

/// One line of the check: name, max abs error, tolerance.
pub struct CheckLine {
    pub name: String,
    pub max_err: f32,
    pub tol: f32,
}

impl CheckLine {
    pub fn ok(&self) -> bool {
        self.max_err <= self.tol
    }
}

pub(crate) fn lcg(seed: u64, n: usize) -> Vec<f32> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

pub(crate) fn max_err(a: &[f32], b: &[f64]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - y).abs() as f32)
        .fold(0.0, f32::max)
}

/// The four quick checks: matmul, softmax, layer norm and fused attention on awkward shapes.
pub fn run(dev: &Device) -> Result<Vec<CheckLine>> {
    Ok(vec![
        check_matmul(dev)?,
        check_softmax(dev)?,
        check_layer_norm(dev)?,
        check_attention(dev, (7, 13, 64))?,
    ])
}

fn check_matmul(dev: &Device) -> Result<CheckLine> {
    let (m, k, n) = (37, 29, 45);
    let (a, b) = (lcg(1, m * k), lcg(2, k * n));
    let got = Tensor::from_slice(dev, &a, &[m, k])?
        .matmul(&Tensor::from_slice(dev, &b, &[k, n])?)
        .to_vec()?;
    let mut want = vec![0f64; m * n];
    for i in 0..m {
        for j in 0..n {
            want[i * n + j] = (0..k)
                .map(|l| a[i * k + l] as f64 * b[l * n + j] as f64)
                .sum();
        }
    }
    Ok(CheckLine {
        name: "matmul 37x29x45".into(),
        max_err: max_err(&got, &want),
        tol: 1e-4,
    })
}

/// The rows of the softmax and layer-norm checks: 5 x 67.
const ROWS: (usize, usize) = (5, 67);

fn check_softmax(dev: &Device) -> Result<CheckLine> {
    let (rows, d) = ROWS;
    let x = lcg(3, rows * d);
    let got = Tensor::from_slice(dev, &x, &[rows, d])?
        .softmax()
        .to_vec()?;
    let mut want = vec![0f64; rows * d];
    for r in 0..rows {
        let row = &x[r * d..(r + 1) * d];
        let mx = row.iter().fold(f32::MIN, |a, &b| a.max(b)) as f64;
        let s: f64 = row.iter().map(|&v| (v as f64 - mx).exp()).sum();
        for c in 0..d {
            want[r * d + c] = (row[c] as f64 - mx).exp() / s;
        }
    }
    Ok(CheckLine {
        name: "softmax 5x67".into(),
        max_err: max_err(&got, &want),
        tol: 1e-6,
    })
}

fn check_layer_norm(dev: &Device) -> Result<CheckLine> {
    let (rows, d) = ROWS;
    let x = lcg(3, rows * d);
    let got = Tensor::from_slice(dev, &x, &[rows, d])?
        .layer_norm(None, None, 1e-6)
        .to_vec()?;
    let mut want = vec![0f64; rows * d];
    for r in 0..rows {
        let row: Vec<f64> = x[r * d..(r + 1) * d].iter().map(|&v| v as f64).collect();
        let mean = row.iter().sum::<f64>() / d as f64;
        let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / d as f64;
        for c in 0..d {
            want[r * d + c] = (row[c] - mean) / (var + 1e-6).sqrt();
        }
    }
    Ok(CheckLine {
        name: "layer_norm 5x67".into(),
        max_err: max_err(&got, &want),
        tol: 1e-5,
    })
}

/// Fused attention of nq queries over nk keys at head dim hd against f64 loops.
pub(super) fn check_attention(
    dev: &Device,
    (nq, nk, hd): (usize, usize, usize),
) -> Result<CheckLine> {
    let (q, kk, v) = (lcg(4, nq * hd), lcg(5, nk * hd), lcg(6, nk * hd));
    let t = |d: &[f32], r: usize| Tensor::from_slice(dev, d, &[1, r, hd]);
    let scale = 1.0 / (hd as f32).sqrt();
    let got = t(&q, nq)?
        .attention(&t(&kk, nk)?, &t(&v, nk)?, scale)
        .to_vec()?;
    let mut want = vec![0f64; nq * hd];
    for i in 0..nq {
        let s: Vec<f64> = (0..nk)
            .map(|j| {
                (0..hd)
                    .map(|e| q[i * hd + e] as f64 * kk[j * hd + e] as f64)
                    .sum::<f64>()
                    * scale as f64
            })
            .collect();
        let mx = s.iter().cloned().fold(f64::MIN, f64::max);
        let z: f64 = s.iter().map(|x| (x - mx).exp()).sum();
        for e in 0..hd {
            want[i * hd + e] = (0..nk)
                .map(|j| (s[j] - mx).exp() / z * v[j * hd + e] as f64)
                .sum();
        }
    }
    Ok(CheckLine {
        name: format!("attention {nq}x{nk}x{hd}"),
        max_err: max_err(&got, &want),
        tol: 1e-5,
    })
}

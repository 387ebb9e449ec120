//! `dino-sd selfcheck --ranks` under `mpirun`: the exchanges of a data-parallel group against one
//! device's arithmetic. Every rank builds the whole batch from fixed seeds, computes its share on
//! the group's device and the whole batch on a device of its own (a group of one), and compares:
//! the all-reduce against the host sum, and BatchNorm over the group (SyncBN) forward and
//! backward against BatchNorm over the whole batch.

use super::{lcg, max_err, CheckLine};
use crate::device::Device;
use crate::error::Result;
use crate::tensor::Tensor;

/// `group`: this rank's device in the job's group; `solo`: a device outside any group.
pub fn run(group: &Device, solo: &Device) -> Result<Vec<CheckLine>> {
    let comm = group.collective();
    let (rank, size) = (comm.rank(), comm.size());
    let mut out = Vec::new();

    // The all-reduce of 1000 values: rank r contributes lcg(100 + r).
    let n = 1000;
    let got = Tensor::from_slice(group, &lcg(100 + rank as u64, n), &[n])?
        .all_reduce()
        .to_vec()?;
    let mut want = vec![0f64; n];
    for r in 0..size {
        for (w, v) in want.iter_mut().zip(lcg(100 + r as u64, n)) {
            *w += v as f64;
        }
    }
    out.push(CheckLine {
        name: format!("rank {rank}: all_reduce over {size} ranks [{n}]"),
        max_err: max_err(&got, &want),
        tol: 1e-5,
    });

    // BatchNorm in training mode: rank r holds views [r*b, (r+1)*b) of the whole batch.
    let (b, c, h, w) = (2, 5, 3, 7);
    let per = b * c * h * w;
    let x_all = lcg(7, size * per);
    let up_all = lcg(8, size * per); // the loss is sum(y * up), so dL/dy = up
    let (gamma, beta) = (lcg(9, c), lcg(10, c));
    let mine = rank * per..(rank + 1) * per;

    let bn = |dev: &Device, x: &[f32], up: &[f32], views: usize| -> Result<[Vec<f32>; 6]> {
        let x = Tensor::from_slice(dev, x, &[views, c, h, w])?.requires_grad();
        let g = Tensor::from_slice(dev, &gamma, &[c])?.requires_grad();
        let bt = Tensor::from_slice(dev, &beta, &[c])?.requires_grad();
        let (y, mean, var) = x.batch_norm(&g, &bt, None, 1e-5);
        let up = Tensor::from_slice(dev, up, &[views, c, h, w])?;
        y.mul(&up).sum_all().backward()?;
        let grad = |t: &Tensor| t.grad().expect("a gradient").to_vec();
        Ok([
            y.to_vec()?,
            mean.to_vec()?,
            var.to_vec()?,
            grad(&x)?,
            grad(&g)?,
            grad(&bt)?,
        ])
    };
    let [y, mean, var, dx, dg, db] = bn(group, &x_all[mine.clone()], &up_all[mine.clone()], b)?;
    // The parameters' gradients are per-rank shares, summed as training sums them.
    let (mut dg, mut db) = (dg, db);
    comm.all_reduce_sum("the selfcheck's BatchNorm gradients", &mut dg)?;
    comm.all_reduce_sum("the selfcheck's BatchNorm gradients", &mut db)?;
    let whole = bn(solo, &x_all, &up_all, size * b)?;
    let f64s = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
    let cases: [(&str, &[f32], Vec<f64>, f32); 6] = [
        ("output", &y, f64s(&whole[0][mine.clone()]), 1e-5),
        ("batch mean", &mean, f64s(&whole[1]), 1e-6),
        ("batch variance", &var, f64s(&whole[2]), 1e-6),
        ("input gradient", &dx, f64s(&whole[3][mine.clone()]), 1e-5),
        ("weight gradient", &dg, f64s(&whole[4]), 1e-4),
        ("bias gradient", &db, f64s(&whole[5]), 1e-4),
    ];
    for (what, got, want, tol) in cases {
        out.push(CheckLine {
            name: format!("rank {rank}: SyncBN {what} ({size} x {b} views)"),
            max_err: max_err(got, &want),
            tol,
        });
    }
    Ok(out)
}

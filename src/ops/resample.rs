//! Resampling tables with PyTorch's `F.interpolate` semantics (nearest, bilinear with align_corners
//! true or false, bicubic with A = -0.75 and clamped taps, antialiased) and the kernel that applies
//! one along an axis. A table's backward is its transpose. Shader: resample.wgsl.

use super::Operand;
use super::ResampleTable;
use crate::device::Recorder;
use crate::device::{dispatch, Params};
use crate::error::Result;
use std::sync::Arc;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interp {
    Nearest,
    Bilinear {
        align_corners: bool,
    },
    Bicubic {
        align_corners: bool,
    },
    /// `mode="bicubic", antialias=True` (align_corners False): PyTorch's separable anti-aliased
    /// filter, Keys cubic with A = -0.5 stretched by the downscale factor, weights normalised.
    BicubicAntialias,
}

/// Output size from the input: `Size` as given; `Scale` is PyTorch's `scale_factor` without
/// `recompute_scale_factor`: out = floor(in * s), and the source coordinate uses 1/s itself.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Resize {
    Size(usize, usize),
    Scale(f64, f64),
}

/// Keys cubic convolution, A = -0.75 (PyTorch `get_cubic_upsample_coefficients`).
fn cubic_weights(t: f64) -> [f64; 4] {
    const A: f64 = -0.75;
    let c1 = |x: f64| ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0;
    let c2 = |x: f64| ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A;
    [c2(t + 1.0), c1(t), c1(1.0 - t), c2(2.0 - t)]
}

/// The (index, weight) taps of each output position, PyTorch's CPU kernels in f64, and the taps
/// per position. `scale` is the user's scale factor if one was given.
pub fn table_1d(
    mode: Interp,
    in_len: usize,
    out_len: usize,
    scale: Option<f64>,
) -> (usize, Vec<(u32, f32)>) {
    let g = Axis {
        in_len,
        out_len,
        scale,
    };
    match mode {
        Interp::Nearest => (1, nearest_taps(&g)),
        Interp::Bilinear { align_corners } => (2, bilinear_taps(&g, align_corners)),
        Interp::Bicubic { align_corners } => (4, bicubic_taps(&g, align_corners)),
        Interp::BicubicAntialias => antialias_taps(&g),
    }
}

/// One axis of a resize: its lengths and the user's scale factor.
struct Axis {
    in_len: usize,
    out_len: usize,
    scale: Option<f64>,
}

impl Axis {
    /// Input positions per output position (ATen's `area_pixel_compute_scale`).
    fn ratio(&self, align_corners: bool) -> f64 {
        let (i, o) = (self.in_len as f64, self.out_len as f64);
        match (align_corners, self.scale) {
            (true, _) if self.out_len > 1 => (i - 1.0) / (o - 1.0),
            (true, _) => 0.0,
            (false, Some(s)) if s > 0.0 => 1.0 / s,
            (false, _) => i / o,
        }
    }
    /// An input index clamped into the axis.
    fn clamp(&self, i: i64) -> u32 {
        i.clamp(0, self.in_len as i64 - 1) as u32
    }
    /// The source coordinate of output `j` (ATen's `area_pixel_compute_source_index`, unclamped).
    fn source(&self, j: usize, align_corners: bool) -> f64 {
        let r = self.ratio(align_corners);
        match align_corners {
            true => r * j as f64,
            false => r * (j as f64 + 0.5) - 0.5,
        }
    }
}

/// `nearest`: floor(j * scale) in f32, clamped (ATen's `nearest_idx`).
fn nearest_taps(g: &Axis) -> Vec<(u32, f32)> {
    let r = g.ratio(false) as f32;
    (0..g.out_len)
        .map(|j| match g.out_len == g.in_len {
            true => (g.clamp(j as i64), 1.0),
            false => (g.clamp(((j as f32) * r).floor() as i64), 1.0),
        })
        .collect()
}

/// `bilinear`: the two neighbours of the source coordinate (clamped at 0 without align_corners).
fn bilinear_taps(g: &Axis, align_corners: bool) -> Vec<(u32, f32)> {
    let last = g.in_len as i64 - 1;
    let mut taps = Vec::with_capacity(2 * g.out_len);
    for j in 0..g.out_len {
        let src = match align_corners {
            true => g.source(j, true),
            false => g.source(j, false).max(0.0),
        };
        let i0 = (src.floor() as i64).min(last);
        let i1 = (i0 + 1).min(last);
        let l = src - i0 as f64;
        taps.push((g.clamp(i0), (1.0 - l) as f32));
        taps.push((g.clamp(i1), l as f32));
    }
    taps
}

/// `bicubic`: Keys A = -0.75 over four clamped taps.
fn bicubic_taps(g: &Axis, align_corners: bool) -> Vec<(u32, f32)> {
    let mut taps = Vec::with_capacity(4 * g.out_len);
    for j in 0..g.out_len {
        let src = g.source(j, align_corners);
        let i = src.floor() as i64;
        let w = cubic_weights(src - i as f64);
        for (k, wk) in w.iter().enumerate() {
            taps.push((g.clamp(i - 1 + k as i64), *wk as f32));
        }
    }
    taps
}

/// `bicubic, antialias=True` (ATen's upsample_bicubic2d_aa, `_compute_weights_aa` in
/// UpSampleKernel.cpp): Keys A = -0.5 stretched by the downscale factor, weights normalised,
/// padded to one width.
fn antialias_taps(g: &Axis) -> (usize, Vec<(u32, f32)>) {
    let scale = g.ratio(false);
    let support = if scale >= 1.0 { 2.0 * scale } else { 2.0 };
    let invscale = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
    let filter = |x: f64| {
        let a = -0.5;
        let x = x.abs();
        if x < 1.0 {
            ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
        } else if x < 2.0 {
            ((a * x - 5.0 * a) * x + 8.0 * a) * x - 4.0 * a
        } else {
            0.0
        }
    };
    let max_taps = (support.ceil() as usize) * 2 + 1;
    let mut taps = Vec::with_capacity(max_taps * g.out_len);
    for j in 0..g.out_len {
        let center = scale * (j as f64 + 0.5);
        let xmin = ((center - support + 0.5) as i64).max(0);
        let xsize = (((center + support + 0.5) as i64).min(g.in_len as i64) - xmin)
            .clamp(0, max_taps as i64);
        let w: Vec<f64> = (0..xsize)
            .map(|k| filter(((k + xmin) as f64 - center + 0.5) * invscale))
            .collect();
        let total: f64 = w.iter().sum();
        let norm = if total != 0.0 { total } else { 1.0 };
        for k in 0..max_taps {
            match w.get(k) {
                Some(wk) => taps.push(((xmin + k as i64) as u32, (wk / norm) as f32)),
                None => taps.push((0, 0.0)),
            }
        }
    }
    (max_taps, taps)
}

impl ResampleTable {
    /// The table, uploaded now, with its transposed table for the backward pass when `backward`
    /// (a resample that records a gradient needs it): both are uploaded here, so the backward
    /// pass needs no upload that could fail.
    pub fn new(
        dev: &crate::device::Device,
        in_len: usize,
        out_len: usize,
        taps: usize,
        host: Vec<(u32, f32)>,
        backward: bool,
    ) -> Result<Arc<Self>> {
        let adjoint = match backward {
            true => {
                let (adj_taps, adj_host) = transpose(in_len, out_len, taps, &host);
                Some(ResampleTable::upload(
                    dev, out_len, in_len, adj_taps, adj_host, None,
                )?)
            }
            false => None,
        };
        ResampleTable::upload(dev, in_len, out_len, taps, host, adjoint)
    }

    fn upload(
        dev: &crate::device::Device,
        in_len: usize,
        out_len: usize,
        taps: usize,
        host: Vec<(u32, f32)>,
        adjoint: Option<Arc<ResampleTable>>,
    ) -> Result<Arc<Self>> {
        let flat: Vec<f32> = host.iter().flat_map(|&(i, w)| [i as f32, w]).collect();
        let table = dev.upload(&flat, &format!("resample table {out_len}x{taps}"))?;
        Ok(Arc::new(ResampleTable {
            in_len,
            out_len,
            taps,
            table,
            adjoint,
        }))
    }
}

/// The transposed taps of a table (input position i gathers every output tap that read it), padded
/// to one width: (taps, host table).
fn transpose(
    in_len: usize,
    out_len: usize,
    taps: usize,
    host: &[(u32, f32)],
) -> (usize, Vec<(u32, f32)>) {
    let mut rows: Vec<Vec<(u32, f32)>> = vec![Vec::new(); in_len];
    for j in 0..out_len {
        for t in 0..taps {
            let (i, w) = host[j * taps + t];
            if w != 0.0 {
                rows[i as usize].push((j as u32, w));
            }
        }
    }
    let width = rows.iter().map(Vec::len).max().unwrap_or(0).max(1);
    let table = rows
        .into_iter()
        .flat_map(|mut r| {
            r.resize(width, (0, 0.0));
            r
        })
        .collect();
    (width, table)
}

pub(crate) fn encode_resample(
    rec: &mut Recorder,
    axis: usize,
    t: &ResampleTable,
    x: &Operand,
    out: &wgpu::Buffer,
) -> Result<()> {
    let outer: usize = x.shape()[..axis].iter().product();
    let inner: usize = x.shape()[axis + 1..].iter().product();
    let m = outer * inner;
    if m * t.out_len == 0 {
        return Ok(());
    }
    let chunks = m.div_ceil(64 * RESAMPLE_PER_THREAD);
    let p = Params::default()
        .u(m)
        .u(t.in_len)
        .u(t.out_len)
        .u(inner)
        .u(x.layout().offset)
        .u(chunks)
        .u(64 / inner)
        .u(64 % inner);
    let defs = vec![
        ("TAPS", format!("{}u", t.taps)),
        ("PER", format!("{RESAMPLE_PER_THREAD}u")),
    ];
    dispatch(
        rec,
        "resample.wgsl",
        defs,
        p,
        &[x.buffer(), t.table.buffer()],
        out,
        (chunks * t.out_len) as u32,
    )
}

/// Positions per invocation of the resample kernel (a workgroup serves 64 x this many).
const RESAMPLE_PER_THREAD: usize = 16;

/// The resampling variants (taps per output).
pub(crate) fn variants() -> Vec<(&'static str, Vec<(&'static str, String)>)> {
    let mut v = Vec::new();
    for taps in [1, 2, 4, 7] {
        v.push((
            "resample.wgsl",
            vec![("TAPS", format!("{taps}u")), ("PER", "16u".to_string())],
        ));
    }
    v
}

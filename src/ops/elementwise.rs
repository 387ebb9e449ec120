//! Element-wise kernels: unary functions and their derivatives, binary ops over broadcast
//! strided inputs, `where`, seeded random fills, constant fills, in-place accumulation, half-size
//! packing, the non-finite check and the fused AdamW update. Shaders: elementwise.wgsl,
//! random.wgsl, store.wgsl, optim.wgsl.

use super::Operand;
use super::{BinaryOp, UnaryOp};
use crate::device::{dispatch, groups_elem, Params};
use crate::device::{Dispatch, Recorder};
use crate::error::Result;
use crate::layout::{collapse, contiguous_strides, step_digits};

/// How a FLAT4 kernel reads an input of the output's shape: (kind, inner, block), see
/// elementwise.wgsl. None when the input's layout is not one of the two patterns.
fn flat_pattern(out_shape: &[usize], t: &Operand) -> Option<[isize; 3]> {
    let l = t.layout();
    let n: usize = out_shape.iter().product();
    // The axes the input varies along must be consecutive and laid out contiguously.
    let varying: Vec<usize> = (0..out_shape.len())
        .filter(|&a| l.strides[a] != 0 && out_shape[a] > 1)
        .collect();
    let (first, last) = match (varying.first(), varying.last()) {
        (Some(&f), Some(&e)) => (f, e),
        _ => return Some([0, n.max(1) as isize, 1]), // a single value
    };
    if last - first + 1 != varying.len() {
        return None;
    }
    let mut expect = 1isize;
    for a in (first..=last).rev() {
        if l.strides[a] != expect {
            return None;
        }
        expect *= out_shape[a] as isize;
    }
    let inner: usize = out_shape[last + 1..].iter().product();
    let block: usize = out_shape[first..=last].iter().product();
    if inner == 1 && block % 4 == 0 && l.offset % 4 == 0 {
        Some([1, 1, block as isize])
    } else if inner % 4 == 0 {
        Some([0, inner as isize, block as isize])
    } else {
        None
    }
}

/// Params for up to three strided inputs over a contiguous output of `shape`, and the layout
/// define: FLAT4 when every input follows a FLAT4 pattern, else NDIM with the collapsed rank.
fn strided_params(
    shape: &[usize],
    ins: &[&Operand],
    p0: f32,
    p1: f32,
) -> (Params, (&'static str, String)) {
    let n: usize = shape.iter().product();
    let flat: Option<Vec<[isize; 3]>> = if n % 4 == 0 {
        ins.iter().map(|t| flat_pattern(shape, t)).collect()
    } else {
        None
    };
    let out_strides = contiguous_strides(shape);
    let mut sets: Vec<&[isize]> = vec![&out_strides];
    sets.extend(ins.iter().map(|t| t.layout().strides.as_slice()));
    let (cshape, cstrides) = collapse(shape, &sets).expect("collapse");
    let ndim = if flat.is_some() { 1 } else { cshape.len() };
    let mut p = Params::default().u(n).u(ndim).f(p0).f(p1).dims(&cshape);
    for k in 0..3 {
        p = match (&flat, cstrides.get(k + 1)) {
            (Some(f), Some(_)) => p.strides(&f[k]),
            (None, Some(s)) => p.strides(s),
            (_, None) => p.strides(&[]),
        };
    }
    for k in 0..3 {
        p = p.u(ins.get(k).map_or(0, |t| t.layout().offset));
    }
    p = p.dims(&step_digits(&cshape, 64));
    let layout = if flat.is_some() {
        ("FLAT4", String::new())
    } else {
        ("NDIM", format!("{}u", cshape.len()))
    };
    (p, layout)
}

/// Workgroups for `n` elements: FLAT4 invocations take vec4s.
fn layout_groups(n: usize, defs: &[(&'static str, String)]) -> u32 {
    if defs.iter().any(|(k, _)| *k == "FLAT4") {
        groups_elem(n / 4)
    } else {
        groups_elem(n)
    }
}

pub(crate) fn encode_unary(
    rec: &mut Recorder,
    u: UnaryOp,
    x: &Operand,
    out: &wgpu::Buffer,
    shape: &[usize],
) -> Result<()> {
    let (p0, p1) = u.params();
    let n: usize = shape.iter().product();
    let (p, nd) = strided_params(shape, &[x], p0, p1);
    let defs = vec![("UNARY", String::new()), ("OP", u.wgsl().0.to_string()), nd];
    let groups = layout_groups(n, &defs);
    dispatch(rec, "elementwise.wgsl", defs, p, &[x.buffer()], out, groups)
}

pub(crate) fn encode_unary_grad(
    rec: &mut Recorder,
    u: UnaryOp,
    x: &Operand,
    g: &Operand,
    out: &wgpu::Buffer,
    shape: &[usize],
) -> Result<()> {
    let (p0, p1) = u.params();
    let n: usize = shape.iter().product();
    let (p, nd) = strided_params(shape, &[x, g], p0, p1);
    let defs = vec![
        ("UNARY_GRAD", String::new()),
        ("DOP", u.wgsl().1.to_string()),
        nd,
    ];
    let groups = layout_groups(n, &defs);
    dispatch(
        rec,
        "elementwise.wgsl",
        defs,
        p,
        &[x.buffer(), g.buffer()],
        out,
        groups,
    )
}

pub(crate) fn encode_binary(
    rec: &mut Recorder,
    op: BinaryOp,
    a: &Operand,
    b: &Operand,
    out: &wgpu::Buffer,
    shape: &[usize],
) -> Result<()> {
    let n: usize = shape.iter().product();
    let (p, nd) = strided_params(shape, &[a, b], 0.0, 0.0);
    let defs = vec![("BINARY", String::new()), ("OP", op.wgsl().to_string()), nd];
    let groups = layout_groups(n, &defs);
    dispatch(
        rec,
        "elementwise.wgsl",
        defs,
        p,
        &[a.buffer(), b.buffer()],
        out,
        groups,
    )
}

pub(crate) fn encode_where(
    rec: &mut Recorder,
    x: &[Operand],
    out: &wgpu::Buffer,
    shape: &[usize],
) -> Result<()> {
    let n: usize = shape.iter().product();
    let (p, nd) = strided_params(shape, &[&x[0], &x[1], &x[2]], 0.0, 0.0);
    let bufs = [
        &x[0].buffer().clone(),
        &x[1].buffer().clone(),
        &x[2].buffer().clone(),
    ];
    let defs = vec![("WHERE", String::new()), nd];
    let groups = layout_groups(n, &defs);
    dispatch(
        rec,
        "elementwise.wgsl",
        defs,
        p,
        &[&bufs[0], &bufs[1], &bufs[2]],
        out,
        groups,
    )
}

pub(crate) fn encode_rand(
    rec: &mut Recorder,
    seed: u64,
    normal: bool,
    a: f32,
    b: f32,
    out: &wgpu::Buffer,
    shape: &[usize],
) -> Result<()> {
    let n: usize = shape.iter().product();
    let p = Params::default()
        .u(n)
        .u((seed & 0xffff_ffff) as usize)
        .u((seed >> 32) as usize)
        .f(a)
        .f(b);
    let defs = if normal {
        vec![("NORMAL", String::new())]
    } else {
        vec![]
    };
    dispatch(rec, "random.wgsl", defs, p, &[], out, groups_elem(n))
}

/// One store.wgsl kernel: `n` elements, a scalar, the source's element offset, at most one source
/// buffer, the written buffer, and the invocations' element count.
#[allow(clippy::too_many_arguments)]
fn encode_store(
    rec: &mut Recorder,
    variant: &'static str,
    n: usize,
    value: f32,
    src: Option<(&wgpu::Buffer, usize)>,
    dst: &wgpu::Buffer,
    elems: usize,
) -> Result<()> {
    let p = Params::default().u(n).f(value).u(src.map_or(0, |s| s.1));
    let reads: Vec<&wgpu::Buffer> = src.map(|s| s.0).into_iter().collect();
    dispatch(
        rec,
        "store.wgsl",
        vec![(variant, String::new())],
        p,
        &reads,
        dst,
        groups_elem(elems),
    )
}

/// `out` (contiguous, `shape`) <- `value`.
pub(crate) fn encode_fill(
    rec: &mut Recorder,
    value: f32,
    out: &wgpu::Buffer,
    shape: &[usize],
) -> Result<()> {
    let n: usize = shape.iter().product();
    encode_store(rec, "FILL", n, value, None, out, n)
}

/// `dst[0..n] += src[src_off..src_off + n]` in place (gradient accumulation into a leaf's buffer).
pub(crate) fn encode_accumulate(
    rec: &mut Recorder,
    src: &wgpu::Buffer,
    src_off: usize,
    dst: &wgpu::Buffer,
    n: usize,
) -> Result<()> {
    encode_store(rec, "ACCUMULATE", n, 0.0, Some((src, src_off)), dst, n)
}

/// PACK (`x` f32 (n) -> `out` ceil(n / 2) half pairs) or UNPACK (`x` packed -> `out` f32 (n)).
pub(crate) fn encode_half(
    rec: &mut Recorder,
    pack: bool,
    x: &Operand,
    out: &wgpu::Buffer,
    n: usize,
) -> Result<()> {
    let (variant, elems) = if pack {
        ("PACK_F16", n.div_ceil(2))
    } else {
        ("UNPACK_F16", n)
    };
    let b = x.buffer().clone();
    encode_store(
        rec,
        variant,
        n,
        0.0,
        Some((&b, x.layout().offset)),
        out,
        elems,
    )
}

/// optim.wgsl's parameter block for slots of (offset, length): the elements in all, AdamW's
/// (beta1, beta2, eps, weight_decay, bc1, bc2_sqrt), a learning rate per slot, then each slot's
/// cumulative end (unused slots end where the last one does, so no element falls in them) and
/// offset. None when the slots hold no element.
pub(crate) fn optim_params(
    slots: &[(usize, usize)],
    scalars: [f32; 6],
    lrs: [f32; 6],
) -> Option<(usize, Params)> {
    assert!(slots.len() <= 6, "optim.wgsl takes at most 6 slots");
    let n: usize = slots.iter().map(|s| s.1).sum();
    if n == 0 {
        return None;
    }
    let mut p = Params::default().u(n);
    for v in scalars.into_iter().chain(lrs) {
        p = p.f(v);
    }
    let mut end = 0;
    for i in 0..6 {
        end += slots.get(i).map_or(0, |s| s.1);
        p = p.u(end);
    }
    for i in 0..6 {
        p = p.u(slots.get(i).map_or(0, |s| s.0));
    }
    Some((n, p))
}

/// Sets `flag` (one u32 word) when any of `srcs` (buffer, offset, length) holds a NaN or an
/// infinity: one dispatch per `optimizer_slots` tensors.
pub(crate) fn encode_nonfinite(
    rec: &mut Recorder,
    dev: &crate::device::Device,
    srcs: &[(wgpu::Buffer, usize, usize)],
    flag: &wgpu::Buffer,
) -> Result<()> {
    let per = dev.optimizer_slots();
    for chunk in srcs.chunks(per) {
        let ranges: Vec<(usize, usize)> = chunk.iter().map(|&(_, off, n)| (off, n)).collect();
        let Some((n, p)) = optim_params(&ranges, [0.0; 6], [0.0; 6]) else {
            continue;
        };
        // Unused slots read the last tensor (no element falls in them).
        let reads: Vec<&wgpu::Buffer> =
            (0..per).map(|i| &chunk[i.min(chunk.len() - 1)].0).collect();
        dispatch_optim(rec, true, (n, p), reads, vec![flag])?;
    }
    Ok(())
}

/// Records one dispatch of optim.wgsl over the `n` elements of parameter block `p`: NONFINITE or
/// ADAMW, reading `reads` (one tensor per slot of the device) and updating `writes`.
pub(crate) fn dispatch_optim(
    rec: &mut Recorder,
    nonfinite: bool,
    (n, p): (usize, Params),
    reads: Vec<&wgpu::Buffer>,
    writes: Vec<&wgpu::Buffer>,
) -> Result<()> {
    let mut defines = vec![];
    if nonfinite {
        defines.push(("NONFINITE", String::new()));
    }
    if reads.len() == 1 {
        defines.push(("ONE", String::new()));
    }
    rec.dispatch(Dispatch {
        shader: "optim.wgsl",
        entry: "main",
        defines,
        params: p.0,
        textures: vec![],
        reads,
        writes,
        workgroups: groups_elem(n),
    })
}

/// The elementwise family's variants: unary ops and their gradients, binary ops, where, on both
/// layouts; random fills, the stores and AdamW.
pub(crate) fn variants() -> Vec<(&'static str, Vec<(&'static str, String)>)> {
    let flag = crate::device::shader::flags;
    use super::{BinaryOp, UnaryOp};
    let mut v = Vec::new();
    let layouts = [("NDIM", "3u"), ("FLAT4", "")];
    for (lk, lv) in layouts {
        let l = (lk, lv.to_string());
        for u in UnaryOp::ALL {
            let (f, d) = u.wgsl();
            v.push((
                "elementwise.wgsl",
                vec![("UNARY", String::new()), ("OP", f.to_string()), l.clone()],
            ));
            v.push((
                "elementwise.wgsl",
                vec![
                    ("UNARY_GRAD", String::new()),
                    ("DOP", d.to_string()),
                    l.clone(),
                ],
            ));
        }
        for b in BinaryOp::ALL {
            v.push((
                "elementwise.wgsl",
                vec![
                    ("BINARY", String::new()),
                    ("OP", b.wgsl().to_string()),
                    l.clone(),
                ],
            ));
        }
        v.push(("elementwise.wgsl", vec![("WHERE", String::new()), l]));
    }
    v.push(("random.wgsl", vec![]));
    v.push(("random.wgsl", flag(&["NORMAL"])));
    v.push(("optim.wgsl", vec![]));
    v.push(("optim.wgsl", flag(&["ONE"])));
    v.push(("optim.wgsl", flag(&["NONFINITE"])));
    v.push(("optim.wgsl", flag(&["NONFINITE", "ONE"])));
    v.push(("store.wgsl", flag(&["FILL"])));
    v.push(("store.wgsl", flag(&["ACCUMULATE"])));
    v.push(("store.wgsl", flag(&["PACK_F16"])));
    v.push(("store.wgsl", flag(&["UNPACK_F16"])));
    v
}

//! 2-D convolution, transposed convolution and the convolution weight gradient as direct kernels
//! that index the image in place (shaders/conv.wgsl): no column buffers, no splitting under the
//! binding limit (only the tensors themselves must fit it). PyTorch layouts: conv weight
//! [O, C, KH, KW]; transposed weight [C_in, C_out, KH, KW]. Groups 1, dilation 1.
//!
//! The three kernels are each other's adjoints: d conv2d / dx is conv_transpose2d with the same
//! weight and geometry, d conv_transpose2d / dx is conv2d, and both weight gradients are one
//! CONV_DW reduction over (B, OH, OW) with the roles of image and output gradient swapped. A
//! stride-1 transposed convolution (the input gradient of every stride-1 conv) runs on the CONV
//! kernel with the kernel flipped (FLIP), the register-blocked path with shared weights.

use super::Operand;
use super::{ConvGeom, Epilogue};
use crate::device::Device;
use crate::device::{dispatch_textures, groups64, Params};
use crate::device::{flat_fits, Recorder, TexLayout, TexOperand};
use crate::error::Result;

impl ConvGeom {
    /// The geometry of a convolution over an (h, w) image; panics when the kernel does not fit.
    #[track_caller]
    pub fn conv(
        (h, w): (usize, usize),
        (kh, kw): (usize, usize),
        stride: (usize, usize),
        pad: (usize, usize),
    ) -> ConvGeom {
        assert!(
            h + 2 * pad.0 >= kh && w + 2 * pad.1 >= kw,
            "conv: kernel {:?} larger than the padded input {:?}",
            (kh, kw),
            (h, w)
        );
        assert!(stride.0 > 0 && stride.1 > 0, "conv: stride {stride:?}");
        ConvGeom {
            in_h: h,
            in_w: w,
            kh,
            kw,
            stride,
            pad,
            out_h: (h + 2 * pad.0 - kh) / stride.0 + 1,
            out_w: (w + 2 * pad.1 - kw) / stride.1 + 1,
        }
    }

    /// Whether the kernel is its stride, larger than 1x1, without padding: every tap of every
    /// output reads its own input pixel (a patch embedding, or its transpose).
    pub(crate) fn disjoint(&self) -> bool {
        (self.kh, self.kw) == self.stride && self.pad == (0, 0) && self.kh * self.kw > 1
    }
}

/// Output channels per thread of the CONV and CONV_DW kernels for `o` channels on `t`'s device: 8,
/// or with shared subgroup loads 16 (OBW) and, on CPU adapters where registers are memory, 32
/// (OB32). A GPU's register file (255 per thread) holds the 16-channel block without spilling.
pub(crate) fn out_block(dev: &Device, o: usize) -> usize {
    match (shared_subgroups(dev), o) {
        (true, o) if o >= 32 && dev.cpu_shapes() => 32,
        (true, o) if o >= 16 => 16,
        _ => 8,
    }
}

/// Whether the kernels can share loads across a subgroup (SGW): subgroups of 8 to 64 lanes (a
/// subgroup never spans two 64-invocation workgroups).
fn shared_subgroups(dev: &crate::device::Device) -> bool {
    let caps = dev.caps();
    caps.subgroups && caps.subgroup_min_size >= 8 && caps.subgroup_max_size <= 64
}

/// Which kernel of conv.wgsl.
pub(crate) enum Kind {
    Conv,
    Transposed,
    /// With the number of partial sums.
    GradWeight(usize),
}

/// Records one convolution kernel: inputs as the `Op` variant lists them.
pub(crate) fn encode(
    rec: &mut Recorder,
    kind: Kind,
    g: &ConvGeom,
    (bias, epi): (bool, Epilogue),
    x: &[Operand],
    out: &wgpu::Buffer,
) -> Result<()> {
    let (img, second) = (&x[0], &x[1]);
    let b = img.dim(0);
    let c = img.dim(1);
    // A stride-1 transposed convolution is a convolution with the flipped kernel (FLIP).
    let flip =
        matches!(kind, Kind::Transposed) && g.stride == (1, 1) && g.pad.0 < g.kh && g.pad.1 < g.kw;
    let sgw = (!matches!(kind, Kind::Transposed) || flip) && shared_subgroups(rec.device());
    // With SGW the threads of one block are whole subgroups: a count rounded up to the largest.
    let sg_max = rec.device().caps().subgroup_max_size.max(1) as usize;
    let whole = |n: usize| if sgw { n.div_ceil(sg_max) * sg_max } else { n };
    // FLIP: the image is the transposed convolution's input (out_h x out_w of `g`) and the result
    // its output (in_h x in_w), with padding K-1-P.
    let (h, w, oh, ow, ph, pw) = match flip {
        true => (
            g.out_h,
            g.out_w,
            g.in_h,
            g.in_w,
            g.kh - 1 - g.pad.0,
            g.kw - 1 - g.pad.1,
        ),
        false => (g.in_h, g.in_w, g.out_h, g.out_w, g.pad.0, g.pad.1),
    };
    let conv_o = match flip {
        true => second.dim(1),
        false => second.dim(0),
    };
    let ob = match &kind {
        Kind::GradWeight(_) => out_block(rec.device(), second.dim(1)),
        _ => out_block(rec.device(), conv_o),
    };
    let forward = matches!(kind, Kind::Conv) || flip;
    if forward
        && sgw
        && ob >= 16
        && g.kw == 3
        && matches!(g.stride, (1, 1) | (2, 2))
        && !general_only()
    {
        let rows = RowsConv {
            flip,
            o: conv_o,
            ob,
            out: (oh, ow),
            pad: (ph, pw),
            stride: g.stride.0,
            vec4: g.stride == (1, 1)
                && pw == 1
                && w.is_multiple_of(4)
                && img.layout().offset.is_multiple_of(4),
        };
        return encode_rows(rec, rows, (bias, epi), x, out, whole);
    }
    let (variant, o, blocks_x, n, r_len) = match (&kind, flip) {
        (Kind::Conv, _) | (Kind::Transposed, true) => {
            // Threads per (image, block of channels): one per 8 pixels of a row, whole subgroups
            // with SGW so that a subgroup shares its weights.
            let bx = ow.div_ceil(8);
            let per = whole(bx * oh);
            ("CONV", conv_o, bx, b * conv_o.div_ceil(ob) * per, per)
        }
        (Kind::Transposed, false) => {
            let o = second.dim(1);
            let bx = g.in_w.div_ceil(g.stride.1).div_ceil(4);
            let n = b * o.div_ceil(4) * g.in_h * g.stride.1 * bx;
            ("CONVT", o, bx, n, 0)
        }
        (Kind::GradWeight(splits), _) => {
            let splits = *splits;
            let o = second.dim(1);
            let cols = c * g.kh * g.kw;
            let reduction = b * g.out_h * g.out_w;
            // Threads per (split, block of channels): one per 8 columns, whole subgroups with SGW.
            let per = whole(cols.div_ceil(8));
            let n = splits * o.div_ceil(ob) * per;
            ("CONV_DW", o, per, n, reduction.div_ceil(splits))
        }
    };
    let tex = flat_textures(rec.device(), img, second);
    let off = |t: &Operand| if tex { 0 } else { t.layout().offset };
    let p = Params::default()
        .u(n)
        .u(b)
        .u(c)
        .u(o)
        .u(h)
        .u(w)
        .u(oh)
        .u(ow)
        .u(g.kh)
        .u(g.kw)
        .u(g.stride.0)
        .u(g.stride.1)
        .u(ph)
        .u(pw)
        .u(off(img))
        .u(off(second))
        .u(blocks_x)
        .u(r_len);
    let mut defs = epi.defines(bias);
    let shader = match variant {
        "CONV_DW" => "conv_dw.wgsl",
        _ => {
            defs.push((variant, String::new()));
            "conv.wgsl"
        }
    };
    if flip {
        defs.push(("FLIP", String::new()));
    }
    if variant != "CONVT" && ob >= 16 {
        defs.push(("OBW", String::new()));
    }
    if variant != "CONVT" && ob == 32 {
        defs.push(("OB32", String::new()));
    }
    if sgw {
        defs.push(("SGW", String::new()));
    }
    if bias {
        defs.push(("BIAS", String::new()));
    }
    if tex {
        defs.push(("TEX", String::new()));
    }
    let (bufs, reads) = operand_buffers(x);
    let (textures, all) = bindings(x, &bufs, &reads, tex, false);
    dispatch_textures(rec, shader, defs, p, textures, &all, out, groups64(n))
}

/// Whether a convolution kernel reads its image and second operand through flat textures: where
/// the device reads operands that way and both fit (their offsets are then the textures' origins).
fn flat_textures(dev: &Device, img: &Operand, second: &Operand) -> bool {
    let fits = |t: &Operand| {
        t.is_contiguous() && flat_fits(dev, t.buffer().size(), t.layout().offset, t.numel())
    };
    dev.texture_operands() && fits(img) && fits(second)
}

/// The buffers of a convolution node's inputs: the two operands, then the bias and the residual
/// as the node lists them.
fn operand_buffers(x: &[Operand]) -> ([wgpu::Buffer; 2], Vec<wgpu::Buffer>) {
    (
        [x[0].buffer().clone(), x[1].buffer().clone()],
        x[2..].iter().map(|t| t.buffer().clone()).collect(),
    )
}

/// What a convolution kernel binds: with `tex` the two operands as flat textures (the image as
/// vec4 texels with `img_vec4`) and the bias and residual buffers, otherwise all of them as
/// buffers.
fn bindings<'a>(
    x: &[Operand],
    bufs: &'a [wgpu::Buffer; 2],
    reads: &'a [wgpu::Buffer],
    tex: bool,
    img_vec4: bool,
) -> (Vec<TexOperand<'a>>, Vec<&'a wgpu::Buffer>) {
    let mut all: Vec<&wgpu::Buffer> = if tex { vec![] } else { bufs.iter().collect() };
    all.extend(reads.iter());
    if !tex {
        return (vec![], all);
    }
    let textures = x[..2]
        .iter()
        .zip(bufs)
        .enumerate()
        .map(|(i, (t, buffer))| {
            let len = t.numel() as u64;
            TexOperand {
                buffer,
                offset: 4 * t.layout().offset as u64,
                layout: match i == 0 && img_vec4 {
                    true => TexLayout::Flat4 { len },
                    false => TexLayout::Flat { len },
                },
            }
        })
        .collect();
    (textures, all)
}

/// `DINO_SD_GENERAL_CONV` set: every convolution on conv.wgsl's general kernel, none on the
/// 3-wide one (to measure one against the other, BENCHMARKS.md).
fn general_only() -> bool {
    static GENERAL: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *GENERAL.get_or_init(|| std::env::var_os("DINO_SD_GENERAL_CONV").is_some())
}

/// What `encode_rows` needs beyond the operands: the geometry the kernel sees (for FLIP the
/// transposed convolution's, padding K - 1 - P).
struct RowsConv {
    flip: bool,
    /// Output channels.
    o: usize,
    /// Output channels per thread (16 or 32).
    ob: usize,
    out: (usize, usize),
    pad: (usize, usize),
    /// 1 or 2, along both axes.
    stride: usize,
    /// Stride 1, column padding 1, rows of a multiple of 4 from an offset of a multiple of 4: the
    /// image is read as aligned vec4s (else as single values, SCALAR).
    vec4: bool,
}

/// Records the 3-wide kernel of conv_rows.wgsl (stride 1 or 2): x read as vec4s (a Flat4 texture
/// where the device reads operands through textures) or single values (SCALAR), w as single
/// values.
fn encode_rows(
    rec: &mut Recorder,
    r: RowsConv,
    (bias, epi): (bool, Epilogue),
    x: &[Operand],
    out: &wgpu::Buffer,
    whole: impl Fn(usize) -> usize,
) -> Result<()> {
    let (img, wt) = (&x[0], &x[1]);
    let (b, c, h, w) = (img.dim(0), img.dim(1), img.dim(2), img.dim(3));
    let (oh, ow) = r.out;
    let bx = ow.div_ceil(8);
    let per = whole(bx * oh);
    let n = b * r.o.div_ceil(r.ob) * per;
    let tex = flat_textures(rec.device(), img, wt);
    let off = |t: &Operand| if tex { 0 } else { t.layout().offset };
    let p = Params::default()
        .u(n)
        .u(b)
        .u(c)
        .u(r.o)
        .u(h)
        .u(w)
        .u(oh)
        .u(ow)
        .u(wt.dim(2))
        .u(r.pad.0)
        .u(r.pad.1)
        .u(off(img))
        .u(off(wt))
        .u(bx)
        .u(per);
    let mut defs = epi.defines(bias);
    for (on, name) in [
        (r.flip, "FLIP"),
        (r.ob == 32, "OB32"),
        (!r.vec4, "SCALAR"),
        (r.stride == 2, "S2"),
        (bias, "BIAS"),
        (tex, "TEX"),
    ] {
        if on {
            defs.push((name, String::new()));
        }
    }
    let (bufs, reads) = operand_buffers(x);
    let (textures, all) = bindings(x, &bufs, &reads, tex, r.vec4);
    dispatch_textures(
        rec,
        "conv_rows.wgsl",
        defs,
        p,
        textures,
        &all,
        out,
        groups64(n),
    )
}

/// The convolution kernels' variants (conv.wgsl, conv_dw.wgsl, conv_rows.wgsl), each with every
/// epilogue.
pub(crate) fn variants() -> Vec<(&'static str, Vec<(&'static str, String)>)> {
    let flag = crate::device::shader::flags;
    let epilogues = super::all_epilogues();
    let mut v = Vec::new();
    for f in [
        &["CONV"][..],
        &["CONV", "BIAS"],
        &["CONV", "SGW"],
        &["CONV", "SGW", "BIAS"],
        &["CONV", "FLIP"],
        &["CONV", "FLIP", "BIAS"],
        &["CONV", "FLIP", "SGW"],
        &["CONV", "FLIP", "SGW", "BIAS"],
        &["CONV", "SGW", "OBW"],
        &["CONV", "SGW", "OBW", "BIAS"],
        &["CONV", "SGW", "OBW", "OB32"],
        &["CONV", "SGW", "OBW", "OB32", "BIAS"],
        &["CONV", "FLIP", "SGW", "OBW"],
        &["CONV", "FLIP", "SGW", "OBW", "OB32", "BIAS"],
        &["CONVT"],
        &["CONVT", "BIAS"],
    ] {
        for epi in epilogues {
            let mut defs = flag(f);
            defs.extend(epi.defines(f.contains(&"BIAS")));
            v.push(("conv.wgsl", defs.clone()));
            defs.push(("TEX", String::new()));
            v.push(("conv.wgsl", defs));
        }
    }
    // The weight gradient stores partial sums without an epilogue.
    for f in [&[][..], &["SGW"], &["SGW", "OBW"], &["SGW", "OBW", "OB32"]] {
        let mut defs = flag(f);
        v.push(("conv_dw.wgsl", defs.clone()));
        defs.push(("TEX", String::new()));
        v.push(("conv_dw.wgsl", defs));
    }
    for f in [
        &[][..],
        &["FLIP"],
        &["OB32"],
        &["FLIP", "OB32"],
        &["SCALAR"],
        &["SCALAR", "OB32"],
        &["SCALAR", "FLIP"],
        &["SCALAR", "FLIP", "OB32"],
        &["SCALAR", "S2"],
        &["SCALAR", "S2", "OB32"],
    ] {
        for (epi, bias) in epilogues.iter().zip([false, true].into_iter().cycle()) {
            let mut defs = flag(f);
            if bias {
                defs.push(("BIAS", String::new()));
            }
            defs.extend(epi.defines(bias));
            v.push(("conv_rows.wgsl", defs.clone()));
            defs.push(("TEX", String::new()));
            v.push(("conv_rows.wgsl", defs));
        }
    }
    v
}

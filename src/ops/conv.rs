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

use super::{Act, ConvGeom, Epilogue, Op};
use crate::device::{dispatch_textures, groups64, Params};
use crate::device::{flat_fits, Recorder, TexLayout, TexOperand};
use crate::error::Result;
use crate::tensor::exec::buffer;
use crate::tensor::Tensor;

/// Threads the weight-gradient kernel aims for (the B*OH*OW reduction is split to reach them).
const GRAD_WEIGHT_THREADS: usize = 16384;
/// The fewest reduction elements one split of the weight gradient sums.
const GRAD_WEIGHT_MIN_SPLIT: usize = 512;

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
    fn disjoint(&self) -> bool {
        (self.kh, self.kw) == self.stride && self.pad == (0, 0) && self.kh * self.kw > 1
    }
}

fn check4(t: &Tensor, what: &str) {
    assert_eq!(
        t.rank(),
        4,
        "{what} must be 4-D (B, C, H, W) / [O, C, KH, KW], got {:?}",
        t.shape()
    );
}

impl Tensor {
    /// `nn.Conv2d` (groups 1, dilation 1): x (B, C, H, W), weight `[O, C, KH, KW]`, bias `[O]`.
    #[track_caller]
    pub fn conv2d(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        stride: (usize, usize),
        pad: (usize, usize),
    ) -> Tensor {
        let geom = self.conv_geom(weight, stride, pad);
        self.conv2d_geom(weight, bias, geom)
    }

    /// relu(conv2d(..)), the ReLU applied by the kernel as it stores (its backward reads the
    /// output, as a separate ReLU's would).
    #[track_caller]
    pub fn conv2d_relu(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        stride: (usize, usize),
        pad: (usize, usize),
    ) -> Tensor {
        let geom = self.conv_geom(weight, stride, pad);
        self.conv2d_epilogue(weight, bias, geom, Epilogue::act(Act::Relu), None)
    }

    /// residual + conv2d(..), the residual added by the kernel as it stores.
    #[track_caller]
    pub fn conv2d_residual(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        stride: (usize, usize),
        pad: (usize, usize),
        residual: &Tensor,
    ) -> Tensor {
        let geom = self.conv_geom(weight, stride, pad);
        self.conv2d_epilogue(weight, bias, geom, Epilogue::RESIDUAL, Some(residual))
    }

    #[track_caller]
    fn conv_geom(&self, weight: &Tensor, stride: (usize, usize), pad: (usize, usize)) -> ConvGeom {
        check4(self, "conv2d input");
        check4(weight, "conv2d weight");
        ConvGeom::conv(
            (self.dim(2), self.dim(3)),
            (weight.dim(2), weight.dim(3)),
            stride,
            pad,
        )
    }

    /// `conv2d` over an image of exactly (geom.in_h, geom.in_w).
    #[track_caller]
    pub(crate) fn conv2d_geom(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        geom: ConvGeom,
    ) -> Tensor {
        self.conv2d_epilogue(weight, bias, geom, Epilogue::NONE, None)
    }

    #[track_caller]
    fn conv2d_epilogue(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        geom: ConvGeom,
        epi: Epilogue,
        residual: Option<&Tensor>,
    ) -> Tensor {
        let (o, c) = (weight.dim(0), weight.dim(1));
        assert_eq!(
            self.dim(1),
            c,
            "conv2d: input {:?} has {} channels, weight {:?} expects {c}",
            self.shape(),
            self.dim(1),
            weight.shape()
        );
        assert_eq!((self.dim(2), self.dim(3)), (geom.in_h, geom.in_w));
        if let Some(y) = self.pointwise_product(weight, bias, geom, epi, residual) {
            return y;
        }
        if let Some(y) = self.patch_product(weight, bias, geom, epi, residual) {
            return y;
        }
        let op = Op::Conv2d {
            geom,
            bias: bias.is_some(),
            epi,
        };
        self.conv_node(op, weight, bias, residual, [o, geom.out_h, geom.out_w])
    }

    /// A 1x1 convolution with stride 1 and no padding where no gradient flows (inference): per
    /// image the product W [O, C] @ X [C, H W] on the matmul kernels, which run it several times
    /// faster than the direct kernel's 8-pixel rows (BENCHMARKS.md); the bias, activation and
    /// residual follow as broadcast elementwise nodes. None where it does not apply.
    fn pointwise_product(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        geom: ConvGeom,
        epi: Epilogue,
        residual: Option<&Tensor>,
    ) -> Option<Tensor> {
        let pointwise = (geom.kh, geom.kw, geom.stride, geom.pad) == (1, 1, (1, 1), (0, 0));
        let grad = crate::tensor::records_grad(
            [Some(self), Some(weight), bias, residual]
                .into_iter()
                .flatten(),
        );
        let (b, c, h, w) = (self.dim(0), self.dim(1), self.dim(2), self.dim(3));
        let o = weight.dim(0);
        if !pointwise || grad || c % 4 != 0 || (h * w) % 4 != 0 || !self.device().cpu_shapes() {
            return None;
        }
        let mut y = weight
            .reshape(&[1, o, c])
            .matmul(&self.reshape(&[b, c, h * w]))
            .reshape(&[b, o, h, w]);
        if let Some(bias) = bias {
            y = y.add(&bias.reshape(&[1, o, 1, 1]));
        }
        y = match epi.act {
            Act::None => y,
            Act::Relu => y.relu(),
            Act::Gelu => y.gelu(),
        };
        if let Some(r) = residual {
            y = y.add(r);
        }
        Some(y)
    }

    /// A convolution whose kernel is its stride, without padding (ViT's patch embedding): the
    /// patches are disjoint, so it is one product of the patches as rows, [B, P, C KH KW] (one
    /// copy of the input), with W [O, C KH KW]^T on the matmul kernels, the bias fused; the output
    /// is a view [B, O, OH, OW] of the [B, P, O] tokens. Pixels past the last whole patch are
    /// dropped, as nn.Conv2d drops them. None where it does not apply (a 1x1 kernel, C KH KW
    /// not a multiple of 4, an activation or a residual to apply).
    fn patch_product(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        g: ConvGeom,
        epi: Epilogue,
        residual: Option<&Tensor>,
    ) -> Option<Tensor> {
        let k = self.dim(1) * g.kh * g.kw;
        if !g.disjoint() || !k.is_multiple_of(4) || epi != Epilogue::NONE || residual.is_some() {
            return None;
        }
        let (b, c, o) = (self.dim(0), self.dim(1), weight.dim(0));
        let (oh, ow) = (g.out_h, g.out_w);
        let patches = self
            .slice(2, 0, oh * g.kh)
            .slice(3, 0, ow * g.kw)
            .reshape(&[b, c, oh, g.kh, ow, g.kw])
            .permute(&[0, 2, 4, 1, 3, 5])
            .reshape(&[b, oh * ow, k]);
        let wt = weight.reshape(&[o, k]).t();
        let tokens = match bias {
            Some(bias) => patches.matmul_bias(&wt, &bias.reshape(&[o])),
            None => patches.matmul(&wt),
        };
        Some(tokens.permute(&[0, 2, 1]).reshape(&[b, o, oh, ow]))
    }

    /// The node of a convolution op with `o` output channels: inputs (x, w[, bias][, residual])
    /// as its kernel reads them, output (B, o, h, w).
    #[track_caller]
    fn conv_node(
        &self,
        op: Op,
        weight: &Tensor,
        bias: Option<&Tensor>,
        residual: Option<&Tensor>,
        [o, h, w]: [usize; 3],
    ) -> Tensor {
        let shape = [self.dim(0), o, h, w];
        let mut inputs = vec![self.contiguous(), weight.contiguous()];
        inputs.extend(bias.map(|b| b.reshape(&[o]).compact()));
        if let Some(r) = residual {
            assert_eq!(
                r.shape(),
                shape,
                "conv residual must have the output's shape {shape:?}, got {:?}",
                r.shape()
            );
            inputs.push(r.compact());
        }
        Tensor::pending(self.device(), op, inputs, &shape)
    }

    /// `nn.ConvTranspose2d` (groups 1, dilation 1, output_padding 0): x (B, C_in, H, W), weight
    /// [C_in, C_out, KH, KW], bias `[C_out]`; the output is ((H - 1) * stride - 2 * pad + KH, ...).
    #[track_caller]
    pub fn conv_transpose2d(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        stride: (usize, usize),
        pad: (usize, usize),
    ) -> Tensor {
        check4(self, "conv_transpose2d input");
        check4(weight, "conv_transpose2d weight");
        let (h, w, kh, kw) = (self.dim(2), self.dim(3), weight.dim(2), weight.dim(3));
        let (full_h, full_w) = ((h - 1) * stride.0 + kh, (w - 1) * stride.1 + kw);
        assert!(
            full_h > 2 * pad.0 && full_w > 2 * pad.1,
            "conv_transpose2d: padding {pad:?} too large for input {:?} and kernel {:?}",
            self.shape(),
            weight.shape()
        );
        let geom = ConvGeom {
            in_h: full_h - 2 * pad.0,
            in_w: full_w - 2 * pad.1,
            kh,
            kw,
            stride,
            pad,
            out_h: h,
            out_w: w,
        };
        self.conv_transpose2d_geom(weight, bias, geom)
    }

    /// The transposed convolution of `geom`: x (B, C, out_h, out_w) -> (B, O, in_h, in_w).
    #[track_caller]
    pub(crate) fn conv_transpose2d_geom(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        geom: ConvGeom,
    ) -> Tensor {
        let (c, o) = (weight.dim(0), weight.dim(1));
        assert_eq!(
            self.dim(1),
            c,
            "conv_transpose2d: input {:?} vs weight {:?}",
            self.shape(),
            weight.shape()
        );
        assert_eq!((self.dim(2), self.dim(3)), (geom.out_h, geom.out_w));
        if let Some(y) = self.unpatch_product(weight, bias, geom) {
            return y;
        }
        // Overlapping taps with a stride (the input gradient of a strided 3x3 convolution): the
        // same transposed convolution at stride 1 over the input with s - 1 zeros after each
        // element, which runs on the forward kernel with the kernel flipped; s_h s_w times the
        // multiply-adds, at the forward's rate instead of the scatter kernel's.
        let (sh, sw) = geom.stride;
        if (sh, sw) != (1, 1)
            && geom.kh > sh
            && geom.kw > sw
            && geom.pad.0 < geom.kh
            && geom.pad.1 < geom.kw
        {
            let (b, h, w) = (self.dim(0), self.dim(2), self.dim(3));
            let stuffed = self
                .reshape(&[b, c, h, 1, w, 1])
                .pad(&[0, 0, 0, 0, 0, 0], &[0, 0, 0, sh - 1, 0, sw - 1], 0.0)
                .reshape(&[b, c, h * sh, w * sw]);
            let unit = ConvGeom {
                stride: (1, 1),
                out_h: h * sh,
                out_w: w * sw,
                ..geom
            };
            return stuffed.conv_transpose2d_geom(weight, bias, unit);
        }
        let op = Op::ConvTranspose2d {
            geom,
            bias: bias.is_some(),
            epi: Epilogue::NONE,
        };
        self.conv_node(op, weight, bias, None, [o, geom.in_h, geom.in_w])
    }

    /// A transposed convolution whose kernel is its stride, without padding (the DPT's x4 and x2
    /// reassemble upsampling): each input pixel writes its own KH x KW block, so it is one product
    /// of the pixels as rows, [B, H W, C] (read in place), with W [C, O KH KW], the bias fused
    /// (repeated over the taps), then one copy that puts the blocks in place. None where it does
    /// not apply (a 1x1 kernel, O KH KW not a multiple of 4).
    fn unpatch_product(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        g: ConvGeom,
    ) -> Option<Tensor> {
        let (b, c, o) = (self.dim(0), self.dim(1), weight.dim(1));
        let n = o * g.kh * g.kw;
        if !g.disjoint() || !n.is_multiple_of(4) {
            return None;
        }
        let (h, w) = (g.out_h, g.out_w);
        let pixels = self.reshape(&[b, c, h * w]).permute(&[0, 2, 1]);
        let wm = weight.reshape(&[c, n]);
        let blocks = match bias {
            Some(bias) => {
                let taps = bias
                    .reshape(&[o, 1])
                    .expand(&[o, g.kh * g.kw])
                    .reshape(&[n]);
                pixels.matmul_bias(&wm, &taps)
            }
            None => pixels.matmul(&wm),
        };
        Some(
            blocks
                .reshape(&[b, h, w, o, g.kh, g.kw])
                .permute(&[0, 3, 1, 4, 2, 5])
                .reshape(&[b, o, h * g.kh, w * g.kw]),
        )
    }

    /// The weight gradient of a convolution with `geom`: sum over (b, oy, ox) of
    /// gy[b, o, oy, ox] * img[b, c, oy * s - p + ky, ox * s - p + kx], shaped [O, C, KH, KW].
    pub(crate) fn conv_grad_weight(img: &Tensor, gy: &Tensor, geom: ConvGeom) -> Tensor {
        let (b, c, o) = (img.dim(0), img.dim(1), gy.dim(1));
        let cols = c * geom.kh * geom.kw;
        let blocks = o.div_ceil(out_block(img, o)) * cols.div_ceil(8);
        let reduction = b * geom.out_h * geom.out_w;
        let splits = GRAD_WEIGHT_THREADS
            .div_ceil(blocks)
            .min(reduction / GRAD_WEIGHT_MIN_SPLIT)
            .max(1);
        let parts = Tensor::pending(
            img.device(),
            Op::ConvGradWeight { geom, splits },
            vec![img.contiguous(), gy.contiguous()],
            &[splits, o, cols],
        );
        let sum = if splits > 1 {
            parts.sum(&[0], false)
        } else {
            parts.reshape(&[o, cols])
        };
        sum.reshape(&[o, c, geom.kh, geom.kw])
    }
}

/// Output channels per thread of the CONV and CONV_DW kernels for `o` channels on `t`'s device: 8,
/// or with shared subgroup loads 16 (OBW) and, on CPU adapters where registers are memory, 32
/// (OB32). A GPU's register file (255 per thread) holds the 16-channel block without spilling.
fn out_block(t: &Tensor, o: usize) -> usize {
    let dev = t.device();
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
    x: &[Tensor],
    out: &wgpu::Buffer,
) -> Result<()> {
    let (img, second) = (&x[0], &x[1]);
    let b = img.dim(0);
    let c = img.dim(1);
    // A stride-1 transposed convolution is a convolution with the flipped kernel (FLIP).
    let flip =
        matches!(kind, Kind::Transposed) && g.stride == (1, 1) && g.pad.0 < g.kh && g.pad.1 < g.kw;
    let sgw = (!matches!(kind, Kind::Transposed) || flip) && shared_subgroups(img.device());
    // With SGW the threads of one block are whole subgroups: a count rounded up to the largest.
    let sg_max = img.device().caps().subgroup_max_size.max(1) as usize;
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
        Kind::GradWeight(_) => out_block(img, second.dim(1)),
        _ => out_block(img, conv_o),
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
    let tex = flat_textures(img, second);
    let off = |t: &Tensor| if tex { 0 } else { t.layout().offset };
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
fn flat_textures(img: &Tensor, second: &Tensor) -> bool {
    let dev = img.device();
    let fits = |t: &Tensor| {
        t.is_contiguous() && flat_fits(dev, buffer(t).size(), t.layout().offset, t.numel())
    };
    dev.texture_operands() && fits(img) && fits(second)
}

/// The buffers of a convolution node's inputs: the two operands, then the bias and the residual
/// as the node lists them.
fn operand_buffers(x: &[Tensor]) -> ([wgpu::Buffer; 2], Vec<wgpu::Buffer>) {
    (
        [buffer(&x[0]), buffer(&x[1])],
        x[2..].iter().map(buffer).collect(),
    )
}

/// What a convolution kernel binds: with `tex` the two operands as flat textures (the image as
/// vec4 texels with `img_vec4`) and the bias and residual buffers, otherwise all of them as
/// buffers.
fn bindings<'a>(
    x: &[Tensor],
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
    x: &[Tensor],
    out: &wgpu::Buffer,
    whole: impl Fn(usize) -> usize,
) -> Result<()> {
    let (img, wt) = (&x[0], &x[1]);
    let (b, c, h, w) = (img.dim(0), img.dim(1), img.dim(2), img.dim(3));
    let (oh, ow) = r.out;
    let bx = ow.div_ceil(8);
    let per = whole(bx * oh);
    let n = b * r.o.div_ceil(r.ob) * per;
    let tex = flat_textures(img, wt);
    let off = |t: &Tensor| if tex { 0 } else { t.layout().offset };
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

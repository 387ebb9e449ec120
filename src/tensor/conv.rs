//! Convolutions on `Tensor`: conv2d, conv_transpose2d and the weight gradient, in PyTorch layouts
//! (conv weight [O, C, KH, KW]; transposed weight [C_in, C_out, KH, KW]; groups 1, dilation 1).
//! Convolutions whose kernel is their stride become matrix products; zero padding and disjoint
//! bands are read in place; the rest are direct kernels. The kernels: `crate::ops::conv`.

use super::Tensor;
use crate::ops::{Act, ConvGeom, Epilogue, Op};

/// Threads the weight-gradient kernel aims for (the B*OH*OW reduction is split to reach them).
const GRAD_WEIGHT_THREADS: usize = 16384;

/// The fewest reduction elements one split of the weight gradient sums.
const GRAD_WEIGHT_MIN_SPLIT: usize = 512;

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
        let blocks = o.div_ceil(crate::ops::conv::out_block(img.device(), o)) * cols.div_ceil(8);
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

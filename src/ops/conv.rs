//! 2-D convolution as im2col + matmul, and transposed convolution as matmul + col2im (the adjoint
//! of im2col). PyTorch layouts: conv weight [O, C, KH, KW]; transposed weight [C_in, C_out, KH, KW].
//! Shader: conv.wgsl (im2col, col2im); the products run in matmul.wgsl.

use super::{ConvGeom, Op};
use crate::device::Recorder;
use crate::error::Result;
use crate::tensor::exec::{buffer, dispatch, groups64, Params};
use crate::tensor::Tensor;

impl Tensor {
    /// x (B, C, H, W) -> columns (B, C*KH*KW, OH*OW).
    pub fn im2col(
        &self,
        kernel: (usize, usize),
        stride: (usize, usize),
        pad: (usize, usize),
    ) -> Tensor {
        assert_eq!(
            self.rank(),
            4,
            "im2col expects (B, C, H, W), got {:?}",
            self.shape()
        );
        let (b, c, h, w) = (self.dim(0), self.dim(1), self.dim(2), self.dim(3));
        assert!(
            h + 2 * pad.0 >= kernel.0 && w + 2 * pad.1 >= kernel.1,
            "conv: kernel {kernel:?} larger than padded input {:?}",
            self.shape()
        );
        let out_h = (h + 2 * pad.0 - kernel.0) / stride.0 + 1;
        let out_w = (w + 2 * pad.1 - kernel.1) / stride.1 + 1;
        let g = ConvGeom {
            channels: c,
            in_h: h,
            in_w: w,
            kh: kernel.0,
            kw: kernel.1,
            stride,
            pad,
            out_h,
            out_w,
        };
        Tensor::pending(
            self.device(),
            Op::Im2col(g),
            vec![self.contiguous()],
            &[b, c * g.kh * g.kw, out_h * out_w],
        )
    }

    /// The adjoint of im2col: columns (B, C*KH*KW, OH*OW) -> image (B, C, H, W).
    pub(crate) fn col2im(&self, g: ConvGeom) -> Tensor {
        let b = self.dim(0);
        Tensor::pending(
            self.device(),
            Op::Col2im(g),
            vec![self.contiguous()],
            &[b, g.channels, g.in_h, g.in_w],
        )
    }

    /// `nn.Conv2d` (groups 1, dilation 1): weight [O, C, KH, KW], bias [O]. Where the columns would
    /// exceed the adapter's storage binding limit, the batch and then the output rows are split
    /// (`conv2d_banded`).
    #[track_caller]
    pub fn conv2d(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        stride: (usize, usize),
        pad: (usize, usize),
    ) -> Tensor {
        self.conv2d_banded(weight, bias, stride, pad, self.device().max_binding_bytes())
    }

    /// `conv2d` computed in pieces whose columns (B', C*KH*KW, rows*OW) and products stay within
    /// `max_bytes`: chunks of images, and for an image too large alone, bands of output rows read
    /// from the H-padded input (rows [r0*SH, (r1-1)*SH + KH)). Pieces are concatenated.
    #[track_caller]
    pub fn conv2d_banded(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        stride: (usize, usize),
        pad: (usize, usize),
        max_bytes: u64,
    ) -> Tensor {
        assert_eq!(
            weight.rank(),
            4,
            "conv2d weight must be [O, C, KH, KW], got {:?}",
            weight.shape()
        );
        let (o, c, kh, kw) = (weight.dim(0), weight.dim(1), weight.dim(2), weight.dim(3));
        assert_eq!(
            self.dim(1),
            c,
            "conv2d: input {:?} has {} channels, weight {:?} expects {c}",
            self.shape(),
            self.dim(1),
            weight.shape()
        );
        let (b, oh) = (self.dim(0), (self.dim(2) + 2 * pad.0 - kh) / stride.0 + 1);
        let ow = (self.dim(3) + 2 * pad.1 - kw) / stride.1 + 1;
        let row_bytes = (4 * (c * kh * kw).max(o) * ow) as u64; // one output row of one image
        let rows_fit = (max_bytes / row_bytes.max(1)).max(1) as usize;
        if b * oh > rows_fit {
            return self.conv2d_pieces(weight, bias, stride, pad, rows_fit);
        }
        let cols = self.im2col((kh, kw), stride, pad);
        let b = self.dim(0);
        let h = (self.dim(2) + 2 * pad.0 - kh) / stride.0 + 1;
        let w = (self.dim(3) + 2 * pad.1 - kw) / stride.1 + 1;
        let y = weight
            .reshape(&[o, c * kh * kw])
            .matmul(&cols)
            .reshape(&[b, o, h, w]);
        match bias {
            Some(bi) => y.add(&bi.reshape(&[1, o, 1, 1])),
            None => y,
        }
    }

    /// The split behind `conv2d_banded`: at most `rows_fit` output rows (over all images) per piece.
    fn conv2d_pieces(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        stride: (usize, usize),
        pad: (usize, usize),
        rows_fit: usize,
    ) -> Tensor {
        let (b, c, h, w) = (self.dim(0), self.dim(1), self.dim(2), self.dim(3));
        let kh = weight.dim(2);
        let oh = (h + 2 * pad.0 - kh) / stride.0 + 1;
        let conv =
            |x: &Tensor, p0: usize| x.conv2d_banded(weight, bias, stride, (p0, pad.1), u64::MAX);
        if rows_fit >= oh {
            let per = rows_fit / oh;
            let chunks: Vec<Tensor> = (0..b)
                .step_by(per)
                .map(|i| conv(&self.slice(0, i, (i + per).min(b)), pad.0))
                .collect();
            return Tensor::concat(&chunks, 0);
        }
        let dev = self.device();
        let zeros = Tensor::zeros(dev, &[1, c, pad.0, w]).expect("zero rows for conv padding");
        let images: Vec<Tensor> = (0..b)
            .map(|i| {
                let x = self.slice(0, i, i + 1);
                let xp = if pad.0 > 0 {
                    Tensor::concat(&[zeros.clone(), x, zeros.clone()], 2)
                } else {
                    x
                }; // (1, C, H + 2 PH, W)
                let bands: Vec<Tensor> = (0..oh)
                    .step_by(rows_fit)
                    .map(|r0| {
                        let r1 = (r0 + rows_fit).min(oh);
                        conv(&xp.slice(2, r0 * stride.0, (r1 - 1) * stride.0 + kh), 0)
                    })
                    .collect();
                Tensor::concat(&bands, 2)
            })
            .collect();
        Tensor::concat(&images, 0)
    }

    /// `nn.ConvTranspose2d` (groups 1, dilation 1, output_padding 0): weight [C_in, C_out, KH, KW].
    #[track_caller]
    pub fn conv_transpose2d(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        stride: (usize, usize),
        pad: (usize, usize),
    ) -> Tensor {
        assert_eq!(
            weight.rank(),
            4,
            "conv_transpose2d weight must be [C_in, C_out, KH, KW], got {:?}",
            weight.shape()
        );
        let (ci, co, kh, kw) = (weight.dim(0), weight.dim(1), weight.dim(2), weight.dim(3));
        assert_eq!(
            self.dim(1),
            ci,
            "conv_transpose2d: input {:?} vs weight {:?}",
            self.shape(),
            weight.shape()
        );
        let (b, h, w) = (self.dim(0), self.dim(2), self.dim(3));
        let out_h = (h - 1) * stride.0 + kh;
        let out_w = (w - 1) * stride.1 + kw;
        assert!(
            out_h > 2 * pad.0 && out_w > 2 * pad.1,
            "conv_transpose2d: padding {pad:?} too large"
        );
        let (out_h, out_w) = (out_h - 2 * pad.0, out_w - 2 * pad.1);
        let cols = weight
            .reshape(&[ci, co * kh * kw])
            .t()
            .matmul(&self.reshape(&[b, ci, h * w]));
        let g = ConvGeom {
            channels: co,
            in_h: out_h,
            in_w: out_w,
            kh,
            kw,
            stride,
            pad,
            out_h: h,
            out_w: w,
        };
        let y = cols.col2im(g);
        match bias {
            Some(bi) => y.add(&bi.reshape(&[1, co, 1, 1])),
            None => y,
        }
    }
}

/// IM2COL reads the image and writes columns; COL2IM the reverse. `g` is always the conv geometry.
pub(crate) fn encode_im2col(
    rec: &mut Recorder,
    g: &ConvGeom,
    x: &Tensor,
    out: &wgpu::Buffer,
    im2col: bool,
) -> Result<()> {
    let b = x.dim(0);
    // One thread per output row: (b, kernel row, oy) for im2col, (b, c, y) for col2im.
    let n = if im2col {
        b * g.channels * g.kh * g.kw * g.out_h
    } else {
        b * g.channels * g.in_h
    };
    let p = Params::default()
        .u(n)
        .u(g.channels)
        .u(g.in_h)
        .u(g.in_w)
        .u(g.kh)
        .u(g.kw)
        .u(g.stride.0)
        .u(g.stride.1)
        .u(g.pad.0)
        .u(g.pad.1)
        .u(g.out_h)
        .u(g.out_w)
        .u(x.layout().offset);
    let variant = if im2col { "IM2COL" } else { "COL2IM" };
    dispatch(
        rec,
        "conv.wgsl",
        vec![(variant, String::new())],
        p,
        &[&buffer(x)],
        out,
        groups64(n),
    )
}

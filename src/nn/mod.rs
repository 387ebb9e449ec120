//! Layers with parameters, mirroring PyTorch modules and keeping their parameters in PyTorch's
//! layouts (a linear weight [out, in], read in place by the transposed-operand matmul). Each loads
//! from a [`Vars`] path; the load's record lists the parameters under their checkpoint names for
//! optimizers and savers (`Named`).

pub mod optim;
pub mod vars;

use crate::error::Result;
use crate::tensor::Tensor;
pub use vars::Vars;
use vars::{lock, BufferCell};

/// Parameters under their checkpoint key names.
pub type Named = Vec<(String, Tensor)>;

#[derive(Clone)]
pub struct Linear {
    /// [out, in], as PyTorch's `nn.Linear` stores it.
    pub weight: Tensor,
    pub bias: Option<Tensor>,
}

impl Linear {
    /// `weight` `[out, in]` and, with `bias`, `bias` `[out]` under `vars`.
    pub fn load(vars: &Vars, inp: usize, out: usize, bias: bool) -> Result<Linear> {
        Ok(Linear {
            weight: vars.get("weight", &[out, inp])?,
            bias: match bias {
                true => Some(vars.get("bias", &[out])?),
                false => None,
            },
        })
    }

    /// Several layers of one input as one: their weights stacked along `out` (and their biases
    /// concatenated), so one product computes all of their outputs side by side. The stack is a
    /// graph node, so gradients reach each layer's own parameters.
    pub fn stacked(layers: &[&Linear]) -> Linear {
        let weights: Vec<Tensor> = layers.iter().map(|l| l.weight.clone()).collect();
        let biases: Option<Vec<Tensor>> = layers.iter().map(|l| l.bias.clone()).collect();
        Linear {
            weight: Tensor::concat(&weights, 0),
            bias: biases.map(|b| Tensor::concat(&b, 0)),
        }
    }

    /// x [.., in] -> [.., out]
    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.linear(&self.weight, self.bias.as_ref())
    }

    /// gelu(forward(x)), in one kernel where no gradient flows (`Tensor::matmul_gelu`).
    pub fn forward_gelu(&self, x: &Tensor) -> Tensor {
        x.matmul_gelu(&self.weight.t(), self.bias.as_ref())
    }

    /// residual + forward(x) * scale (a LayerScale `[out]`) in one product: the scale is folded into
    /// the weight's rows and the bias (`[out, in] x [out]` is far smaller than the activations it
    /// would otherwise multiply), and the residual is added by the kernel. Gradients flow to the
    /// weight, bias and scale through the fold.
    pub fn forward_scaled_residual(&self, x: &Tensor, scale: &Tensor, residual: &Tensor) -> Tensor {
        let w = self.weight.mul(&scale.reshape(&[scale.numel(), 1]));
        let b = self.bias.as_ref().map(|b| b.mul(scale));
        x.matmul_residual(&w.t(), b.as_ref(), residual)
    }
}

#[derive(Clone)]
pub struct LayerNorm {
    pub weight: Tensor,
    pub bias: Tensor,
    pub eps: f32,
}

impl LayerNorm {
    pub fn load(vars: &Vars, d: usize, eps: f32) -> Result<LayerNorm> {
        Ok(LayerNorm {
            weight: vars.get("weight", &[d])?,
            bias: vars.get("bias", &[d])?,
            eps,
        })
    }
    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.layer_norm(Some(&self.weight), Some(&self.bias), self.eps)
    }
}

/// `nn.Conv2d` (groups 1): weight [O, C, KH, KW].
pub struct Conv2d {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    pub stride: usize,
    pub pad: usize,
}

/// The geometry of a square-kernel convolution: channels in and out, kernel size, stride,
/// padding, and whether it has a bias.
#[derive(Clone, Copy, Debug)]
pub struct ConvShape {
    pub cin: usize,
    pub cout: usize,
    pub k: usize,
    pub stride: usize,
    pub pad: usize,
    pub bias: bool,
}

impl ConvShape {
    /// A 3x3 convolution, stride 1, padding 1 (size-preserving), with a bias.
    pub fn same3(cin: usize, cout: usize) -> ConvShape {
        ConvShape {
            cin,
            cout,
            k: 3,
            stride: 1,
            pad: 1,
            bias: true,
        }
    }
    /// A 1x1 convolution with a bias.
    pub fn point(cin: usize, cout: usize) -> ConvShape {
        ConvShape {
            k: 1,
            pad: 0,
            ..ConvShape::same3(cin, cout)
        }
    }
    pub fn stride(self, stride: usize) -> ConvShape {
        ConvShape { stride, ..self }
    }
    pub fn no_bias(self) -> ConvShape {
        ConvShape {
            bias: false,
            ..self
        }
    }
}

impl Conv2d {
    pub fn load(vars: &Vars, s: ConvShape) -> Result<Conv2d> {
        Ok(Conv2d {
            weight: vars.get("weight", &[s.cout, s.cin, s.k, s.k])?,
            bias: match s.bias {
                true => Some(vars.get("bias", &[s.cout])?),
                false => None,
            },
            stride: s.stride,
            pad: s.pad,
        })
    }
    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.conv2d(
            &self.weight,
            self.bias.as_ref(),
            (self.stride, self.stride),
            (self.pad, self.pad),
        )
    }

    /// relu(forward(x)), the ReLU fused into the convolution's epilogue.
    pub fn forward_relu(&self, x: &Tensor) -> Tensor {
        let (s, p) = ((self.stride, self.stride), (self.pad, self.pad));
        x.conv2d_relu(&self.weight, self.bias.as_ref(), s, p)
    }

    /// residual + forward(x), the residual added by the convolution's epilogue.
    pub fn forward_residual(&self, x: &Tensor, residual: &Tensor) -> Tensor {
        let (s, p) = ((self.stride, self.stride), (self.pad, self.pad));
        x.conv2d_residual(&self.weight, self.bias.as_ref(), s, p, residual)
    }
}

/// `nn.ConvTranspose2d` (groups 1, padding 0): weight [C_in, C_out, K, K], stride K.
pub struct ConvTranspose2d {
    pub weight: Tensor,
    pub bias: Tensor,
    pub stride: usize,
}

impl ConvTranspose2d {
    /// `c` channels in and out, kernel and stride `k`.
    pub fn load(vars: &Vars, c: usize, k: usize) -> Result<ConvTranspose2d> {
        Ok(ConvTranspose2d {
            weight: vars.get("weight", &[c, c, k, k])?,
            bias: vars.get("bias", &[c])?,
            stride: k,
        })
    }
    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.conv_transpose2d(
            &self.weight,
            Some(&self.bias),
            (self.stride, self.stride),
            (0, 0),
        )
    }
}

/// `nn.BatchNorm2d` (eps 1e-5, momentum 0.1). Training mode normalises with the batch statistics and
/// updates the running ones (unbiased variance, as PyTorch); eval mode uses the running statistics.
pub struct BatchNorm2d {
    pub weight: Tensor,
    pub bias: Tensor,
    /// Running mean and variance, replaced whole by each training-mode forward (shared with the
    /// load's record, which saves them).
    running_mean: BufferCell,
    running_var: BufferCell,
    pub eps: f32,
    pub momentum: f32,
}

impl BatchNorm2d {
    pub fn load(vars: &Vars, c: usize) -> Result<BatchNorm2d> {
        Ok(BatchNorm2d {
            weight: vars.get("weight", &[c])?,
            bias: vars.get("bias", &[c])?,
            running_mean: vars.buffer("running_mean", &[c])?,
            running_var: vars.buffer("running_var", &[c])?,
            eps: 1e-5,
            momentum: 0.1,
        })
    }

    /// The running mean and variance.
    pub fn running(&self) -> (Tensor, Tensor) {
        (
            lock(&self.running_mean).clone(),
            lock(&self.running_var).clone(),
        )
    }

    pub fn forward(&self, x: &Tensor, training: bool) -> Tensor {
        if !training {
            let (rm, rv) = self.running();
            return x
                .batch_norm(&self.weight, &self.bias, Some((&rm, &rv)), self.eps)
                .0;
        }
        let (y, mean, var) = x.batch_norm(&self.weight, &self.bias, None, self.eps);
        // The statistics cover every rank's batch (SyncBN, `Tensor::batch_norm`).
        let count = (x.numel() / x.dim(1) * x.device().collective().size()) as f32;
        let unbias = if count > 1.0 {
            count / (count - 1.0)
        } else {
            1.0
        };
        let _g = crate::tensor::no_grad();
        let m = self.momentum;
        let mut rm = lock(&self.running_mean);
        *rm = rm.scale(1.0 - m).add(&mean.detach().scale(m));
        let mut rv = lock(&self.running_var);
        *rv = rv.scale(1.0 - m).add(&var.detach().scale(m * unbias));
        y
    }
}

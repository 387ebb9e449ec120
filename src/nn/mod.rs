//! Layers with parameters, mirroring PyTorch modules and keeping their parameters in PyTorch's
//! layouts (a linear weight [out, in], read in place by the transposed-operand matmul); `Named`
//! lists parameters under their checkpoint names for optimizers and savers.

pub mod optim;

use crate::device::Device;
use crate::error::Result;
use crate::tensor::Tensor;
use crate::weights::WeightStore;

/// Parameters under their checkpoint key names.
pub type Named = Vec<(String, Tensor)>;

#[derive(Clone)]
pub struct Linear {
    /// [out, in], as PyTorch's `nn.Linear` stores it.
    pub weight: Tensor,
    pub bias: Option<Tensor>,
}

impl Linear {
    pub fn load(
        ws: &WeightStore,
        dev: &Device,
        key: &str,
        inp: usize,
        out: usize,
        bias: bool,
    ) -> Result<Linear> {
        let weight = ws.tensor(dev, &format!("{key}.weight"), &[out, inp])?;
        let bias = if bias {
            Some(ws.tensor(dev, &format!("{key}.bias"), &[out])?)
        } else {
            None
        };
        Ok(Linear { weight, bias })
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

    /// residual + forward(x) * scale (a LayerScale [out]) in one product: the scale is folded into
    /// the weight's rows and the bias ([out, in] x [out] is far smaller than the activations it
    /// would otherwise multiply), and the residual is added by the kernel. Gradients flow to the
    /// weight, bias and scale through the fold.
    pub fn forward_scaled_residual(&self, x: &Tensor, scale: &Tensor, residual: &Tensor) -> Tensor {
        let w = self.weight.mul(&scale.reshape(&[scale.numel(), 1]));
        let b = self.bias.as_ref().map(|b| b.mul(scale));
        x.matmul_residual(&w.t(), b.as_ref(), residual)
    }

    pub fn params(&self, key: &str, out: &mut Named) {
        out.push((format!("{key}.weight"), self.weight.clone()));
        if let Some(b) = &self.bias {
            out.push((format!("{key}.bias"), b.clone()));
        }
    }
}

#[derive(Clone)]
pub struct LayerNorm {
    pub weight: Tensor,
    pub bias: Tensor,
    pub eps: f32,
}

impl LayerNorm {
    pub fn load(
        ws: &WeightStore,
        dev: &Device,
        key: &str,
        d: usize,
        eps: f32,
    ) -> Result<LayerNorm> {
        Ok(LayerNorm {
            weight: ws.tensor(dev, &format!("{key}.weight"), &[d])?,
            bias: ws.tensor(dev, &format!("{key}.bias"), &[d])?,
            eps,
        })
    }
    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.layer_norm(Some(&self.weight), Some(&self.bias), self.eps)
    }
    pub fn params(&self, key: &str, out: &mut Named) {
        out.push((format!("{key}.weight"), self.weight.clone()));
        out.push((format!("{key}.bias"), self.bias.clone()));
    }
}

/// `nn.Conv2d` (groups 1): weight [O, C, KH, KW].
pub struct Conv2d {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    pub stride: usize,
    pub pad: usize,
}

impl Conv2d {
    #[allow(clippy::too_many_arguments)]
    pub fn load(
        ws: &WeightStore,
        dev: &Device,
        key: &str,
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        pad: usize,
        bias: bool,
    ) -> Result<Conv2d> {
        let weight = ws.tensor(dev, &format!("{key}.weight"), &[cout, cin, k, k])?;
        let bias = if bias {
            Some(ws.tensor(dev, &format!("{key}.bias"), &[cout])?)
        } else {
            None
        };
        Ok(Conv2d {
            weight,
            bias,
            stride,
            pad,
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

    pub fn params(&self, key: &str, out: &mut Named) {
        out.push((format!("{key}.weight"), self.weight.clone()));
        if let Some(b) = &self.bias {
            out.push((format!("{key}.bias"), b.clone()));
        }
    }
}

/// `nn.ConvTranspose2d` (groups 1, padding 0): weight [C_in, C_out, K, K], stride K.
pub struct ConvTranspose2d {
    pub weight: Tensor,
    pub bias: Tensor,
    pub stride: usize,
}

impl ConvTranspose2d {
    pub fn load(
        ws: &WeightStore,
        dev: &Device,
        key: &str,
        c: usize,
        k: usize,
    ) -> Result<ConvTranspose2d> {
        Ok(ConvTranspose2d {
            weight: ws.tensor(dev, &format!("{key}.weight"), &[c, c, k, k])?,
            bias: ws.tensor(dev, &format!("{key}.bias"), &[c])?,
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
    pub fn params(&self, key: &str, out: &mut Named) {
        out.push((format!("{key}.weight"), self.weight.clone()));
        out.push((format!("{key}.bias"), self.bias.clone()));
    }
}

/// `nn.BatchNorm2d` (eps 1e-5, momentum 0.1). Training mode normalises with the batch statistics and
/// updates the running ones (unbiased variance, as PyTorch); eval mode uses the running statistics.
pub struct BatchNorm2d {
    pub weight: Tensor,
    pub bias: Tensor,
    /// Running mean and variance (replaced whole by each training-mode forward).
    running: std::sync::Mutex<(Tensor, Tensor)>,
    pub eps: f32,
    pub momentum: f32,
}

impl BatchNorm2d {
    pub fn load(ws: &WeightStore, dev: &Device, key: &str, c: usize) -> Result<BatchNorm2d> {
        let mean = ws.tensor(dev, &format!("{key}.running_mean"), &[c])?;
        let var = ws.tensor(dev, &format!("{key}.running_var"), &[c])?;
        Ok(BatchNorm2d {
            weight: ws.tensor(dev, &format!("{key}.weight"), &[c])?,
            bias: ws.tensor(dev, &format!("{key}.bias"), &[c])?,
            running: std::sync::Mutex::new((mean, var)),
            eps: 1e-5,
            momentum: 0.1,
        })
    }

    /// The running mean and variance.
    pub fn running(&self) -> (Tensor, Tensor) {
        self.running
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()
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
        let mut running = self
            .running
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let rm = running.0.scale(1.0 - m).add(&mean.detach().scale(m));
        let rv = running
            .1
            .scale(1.0 - m)
            .add(&var.detach().scale(m * unbias));
        *running = (rm, rv);
        y
    }

    pub fn params(&self, key: &str, out: &mut Named) {
        out.push((format!("{key}.weight"), self.weight.clone()));
        out.push((format!("{key}.bias"), self.bias.clone()));
    }

    /// Running statistics (saved with checkpoints, not trained).
    pub fn buffers(&self, key: &str, out: &mut Named) {
        let (mean, var) = self.running();
        out.push((format!("{key}.running_mean"), mean));
        out.push((format!("{key}.running_var"), var));
    }
}

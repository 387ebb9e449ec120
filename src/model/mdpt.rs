//! M-DPT: attention between the six cameras on coarse DPT levels (paper section "M-DPT";
//! DINO-SD networks/transformer.py). Features of the V = 6 views of a sample sit b-major on the batch axis
//! (index = b * 6 + view), views in ring order, so view j's neighbours are (j - 1) mod 6 and
//! (j + 1) mod 6. Each mode maps a level (B*6, C, H, W) to the same shape:
//! - `SelfJoint`: one pre-norm attention + MLP block over all 6*H*W tokens of a sample
//!   (SurroundDepth's joint attention; as in the authors' SimpleCVT, q = k = LN(x) + the sine
//!   position encoding of the view's H x W grid, the same for all six views, and v = LN(x)).
//! - `Adjacent`: the paper's Eq. 2, Q from view i, K and V from views i-1 and i+1 (2*H*W tokens).
//! - `Reference`: the authors' SimpleAdj exactly: sine position encoding, no qkv bias, LayerNorm eps
//!   1e-5, sum of the self block and the two cross blocks (whose softmax is computed inside the
//!   neighbour and applied to the current view's values), one iteration, added to the input.

use crate::device::Device;
use crate::error::Result;
use crate::nn::{LayerNorm, Linear, Vars};
use crate::tensor::Tensor;

use crate::data::sample::VIEWS;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AttentionMode {
    None,
    #[serde(rename = "self")]
    SelfJoint,
    Adjacent,
    Reference,
}

/// Multi-head attention with its own projections: q from `x`, k and v from `kv`.
pub struct Attn {
    pub q: Linear,
    pub k: Linear,
    pub v: Linear,
    pub proj: Linear,
    pub heads: usize,
}

impl Attn {
    fn load(vars: &Vars, c: usize, heads: usize, qkv_bias: bool) -> Result<Attn> {
        Ok(Attn {
            q: Linear::load(&vars.pp("q"), c, c, qkv_bias)?,
            k: Linear::load(&vars.pp("k"), c, c, qkv_bias)?,
            v: Linear::load(&vars.pp("v"), c, c, qkv_bias)?,
            proj: Linear::load(&vars.pp("proj"), c, c, true)?,
            heads,
        })
    }

    /// q_in (N, Tq, C), k_in (N, Tk, C), v_in (N, Tk, C) -> (N, Tq, C)
    pub fn forward(&self, q_in: &Tensor, k_in: &Tensor, v_in: &Tensor) -> Tensor {
        let (n, tq, c) = (q_in.dim(0), q_in.dim(1), q_in.dim(2));
        let tk = k_in.dim(1);
        let hd = c / self.heads;
        let split =
            |t: Tensor, len: usize| t.reshape(&[n, len, self.heads, hd]).permute(&[0, 2, 1, 3]);
        let q = split(self.q.forward(q_in), tq);
        let k = split(self.k.forward(k_in), tk);
        let v = split(self.v.forward(v_in), tk);
        let o = q
            .attention(&k, &v, 1.0 / (hd as f32).sqrt())
            .permute(&[0, 2, 1, 3])
            .reshape(&[n, tq, c]);
        self.proj.forward(&o)
    }
}

pub struct Mlp {
    pub fc1: Linear,
    pub fc2: Linear,
}

impl Mlp {
    fn load(vars: &Vars, c: usize) -> Result<Mlp> {
        Ok(Mlp {
            fc1: Linear::load(&vars.pp("fc1"), c, 4 * c, true)?,
            fc2: Linear::load(&vars.pp("fc2"), 4 * c, c, true)?,
        })
    }
    fn forward(&self, x: &Tensor) -> Tensor {
        self.fc2.forward(&self.fc1.forward_gelu(x))
    }
}

/// A pre-norm block: x + attn(norm_q(x), norm_kv(kv)) then + mlp(norm2(.)).
pub struct Block {
    pub norm_q: LayerNorm,
    pub norm_kv: Option<LayerNorm>,
    pub attn: Attn,
    pub norm2: LayerNorm,
    pub mlp: Mlp,
}

impl Block {
    fn load(vars: &Vars, c: usize, heads: usize, cross: bool, qkv_bias: bool) -> Result<Block> {
        let ln = |n: &str| LayerNorm::load(&vars.pp(n), c, 1e-5);
        Ok(Block {
            norm_q: ln("norm1")?,
            norm_kv: if cross { Some(ln("norm_adj")?) } else { None },
            attn: Attn::load(&vars.pp("attn"), c, heads, qkv_bias)?,
            norm2: ln("norm2")?,
            mlp: Mlp::load(&vars.pp("mlp"), c)?,
        })
    }
    fn finish(&self, x: Tensor) -> Tensor {
        x.add(&self.mlp.forward(&self.norm2.forward(&x)))
    }
}

pub struct CrossView {
    pub mode: AttentionMode,
    /// SelfJoint and Adjacent: the block; Reference: the self block.
    pub block: Block,
    /// Reference only: the cross block shared by both neighbours.
    pub cross: Option<Block>,
}

/// (B*6, C, H, W) -> tokens (B*6, H*W, C)
fn tokens(x: &Tensor) -> Tensor {
    let (n, c, h, w) = (x.dim(0), x.dim(1), x.dim(2), x.dim(3));
    x.reshape(&[n, c, h * w]).permute(&[0, 2, 1])
}

/// tokens (B*6, H*W, C) -> (B*6, C, H, W)
fn untokens(t: &Tensor, h: usize, w: usize) -> Tensor {
    let (n, c) = (t.dim(0), t.dim(2));
    t.permute(&[0, 2, 1]).reshape(&[n, c, h, w])
}

/// Indices of each view's previous and next neighbour on the b-major view axis.
fn neighbours(dev: &Device, n: usize, step: usize) -> Result<Tensor> {
    Tensor::constant(dev, &format!("mdpt neighbours {n} +{step}"), || {
        let idx: Vec<f32> = (0..n)
            .map(|i| ((i / VIEWS) * VIEWS + (i % VIEWS + step) % VIEWS) as f32)
            .collect();
        Tensor::from_slice(dev, &idx, &[n])
    })
}

/// `sine_position(h, w, c)` repeated `views` times, as a [1, views * h * w, c] tensor uploaded
/// once per device.
fn sine_tensor(dev: &Device, h: usize, w: usize, c: usize, views: usize) -> Result<Tensor> {
    Tensor::constant(dev, &format!("mdpt sine {h}x{w}x{c} x{views}"), || {
        let pos = sine_position(h, w, c).repeat(views);
        Tensor::from_slice(dev, &pos, &[1, views * h * w, c])
    })
}

/// DETR's PositionEmbeddingSine (normalize False, temperature 1e4) for an H x W map: (H*W, C), the
/// first C/2 channels from y, the rest from x, sin on even and cos on odd feature indices.
pub fn sine_position(h: usize, w: usize, c: usize) -> Vec<f32> {
    let npf = c / 2;
    let mut out = vec![0f32; h * w * c];
    for y in 0..h {
        for x in 0..w {
            for k in 0..npf {
                let dim_t = 10000f64.powf((2 * (k / 2)) as f64 / npf as f64);
                let (py, px) = ((y + 1) as f64 / dim_t, (x + 1) as f64 / dim_t);
                let f = |v: f64| if k % 2 == 0 { v.sin() } else { v.cos() };
                out[(y * w + x) * c + k] = f(py) as f32;
                out[(y * w + x) * c + npf + k] = f(px) as f32;
            }
        }
    }
    out
}

impl CrossView {
    pub fn load(
        vars: &Vars,
        mode: AttentionMode,
        c: usize,
        heads: usize,
    ) -> Result<Option<CrossView>> {
        Ok(match mode {
            AttentionMode::None => None,
            AttentionMode::SelfJoint | AttentionMode::Adjacent => Some(CrossView {
                mode,
                block: Block::load(
                    &vars.pp("block"),
                    c,
                    heads,
                    mode == AttentionMode::Adjacent,
                    true,
                )?,
                cross: None,
            }),
            AttentionMode::Reference => Some(CrossView {
                mode,
                block: Block::load(&vars.pp("self_block"), c, heads, false, false)?,
                cross: Some(Block::load(&vars.pp("cross_block"), c, heads, true, false)?),
            }),
        })
    }

    /// level (B*6, C, H, W) -> (B*6, C, H, W), including the residual.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (n, c, h, w) = (x.dim(0), x.dim(1), x.dim(2), x.dim(3));
        assert_eq!(
            n % VIEWS,
            0,
            "cross-view attention needs batches of {VIEWS} views, got {n}"
        );
        let t = tokens(x);
        let dev = x.device();
        let out = match self.mode {
            AttentionMode::None => unreachable!("no block for mode none"),
            AttentionMode::SelfJoint => {
                let joint = t.reshape(&[n / VIEWS, VIEWS * h * w, c]);
                // SimpleCVT: view 0's sine encoding repeated for every view.
                let pos = sine_tensor(dev, h, w, c, VIEWS)?;
                let y = self.block.norm_q.forward(&joint);
                let qk = y.add(&pos);
                let y = self
                    .block
                    .finish(joint.add(&self.block.attn.forward(&qk, &qk, &y)));
                y.reshape(&[n, h * w, c])
            }
            AttentionMode::Adjacent => {
                let adj = Tensor::concat(
                    &[
                        t.index_select(0, &neighbours(dev, n, VIEWS - 1)?),
                        t.index_select(0, &neighbours(dev, n, 1)?),
                    ],
                    1,
                );
                let q = self.block.norm_q.forward(&t);
                let kv = self
                    .block
                    .norm_kv
                    .as_ref()
                    .expect("adjacent block has norm_adj")
                    .forward(&adj);
                self.block
                    .finish(t.add(&self.block.attn.forward(&q, &kv, &kv)))
            }
            AttentionMode::Reference => self.reference(&t, h, w)?,
        };
        let y = untokens(&out, h, w);
        Ok(if self.mode == AttentionMode::Reference {
            x.add(&y)
        } else {
            y
        })
    }

    /// SimpleAdj with one iteration: self_out + cross(prev) + cross(next).
    fn reference(&self, t: &Tensor, h: usize, w: usize) -> Result<Tensor> {
        let (n, c) = (t.dim(0), t.dim(2));
        let dev = t.device();
        let pos = sine_tensor(dev, h, w, c, 1)?;
        let sb = &self.block;
        let y = sb.norm_q.forward(t);
        let qk = y.add(&pos);
        let self_out = sb.finish(t.add(&sb.attn.forward(&qk, &qk, &y)));
        let cb = self
            .cross
            .as_ref()
            .expect("reference mode has a cross block");
        let cur = cb.norm_q.forward(t);
        let mut total = self_out;
        for step in [VIEWS - 1, 1] {
            let adj = cb
                .norm_kv
                .as_ref()
                .expect("cross block has norm_adj")
                .forward(&t.index_select(0, &neighbours(dev, n, step)?));
            let qk = adj.add(&pos);
            total = total.add(&cb.finish(t.add(&cb.attn.forward(&qk, &qk, &cur))));
        }
        Ok(total)
    }
}

#[cfg(test)]
mod tests {
    use super::sine_position;

    /// DETR's PositionEmbeddingSine by hand for C = 8 (4 features per axis): feature k uses
    /// dim_t = 10000^(2 floor(k/2) / 4), i.e. 1, 1, 100, 100; positions count from 1.
    #[test]
    fn sine_position_matches_detr_by_hand() {
        let (h, w, c) = (2, 3, 8);
        let p = sine_position(h, w, c);
        let at = |y: usize, x: usize, k: usize| p[(y * w + x) * c + k] as f64;
        // (y, x) = (0, 0): y = 1, x = 1.
        let want = [1f64.sin(), 1f64.cos(), 0.01f64.sin(), 0.01f64.cos()];
        for k in 0..4 {
            assert!((at(0, 0, k) - want[k]).abs() < 1e-7, "y feature {k}");
            assert!((at(0, 0, 4 + k) - want[k]).abs() < 1e-7, "x feature {k}");
        }
        // (y, x) = (1, 2): y = 2 for the first half, x = 3 for the second.
        assert!((at(1, 2, 0) - 2f64.sin()).abs() < 1e-7);
        assert!((at(1, 2, 3) - 0.02f64.cos()).abs() < 1e-7);
        assert!((at(1, 2, 4) - 3f64.sin()).abs() < 1e-7);
        assert!((at(1, 2, 6) - 0.03f64.sin()).abs() < 1e-7);
    }
}

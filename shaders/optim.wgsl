// AdamW step in place, as torch.optim.AdamW (amsgrad off, maximize off):
//   p <- p * (1 - lr * wd)
//   m <- b1 m + (1 - b1) g;   v <- b2 v + (1 - b2) g^2
//   p <- p - (lr / bc1) * m / (sqrt(v) / sqrt(bc2) + eps),  bc_i = 1 - b_i^t
#include "common/index.wgsl"

struct Params {
    n: u32,
    lr: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    weight_decay: f32,
    bc1: f32,
    bc2_sqrt: f32,
    g_off: u32,
}
@group(0) @binding(0) var<storage, read> params: Params;
@group(0) @binding(1) var<storage, read> grad: array<f32>;          // (n)
@group(0) @binding(2) var<storage, read_write> param: array<f32>;   // (n)
@group(0) @binding(3) var<storage, read_write> m: array<f32>;       // (n)
@group(0) @binding(4) var<storage, read_write> v: array<f32>;       // (n)

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    for (var k = 0u; k < ELEMS_PER_THREAD; k++) {
        let i = chunk_id(wg, nwg, lid, k);
        if (i >= p.n) { return; }
        let g = grad[p.g_off + i];
        var w = param[i] * (1.0 - p.lr * p.weight_decay);
        let mi = p.beta1 * m[i] + (1.0 - p.beta1) * g;
        let vi = p.beta2 * v[i] + (1.0 - p.beta2) * g * g;
        m[i] = mi;
        v[i] = vi;
        param[i] = w - (p.lr / p.bc1) * mi / (sqrt(vi) / p.bc2_sqrt + p.eps);
    }
}

// The optimizer's kernels over several parameters per dispatch: SLOTS tensors (6; 1 where the
// adapter binds fewer than 25 storage buffers per stage, ONE), whose elements follow each other
// in one index range: slot s holds elements end[s - 1] .. end[s] (end[-1] = 0).
//
// ADAMW: one AdamW step in place for each slot's parameter, as torch.optim.AdamW (amsgrad off,
// maximize off), with the slot's learning rate:
//   p <- p * (1 - lr * wd)
//   m <- b1 m + (1 - b1) g;   v <- b2 v + (1 - b2) g^2
//   p <- p - (lr / bc1) * m / (sqrt(v) / sqrt(bc2) + eps),  bc_i = 1 - b_i^t
// Bindings: the parameter block, the gradients g0.. (read, from g_off[s]), then per slot its
// parameter, first moment and second moment (read-write).
//
// NONFINITE: flag[0] |= 1 when any element of any slot's tensor (read from g_off[s]) is NaN or
// infinite (exponent bits all set): the trainer's gradient check, one flag word for all of them.
// Bindings: the parameter block, the tensors g0.., the flag word.
#include "common/index.wgsl"

#ifdef ONE
const SLOTS: u32 = 1u;
#else
const SLOTS: u32 = 6u;
#endif

struct Params {
    n: u32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    weight_decay: f32,
    bc1: f32,
    bc2_sqrt: f32,
    lr: array<f32, 6>,
    end: array<u32, 6>,
    g_off: array<u32, 6>,
}
@group(0) @binding(0) var<storage, read> params: Params;

#ifdef NONFINITE
@group(0) @binding(1) var<storage, read> g0: array<u32>;
#ifdef ONE
@group(0) @binding(2) var<storage, read_write> flag: array<atomic<u32>>;
#else
@group(0) @binding(2) var<storage, read> g1: array<u32>;
@group(0) @binding(3) var<storage, read> g2: array<u32>;
@group(0) @binding(4) var<storage, read> g3: array<u32>;
@group(0) @binding(5) var<storage, read> g4: array<u32>;
@group(0) @binding(6) var<storage, read> g5: array<u32>;
@group(0) @binding(7) var<storage, read_write> flag: array<atomic<u32>>;
#endif
#else
@group(0) @binding(1) var<storage, read> g0: array<f32>;
#ifdef ONE
@group(0) @binding(2) var<storage, read_write> p0: array<f32>;
@group(0) @binding(3) var<storage, read_write> m0: array<f32>;
@group(0) @binding(4) var<storage, read_write> v0: array<f32>;
#else
@group(0) @binding(2) var<storage, read> g1: array<f32>;
@group(0) @binding(3) var<storage, read> g2: array<f32>;
@group(0) @binding(4) var<storage, read> g3: array<f32>;
@group(0) @binding(5) var<storage, read> g4: array<f32>;
@group(0) @binding(6) var<storage, read> g5: array<f32>;
@group(0) @binding(7) var<storage, read_write> p0: array<f32>;
@group(0) @binding(8) var<storage, read_write> m0: array<f32>;
@group(0) @binding(9) var<storage, read_write> v0: array<f32>;
@group(0) @binding(10) var<storage, read_write> p1: array<f32>;
@group(0) @binding(11) var<storage, read_write> m1: array<f32>;
@group(0) @binding(12) var<storage, read_write> v1: array<f32>;
@group(0) @binding(13) var<storage, read_write> p2: array<f32>;
@group(0) @binding(14) var<storage, read_write> m2: array<f32>;
@group(0) @binding(15) var<storage, read_write> v2: array<f32>;
@group(0) @binding(16) var<storage, read_write> p3: array<f32>;
@group(0) @binding(17) var<storage, read_write> m3: array<f32>;
@group(0) @binding(18) var<storage, read_write> v3: array<f32>;
@group(0) @binding(19) var<storage, read_write> p4: array<f32>;
@group(0) @binding(20) var<storage, read_write> m4: array<f32>;
@group(0) @binding(21) var<storage, read_write> v4: array<f32>;
@group(0) @binding(22) var<storage, read_write> p5: array<f32>;
@group(0) @binding(23) var<storage, read_write> m5: array<f32>;
@group(0) @binding(24) var<storage, read_write> v5: array<f32>;
#endif

// (p, m, v) after one step from (g, p, m, v) at learning rate lr.
fn adamw(p: Params, lr: f32, g: f32, w: f32, m: f32, v: f32) -> vec3<f32> {
    let mi = p.beta1 * m + (1.0 - p.beta1) * g;
    let vi = p.beta2 * v + (1.0 - p.beta2) * g * g;
    let decayed = w * (1.0 - lr * p.weight_decay);
    return vec3<f32>(decayed - (lr / p.bc1) * mi / (sqrt(vi) / p.bc2_sqrt + p.eps), mi, vi);
}
#endif

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
#ifdef NONFINITE
    var bad = false;
#endif
    for (var k = 0u; k < ELEMS_PER_THREAD; k++) {
        let i = chunk_id(wg, nwg, lid, k);
        if (i >= p.n) { break; }
        // The slot holding element i, and i's index in it.
        var s = 0u;
        for (var t = 0u; t + 1u < SLOTS; t++) {
            if (i >= p.end[t]) { s = t + 1u; }
        }
        var start = 0u;
        if (s > 0u) { start = p.end[s - 1u]; }
        let j = i - start;
        let gi = p.g_off[s] + j;
#ifdef NONFINITE
        var bits = 0u;
        switch s {
            case 0u: { bits = g0[gi]; }
#ifndef ONE
            case 1u: { bits = g1[gi]; }
            case 2u: { bits = g2[gi]; }
            case 3u: { bits = g3[gi]; }
            case 4u: { bits = g4[gi]; }
            case 5u: { bits = g5[gi]; }
#endif
            default: {}
        }
        bad = bad || (bits & 0x7f800000u) == 0x7f800000u;
#else
        let lr = p.lr[s];
        switch s {
            case 0u: { let r = adamw(p, lr, g0[gi], p0[j], m0[j], v0[j]); p0[j] = r.x; m0[j] = r.y; v0[j] = r.z; }
#ifndef ONE
            case 1u: { let r = adamw(p, lr, g1[gi], p1[j], m1[j], v1[j]); p1[j] = r.x; m1[j] = r.y; v1[j] = r.z; }
            case 2u: { let r = adamw(p, lr, g2[gi], p2[j], m2[j], v2[j]); p2[j] = r.x; m2[j] = r.y; v2[j] = r.z; }
            case 3u: { let r = adamw(p, lr, g3[gi], p3[j], m3[j], v3[j]); p3[j] = r.x; m3[j] = r.y; v3[j] = r.z; }
            case 4u: { let r = adamw(p, lr, g4[gi], p4[j], m4[j], v4[j]); p4[j] = r.x; m4[j] = r.y; v4[j] = r.z; }
            case 5u: { let r = adamw(p, lr, g5[gi], p5[j], m5[j], v5[j]); p5[j] = r.x; m5[j] = r.y; v5[j] = r.z; }
#endif
            default: {}
        }
#endif
    }
#ifdef NONFINITE
    if (bad) { atomicOr(&flag[0], 1u); }
#endif
}

// LayerNorm over the last axis of contiguous rows (two-pass mean and variance, biased variance).
// One 64-wide workgroup per row, or with ROW_PER_THREAD one invocation per row (no barriers: the
// better shape for short rows and on CPU adapters, where workgroups and barriers are costly).
// FORWARD: y = (x - mean) * rstd [* w + b with AFFINE].
// BACKWARD: dx = rstd * (gw - mean(gw) - xhat * mean(gw * xhat)), gw = g [* w with AFFINE];
// with DW also g * xhat after dx in y (rows, d), the per-row terms of the weight's gradient.
// TEX (with ROW_PER_THREAD, d a multiple of 4): every input was copied into an rgba32float array
// texture in the flat layout of device::TexLayout::Flat4 (vec4 i at (i % 16, (i / 16) % 16384,
// layer i / 2^18)) and a row is read as d / 4 texel fetches: on lavapipe a fetch is a SIMD gather,
// a storage load at per-lane addresses a loop over the lanes.
#include "common/index.wgsl"

struct Params {
    rows: u32,
    d: u32,
    eps: f32,
}
@group(0) @binding(0) var<storage, read> params: Params;
#ifdef TEX
@group(0) @binding(1) var tx: texture_2d_array<f32>;              // (rows, d / 4)
#ifdef AFFINE
@group(0) @binding(2) var tw: texture_2d_array<f32>;              // (d / 4)
@group(0) @binding(3) var tbg: texture_2d_array<f32>;             // FORWARD: b (d / 4); else g (rows, d / 4)
@group(0) @binding(4) var<storage, read_write> y: array<vec4<f32>>;
#else
#ifdef FORWARD
@group(0) @binding(2) var<storage, read_write> y: array<vec4<f32>>;
#else
@group(0) @binding(2) var tbg: texture_2d_array<f32>;             // g (rows, d / 4)
@group(0) @binding(3) var<storage, read_write> y: array<vec4<f32>>;
#endif
#endif

fn weight4(k: u32) -> vec4<f32> {
#ifdef AFFINE
    return flat4(tw, k);
#else
    return vec4<f32>(1.0);
#endif
}

fn sum4(v: vec4<f32>) -> f32 {
    return v.x + v.y + v.z + v.w;
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let row = linear_id(wg, nwg, lid, 64u);
    if (row >= p.rows) { return; }
    let d4 = p.d / 4u;
    let base = row * d4;
    let inv_d = 1.0 / f32(p.d);
    var s = vec4<f32>(0.0);
    for (var k = 0u; k < d4; k++) { s += flat4(tx, base + k); }
    let mean = sum4(s) * inv_d;
    var v = vec4<f32>(0.0);
    for (var k = 0u; k < d4; k++) { let c = flat4(tx, base + k) - mean; v += c * c; }
    let rstd = inverseSqrt(sum4(v) * inv_d + p.eps);
#ifdef FORWARD
    for (var k = 0u; k < d4; k++) {
        var o = (flat4(tx, base + k) - mean) * rstd;
#ifdef AFFINE
        o = o * flat4(tw, k) + flat4(tbg, k);
#endif
        y[base + k] = o;
    }
#else
    var s1 = vec4<f32>(0.0);
    var s2 = vec4<f32>(0.0);
    for (var k = 0u; k < d4; k++) {
        let gw = flat4(tbg, base + k) * weight4(k);
        s1 += gw;
        s2 += gw * (flat4(tx, base + k) - mean) * rstd;
    }
    let m1 = sum4(s1) * inv_d;
    let m2 = sum4(s2) * inv_d;
    for (var k = 0u; k < d4; k++) {
        let xhat = (flat4(tx, base + k) - mean) * rstd;
        let g = flat4(tbg, base + k);
        y[base + k] = rstd * (g * weight4(k) - m1 - xhat * m2);
#ifdef DW
        y[p.rows * d4 + base + k] = g * xhat;
#endif
    }
#endif
}
#else
@group(0) @binding(1) var<storage, read> x: array<f32>;           // (rows, d)
#ifdef AFFINE
@group(0) @binding(2) var<storage, read> w: array<f32>;           // (d)
#ifdef FORWARD
@group(0) @binding(3) var<storage, read> b: array<f32>;           // (d)
@group(0) @binding(4) var<storage, read_write> y: array<f32>;     // (rows, d)
#else
@group(0) @binding(3) var<storage, read> g: array<f32>;           // (rows, d)
@group(0) @binding(4) var<storage, read_write> y: array<f32>;     // dx (rows, d)
#endif
#else
#ifdef FORWARD
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
#else
@group(0) @binding(2) var<storage, read> g: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;
#endif
#endif

fn weight(k: u32) -> f32 {
#ifdef AFFINE
    return w[k];
#else
    return 1.0;
#endif
}

#ifdef ROW_PER_THREAD
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let row = linear_id(wg, nwg, lid, 64u);
    if (row >= p.rows) { return; }
    let base = row * p.d;
    let inv_d = 1.0 / f32(p.d);
    var s = 0.0;
    for (var k = 0u; k < p.d; k++) { s += x[base + k]; }
    let mean = s * inv_d;
    var v = 0.0;
    for (var k = 0u; k < p.d; k++) { let c = x[base + k] - mean; v += c * c; }
    let rstd = inverseSqrt(v * inv_d + p.eps);
#ifdef FORWARD
    for (var k = 0u; k < p.d; k++) {
        var o = (x[base + k] - mean) * rstd;
#ifdef AFFINE
        o = o * w[k] + b[k];
#endif
        y[base + k] = o;
    }
#else
    var s1 = 0.0;
    var s2 = 0.0;
    for (var k = 0u; k < p.d; k++) {
        let gw = g[base + k] * weight(k);
        s1 += gw;
        s2 += gw * (x[base + k] - mean) * rstd;
    }
    let m1 = s1 * inv_d;
    let m2 = s2 * inv_d;
    for (var k = 0u; k < p.d; k++) {
        let xhat = (x[base + k] - mean) * rstd;
        y[base + k] = rstd * (g[base + k] * weight(k) - m1 - xhat * m2);
#ifdef DW
        y[p.rows * p.d + base + k] = g[base + k] * xhat;
#endif
    }
#endif
}
#else
var<workgroup> part: array<f32, 64>;

fn reduce_sum(v: f32, lid: u32) -> f32 {
    part[lid] = v;
    workgroupBarrier();
    for (var s = 32u; s > 0u; s >>= 1u) {
        if (lid < s) { part[lid] = part[lid] + part[lid + s]; }
        workgroupBarrier();
    }
    let r = part[0];
    workgroupBarrier();
    return r;
}


@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let row = linear_group(wg, nwg);
    if (row >= p.rows) { return; }
    let base = row * p.d;
    let inv_d = 1.0 / f32(p.d);
    var s = 0.0;
    for (var k = lid; k < p.d; k += 64u) { s += x[base + k]; }
    let mean = reduce_sum(s, lid) * inv_d;
    var v = 0.0;
    for (var k = lid; k < p.d; k += 64u) { let c = x[base + k] - mean; v += c * c; }
    let rstd = inverseSqrt(reduce_sum(v, lid) * inv_d + p.eps);
#ifdef FORWARD
    for (var k = lid; k < p.d; k += 64u) {
        var o = (x[base + k] - mean) * rstd;
#ifdef AFFINE
        o = o * w[k] + b[k];
#endif
        y[base + k] = o;
    }
#else
    var s1 = 0.0;
    var s2 = 0.0;
    for (var k = lid; k < p.d; k += 64u) {
        let gw = g[base + k] * weight(k);
        s1 += gw;
        s2 += gw * (x[base + k] - mean) * rstd;
    }
    let m1 = reduce_sum(s1, lid) * inv_d;
    let m2 = reduce_sum(s2, lid) * inv_d;
    for (var k = lid; k < p.d; k += 64u) {
        let xhat = (x[base + k] - mean) * rstd;
        y[base + k] = rstd * (g[base + k] * weight(k) - m1 - xhat * m2);
#ifdef DW
        y[p.rows * p.d + base + k] = g[base + k] * xhat;
#endif
    }
#endif
}
#endif
#endif

// Sum or max over the trailing `r` elements of each of `n_out` rows of a strided view.
// The view's logical index of (row o, element k) is o * r + k, decoded through (shape, strides).
// Variants: ROWS2D (a 2-D view, one thread per row, no decoding), ROW_PER_THREAD (short rows) or one
// 64-wide workgroup per row (with STEP2D a 2-D view walked without decoding); OP_SUM or OP_MAX.
#include "common/index.wgsl"

// NDIM: the (collapsed) rank, a define so the index loops unroll; the parameter block's ndim otherwise.
#ifndef NDIM
#define NDIM p.ndim
#endif

struct Params {
    n_out: u32,
    r: u32,
    ndim: u32,
    offset: u32,
    shape: array<u32, 6>,
    strides: array<i32, 6>,
}
@group(0) @binding(0) var<storage, read> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;        // view (n_out * r elements)
@group(0) @binding(2) var<storage, read_write> out: array<f32>; // (n_out)

fn load(p: Params, o: u32, k: u32) -> f32 {
    return x[at(coords(o * p.r + k, NDIM, p.shape), NDIM, p.strides, p.offset)];
}

#ifdef OP_SUM
const INIT: f32 = 0.0;
fn combine(a: f32, b: f32) -> f32 { return a + b; }
#endif
#ifdef OP_MAX
const INIT: f32 = -3.4028234663852886e38;
fn combine(a: f32, b: f32) -> f32 { return max(a, b); }
#endif

#ifdef ROWS2D
// A 2-D view (n_out, r) with strides (strides[0], strides[1]): one thread per output row walks it by
// pointer steps, with no index decoding (the column sums of a bias gradient, where neighbouring
// threads read neighbouring elements).
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let o = linear_id(wg, nwg, lid, 64u);
    if (o >= p.n_out) { return; }
    var e = i32(p.offset) + i32(o) * p.strides[0];
    let step = p.strides[1];
    let r = p.r;
    var acc = INIT;
    for (var k = 0u; k < r; k++) {
        acc = combine(acc, x[u32(e)]);
        e += step;
    }
    out[o] = acc;
}
#else
#ifdef ROW_PER_THREAD
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let o = linear_id(wg, nwg, lid, 64u);
    if (o >= p.n_out) { return; }
    var acc = INIT;
    for (var k = 0u; k < p.r; k++) {
        acc = combine(acc, load(p, o, k));
    }
    out[o] = acc;
}
#else
var<workgroup> part: array<f32, 64>;
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let o = linear_group(wg, nwg);
    if (o >= p.n_out) { return; }
    var acc = INIT;
#ifdef STEP2D
    // A 2-D view (n_out, r): pointer steps of 64 elements along the row, no index decoding.
    var e = i32(p.offset) + i32(o) * p.strides[0] + i32(lid) * p.strides[1];
    let step = 64 * p.strides[1];
    for (var k = lid; k < p.r; k += 64u) {
        acc = combine(acc, x[u32(e)]);
        e += step;
    }
#else
    for (var k = lid; k < p.r; k += 64u) {
        acc = combine(acc, load(p, o, k));
    }
#endif
    part[lid] = acc;
    workgroupBarrier();
    for (var s = 32u; s > 0u; s >>= 1u) {
        if (lid < s) { part[lid] = combine(part[lid], part[lid + s]); }
        workgroupBarrier();
    }
    if (lid == 0u) { out[o] = part[0]; }
}
#endif
#endif

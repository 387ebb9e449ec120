// Data movement. COPY: strided view -> strided view (contiguous results, concat into a region).
// PAD: constant padding of a strided view. INDEX_SELECT / INDEX_ADD: gather along an axis and its
// adjoint (a gather over the index list, so no atomics are needed).
#include "common/index.wgsl"

// NDIM: the (collapsed) rank, a define so the index loops unroll; the parameter block's ndim otherwise.
#ifndef NDIM
#define NDIM p.ndim
#endif

#ifdef COPY
struct Params {
    n: u32,
    ndim: u32,
    src_off: u32,
    dst_off: u32,
    shape: array<u32, 6>,
    src_strides: array<i32, 6>,
    dst_strides: array<i32, 6>,
    step: array<u32, 6>,        // the digits of 64 in `shape` (see `advance`)
}
@group(0) @binding(0) var<storage, read> params: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let shape = p.shape;
    let step = p.step;
    var c = coords(chunk_id(wg, nwg, lid, 0u), NDIM, shape);
    for (var k = 0u; k < ELEMS_PER_THREAD; k++) {
        let i = chunk_id(wg, nwg, lid, k);
        if (i >= p.n) { return; }
        dst[at(c, NDIM, p.dst_strides, p.dst_off)] = src[at(c, NDIM, p.src_strides, p.src_off)];
        c = advance(c, step, NDIM, shape);
    }
}
#endif

#ifdef PAD
struct Params {
    n: u32,
    ndim: u32,
    src_off: u32,
    value: f32,
    shape: array<u32, 6>,       // output shape
    before: array<u32, 6>,
    src_shape: array<u32, 6>,
    src_strides: array<i32, 6>,
    step: array<u32, 6>,        // the digits of 64 in `shape` (see `advance`)
}
@group(0) @binding(0) var<storage, read> params: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let shape = p.shape;
    let step = p.step;
    var co = coords(chunk_id(wg, nwg, lid, 0u), NDIM, shape);
    for (var k = 0u; k < ELEMS_PER_THREAD; k++) {
        let i = chunk_id(wg, nwg, lid, k);
        if (i >= p.n) { return; }
        var c = co;
        co = advance(co, step, NDIM, shape);
        var inside = true;
        for (var d = 0u; d < NDIM; d++) {
            let s = i32(c[d]) - i32(p.before[d]);
            inside = inside && s >= 0 && s < i32(p.src_shape[d]);
            c[d] = u32(max(s, 0));
        }
        var v = p.value;
        if (inside) { v = src[at(c, NDIM, p.src_strides, p.src_off)]; }
        dst[i] = v;
    }
}
#endif

#ifdef INDEX
struct Params {
    n: u32,
    src_len: u32,    // rows of src along the axis
    dst_len: u32,    // rows of dst along the axis
    inner: u32,
    n_idx: u32,
    src_off: u32,
}
@group(0) @binding(0) var<storage, read> params: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;      // (outer, src_len, inner)
@group(0) @binding(2) var<storage, read> idx: array<f32>;      // (n_idx) row indices
@group(0) @binding(3) var<storage, read_write> dst: array<f32>; // (outer, dst_len, inner)
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    for (var k = 0u; k < ELEMS_PER_THREAD; k++) {
        let i = chunk_id(wg, nwg, lid, k);
        if (i >= p.n) { return; }
        let inner = i % p.inner;
        let j = (i / p.inner) % p.dst_len;
        let o = i / (p.inner * p.dst_len);
    #ifdef INDEX_SELECT
        let row = u32(idx[j]);
        dst[i] = src[p.src_off + (o * p.src_len + row) * p.inner + inner];
    #else
        // INDEX_ADD: dst row j sums every src row t whose index is j.
        var acc = 0.0;
        for (var t = 0u; t < p.n_idx; t++) {
            if (u32(idx[t]) == j) {
                acc += src[p.src_off + (o * p.src_len + t) * p.inner + inner];
            }
        }
        dst[i] = acc;
    #endif
    }
}
#endif

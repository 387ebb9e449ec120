// Softmax over the last axis of contiguous rows: y = exp(x - max) / sum(exp(x - max)), taken over the
// first n entries of each row (n = d for a plain softmax; the rest are written as 0).
// One 64-wide workgroup per row, or with ROW_PER_THREAD one invocation per row.
#include "common/index.wgsl"

struct Params {
    rows: u32,
    d: u32,
    offset: u32,
    n: u32,
}
@group(0) @binding(0) var<storage, read> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;          // (rows, d)
@group(0) @binding(2) var<storage, read_write> y: array<f32>;    // (rows, d)

#ifdef ROW_PER_THREAD
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let row = linear_id(wg, nwg, lid, 64u);
    if (row >= p.rows) { return; }
    let base = p.offset + row * p.d;
    var m = -3.4028234663852886e38;
    for (var k = 0u; k < p.n; k++) { m = max(m, x[base + k]); }
    var s = 0.0;
    for (var k = 0u; k < p.n; k++) { s += exp(x[base + k] - m); }
    let inv = 1.0 / s;
    let ob = row * p.d;
    for (var k = 0u; k < p.n; k++) { y[ob + k] = exp(x[base + k] - m) * inv; }
    for (var k = p.n; k < p.d; k++) { y[ob + k] = 0.0; }
}
#else
var<workgroup> part: array<f32, 64>;

fn reduce_max(v: f32, lid: u32) -> f32 {
    part[lid] = v;
    workgroupBarrier();
    for (var s = 32u; s > 0u; s >>= 1u) {
        if (lid < s) { part[lid] = max(part[lid], part[lid + s]); }
        workgroupBarrier();
    }
    let r = part[0];
    workgroupBarrier();
    return r;
}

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
    let base = p.offset + row * p.d;
    var m = -3.4028234663852886e38;
    for (var k = lid; k < p.n; k += 64u) { m = max(m, x[base + k]); }
    m = reduce_max(m, lid);
    var s = 0.0;
    for (var k = lid; k < p.n; k += 64u) { s += exp(x[base + k] - m); }
    s = reduce_sum(s, lid);
    let inv = 1.0 / s;
    let ob = row * p.d;
    for (var k = lid; k < p.d; k += 64u) { y[ob + k] = select(0.0, exp(x[base + k] - m) * inv, k < p.n); }
}
#endif

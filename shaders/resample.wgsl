// 1-D resampling along one axis by a table: out[o, j, i] = sum_t w[j, t] * x[o, idx[j, t], i].
// x is contiguous (outer, in_len, inner); the table is (out_len, taps, 2) holding (index, weight).
// Interpolation (nearest, bilinear, bicubic) is two such passes; the backward uses the adjoint table.
#include "common/index.wgsl"

struct Params {
    n: u32,
    in_len: u32,
    out_len: u32,
    inner: u32,
    taps: u32,
    x_off: u32,
}
@group(0) @binding(0) var<storage, read> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;          // (outer, in_len, inner)
@group(0) @binding(2) var<storage, read> table: array<f32>;      // (out_len, taps, 2)
@group(0) @binding(3) var<storage, read_write> out: array<f32>;  // (outer, out_len, inner)

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    for (var k = 0u; k < ELEMS_PER_THREAD; k++) {
        let i = chunk_id(wg, nwg, lid, k);
        if (i >= p.n) { return; }
        let inner = i % p.inner;
        let j = (i / p.inner) % p.out_len;
        let o = i / (p.inner * p.out_len);
        let base = p.x_off + o * p.in_len * p.inner + inner;
        var acc = 0.0;
        for (var t = 0u; t < p.taps; t++) {
            let e = (j * p.taps + t) * 2u;
            let w = table[e + 1u];
            if (w != 0.0) {
                acc += w * x[base + u32(table[e]) * p.inner];
            }
        }
        out[i] = acc;
    }
}

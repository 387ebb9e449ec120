// 1-D resampling along one axis by a table: out[o, j, i] = sum_t w[j, t] * x[o, idx[j, t], i].
// x is contiguous (outer, in_len, inner); the table is (out_len, TAPS, 2) holding (index, weight).
// Interpolation (nearest, bilinear, bicubic) is two such passes; the backward uses the adjoint table.
// A workgroup serves one output position j, so its taps are the same in every lane (loaded once,
// before any loop, as uniform values), and PER x 64 of the outer x inner positions m, which each
// invocation steps through 64 apart without dividing.
#include "common/index.wgsl"

struct Params {
    m: u32,          // outer * inner
    in_len: u32,
    out_len: u32,
    inner: u32,
    x_off: u32,
    chunks: u32,     // ceil(m / (64 PER))
    step_o: u32,     // 64 / inner
    step_i: u32,     // 64 % inner
}
@group(0) @binding(0) var<storage, read> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;          // (outer, in_len, inner)
@group(0) @binding(2) var<storage, read> table: array<f32>;      // (out_len, TAPS, 2)
@group(0) @binding(3) var<storage, read_write> out: array<f32>;  // (outer, out_len, inner)

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let g = linear_group(wg, nwg);
    let j = g % p.out_len;
    let chunk = g / p.out_len;
    if (chunk >= p.chunks) { return; }
    var src: array<u32, TAPS>;
    var w: array<f32, TAPS>;
    for (var t = 0u; t < TAPS; t++) {
        let e = (j * TAPS + t) * 2u;
        src[t] = u32(table[e]) * p.inner;
        w[t] = table[e + 1u];
    }
    var m = chunk * 64u * PER + lid;
    var o = m / p.inner;
    var i = m % p.inner;
    for (var k = 0u; k < PER; k++) {
        if (m >= p.m) { return; }
        let base = p.x_off + o * p.in_len * p.inner + i;
        var acc = 0.0;
        for (var t = 0u; t < TAPS; t++) {
            // Padding taps carry weight 0 (and a valid index): skipped, so inf * 0 adds nothing.
            acc += select(0.0, w[t] * x[base + src[t]], w[t] != 0.0);
        }
        out[(o * p.out_len + j) * p.inner + i] = acc;
        m += 64u;
        i += p.step_i;
        o += p.step_o;
        if (i >= p.inner) {
            i -= p.inner;
            o += 1u;
        }
    }
}

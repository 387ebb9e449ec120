// Fused scaled dot-product attention, one thread per query (or key) row, online softmax: the
// (Nq x Nk) score matrix is never stored. q (B, Nq, d), k and v (B, Nk, d), contiguous; D4 = d / 4.
// FORWARD: o = softmax(scale q k^T) v.     LSE: lse = logsumexp(scale q k^T) per query.
// GRAD_Q: dq = scale * sum_j p (dp - delta) k_j.   GRAD_KV: dk = scale * sum_i p (dp - delta) q_i,
// dv = sum_i p do_i; with p = exp(s - lse), dp = do_i . v_j, delta = do_i . o_i (see ops::attention).
#include "common/index.wgsl"

struct Params {
    b: u32,
    nq: u32,
    nk: u32,
    scale: f32,
    q_off: u32,     // vec4 offsets
    k_off: u32,
    v_off: u32,
    g_off: u32,
}
@group(0) @binding(0) var<storage, read> p: Params;
@group(0) @binding(1) var<storage, read> q: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> k: array<vec4<f32>>;

const NEG: f32 = -3.0e38;

#ifdef FORWARD
@group(0) @binding(3) var<storage, read> v: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> o: array<vec4<f32>>;   // (B, Nq, d)
#endif
#ifdef LSE
@group(0) @binding(3) var<storage, read_write> lse_out: array<f32>;   // (B, Nq)
#endif
#ifdef GRAD
@group(0) @binding(3) var<storage, read> v: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> dout: array<vec4<f32>>;      // (B, Nq, d)
@group(0) @binding(5) var<storage, read> lse: array<f32>;             // (B, Nq)
@group(0) @binding(6) var<storage, read> delta: array<f32>;           // (B, Nq)
@group(0) @binding(7) var<storage, read_write> grad: array<vec4<f32>>; // dq (B, Nq, d) or [dk; dv] (2, B, Nk, d)
#endif

fn dot_row(x: array<vec4<f32>, D4>, base: u32) -> f32 {
    var s = vec4<f32>(0.0);
    for (var e = 0u; e < D4; e++) { s += x[e] * k[base + e]; }
    return s.x + s.y + s.z + s.w;
}

#ifdef FORWARD
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let row = linear_id(wg, nwg, lid, 64u);
    if (row >= p.b * p.nq) { return; }
    let z = row / p.nq;
    var qr: array<vec4<f32>, D4>;
    var acc: array<vec4<f32>, D4>;
    for (var e = 0u; e < D4; e++) { qr[e] = q[p.q_off + row * D4 + e] * p.scale; acc[e] = vec4<f32>(0.0); }
    let kb = p.k_off + z * p.nk * D4;
    let vb = p.v_off + z * p.nk * D4;
    var m = NEG;
    var l = 0.0;
    for (var j = 0u; j < p.nk; j += 4u) {
        let j1 = min(j + 1u, p.nk - 1u);
        let j2 = min(j + 2u, p.nk - 1u);
        let j3 = min(j + 3u, p.nk - 1u);
        let s0 = dot_row(qr, kb + j * D4);
        let s1 = select(NEG, dot_row(qr, kb + j1 * D4), j + 1u < p.nk);
        let s2 = select(NEG, dot_row(qr, kb + j2 * D4), j + 2u < p.nk);
        let s3 = select(NEG, dot_row(qr, kb + j3 * D4), j + 3u < p.nk);
        let mn = max(m, max(max(s0, s1), max(s2, s3)));
        let corr = exp(m - mn);
        let p0 = exp(s0 - mn);
        let p1 = exp(s1 - mn);
        let p2 = exp(s2 - mn);
        let p3 = exp(s3 - mn);
        l = l * corr + p0 + p1 + p2 + p3;
        for (var e = 0u; e < D4; e++) {
            acc[e] = acc[e] * corr + p0 * v[vb + j * D4 + e] + p1 * v[vb + j1 * D4 + e]
                + p2 * v[vb + j2 * D4 + e] + p3 * v[vb + j3 * D4 + e];
        }
        m = mn;
    }
    let inv = 1.0 / l;
    for (var e = 0u; e < D4; e++) { o[row * D4 + e] = acc[e] * inv; }
}
#endif

#ifdef LSE
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let row = linear_id(wg, nwg, lid, 64u);
    if (row >= p.b * p.nq) { return; }
    let z = row / p.nq;
    var qr: array<vec4<f32>, D4>;
    for (var e = 0u; e < D4; e++) { qr[e] = q[p.q_off + row * D4 + e] * p.scale; }
    let kb = p.k_off + z * p.nk * D4;
    var m = NEG;
    var l = 0.0;
    for (var j = 0u; j < p.nk; j++) {
        let s = dot_row(qr, kb + j * D4);
        let mn = max(m, s);
        l = l * exp(m - mn) + exp(s - mn);
        m = mn;
    }
    lse_out[row] = m + log(l);
}
#endif

#ifdef GRAD_Q
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let row = linear_id(wg, nwg, lid, 64u);
    if (row >= p.b * p.nq) { return; }
    let z = row / p.nq;
    var qr: array<vec4<f32>, D4>;
    var dor: array<vec4<f32>, D4>;
    var acc: array<vec4<f32>, D4>;
    for (var e = 0u; e < D4; e++) {
        qr[e] = q[p.q_off + row * D4 + e] * p.scale;
        dor[e] = dout[p.g_off + row * D4 + e];
        acc[e] = vec4<f32>(0.0);
    }
    let kb = p.k_off + z * p.nk * D4;
    let vb = p.v_off + z * p.nk * D4;
    let ls = lse[row];
    let dl = delta[row];
    for (var j = 0u; j < p.nk; j++) {
        let pr = exp(dot_row(qr, kb + j * D4) - ls);
        var dp = vec4<f32>(0.0);
        for (var e = 0u; e < D4; e++) { dp += dor[e] * v[vb + j * D4 + e]; }
        let ds = pr * (dp.x + dp.y + dp.z + dp.w - dl);
        for (var e = 0u; e < D4; e++) { acc[e] += ds * k[kb + j * D4 + e]; }
    }
    for (var e = 0u; e < D4; e++) { grad[row * D4 + e] = acc[e] * p.scale; }
}
#endif

#ifdef GRAD_KV
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let row = linear_id(wg, nwg, lid, 64u);
    if (row >= p.b * p.nk) { return; }
    let z = row / p.nk;
    var kr: array<vec4<f32>, D4>;
    var vr: array<vec4<f32>, D4>;
    var dk: array<vec4<f32>, D4>;
    var dv: array<vec4<f32>, D4>;
    for (var e = 0u; e < D4; e++) {
        kr[e] = k[p.k_off + row * D4 + e];
        vr[e] = v[p.v_off + row * D4 + e];
        dk[e] = vec4<f32>(0.0);
        dv[e] = vec4<f32>(0.0);
    }
    let qb = p.q_off + z * p.nq * D4;
    let gb = p.g_off + z * p.nq * D4;
    for (var i = 0u; i < p.nq; i++) {
        var s = vec4<f32>(0.0);
        var dp = vec4<f32>(0.0);
        for (var e = 0u; e < D4; e++) {
            s += q[qb + i * D4 + e] * kr[e];
            dp += dout[gb + i * D4 + e] * vr[e];
        }
        let qi = z * p.nq + i;
        let pr = exp((s.x + s.y + s.z + s.w) * p.scale - lse[qi]);
        let ds = pr * (dp.x + dp.y + dp.z + dp.w - delta[qi]);
        for (var e = 0u; e < D4; e++) {
            dv[e] += pr * dout[gb + i * D4 + e];
            dk[e] += ds * q[qb + i * D4 + e];
        }
    }
    let half = p.b * p.nk * D4;
    for (var e = 0u; e < D4; e++) {
        grad[row * D4 + e] = dk[e] * p.scale;
        grad[half + row * D4 + e] = dv[e];
    }
}
#endif

// Attention on workgroup tiles, the kernel shapes of GPUs: the forward (FWD, with LSE also its
// log-sum-exp) and FlashAttention-2's backward (LSE alone, GRAD_Q, GRAD_KV), each as
// attention.wgsl and attention_bwd.wgsl define them (the same parameters, bindings and outputs),
// without subgroups and with every lane's registers bounded:
//
// A workgroup of 64 invocations takes BR rows (queries, or keys for GRAD_KV) and walks the other
// side in tiles of 64, one per invocation. Its BR rows (and dO's, or V's) are staged once in
// workgroup memory. Per tile:
//   1. invocation t loads row t of the tile a vec4 at a time and dots it with the BR staged rows
//      (BR scalar accumulators, or 2 BR for a score and a dP), then writes the tile's column t
//      of the weights (P, dS) to workgroup memory;
//   2. the BR x 64 weights are the coefficients of the output: invocation t owns 4 rows of the
//      block, 4 (t / CT) .. 4 (t / CT) + 3, and their vec4s t % CT, t % CT + CT, .. (OWN of
//      them), CT = 64 / (BR / 4) invocations per 4 rows; each operand vec4 it loads then serves
//      4 rows (16 FMAs), and neighbouring invocations load neighbouring vec4s of one row.
// A lane holds BR (2 BR) scalars and 4 OWN (8 OWN) vec4s: at most 64 floats for d <= 256 where
// the launcher picks BR so that the staged rows and weights fit WebGPU's 16 KiB of workgroup
// memory (ops::attention::tile_rows). The forward keeps each query's running max and sum in
// workgroup memory (online softmax, rescaling the owned accumulators by exp(m_old - m_new) per
// tile).
#include "common/index.wgsl"
#ifdef FWD
#include "common/attention_fwd_io.wgsl"
#else
#include "common/attention_bwd_io.wgsl"
#ifdef LSE
// The LSE part alone: the scores and their running max and sum, no weighted sum.
#define SCORES_ONLY
#endif
#endif

const CT: u32 = 64u / (BR / 4u);
const OWN: u32 = (D4 + CT - 1u) / CT;

#ifdef GRAD_KV
// GRAD_KV: BR keys per workgroup, tiles of 64 queries. dv = P^T dO and dk = scale dS^T q.
var<workgroup> ks: array<vec4<f32>, BR * D4>;   // k rows, scaled
var<workgroup> vs: array<vec4<f32>, BR * D4>;
var<workgroup> pt: array<f32, BR * 64u>;        // P [key][query of the tile]
var<workgroup> dt: array<f32, BR * 64u>;        // dS [key][query of the tile]

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let blocks = (p.nk + BR - 1u) / BR;
    let blk = linear_group(wg, nwg);
    if (blk >= p.b * blocks) { return; }
    let z = blk / blocks;
    let j0 = (blk % blocks) * BR;
    let kb = k_base(p, z);
    let vb = v_base(p, z);
    for (var x = lid; x < BR * D4; x += 64u) {
        let j = min(j0 + x / D4, p.nk - 1u);
        ks[x] = kl(kb + j * p.k_rs + x % D4) * p.scale;
        vs[x] = vl(vb + j * p.v_rs + x % D4);
    }
    let r0 = (lid / CT) * 4u;
    let oc = lid % CT;
    var dk: array<array<vec4<f32>, OWN>, 4>;
    var dv: array<array<vec4<f32>, OWN>, 4>;
    workgroupBarrier();
    let qb = q_base(p, z);
    let gb = g_base(p, z);
    for (var i0 = 0u; i0 < p.nq; i0 += 64u) {
        let i = min(i0 + lid, p.nq - 1u);
        let qrow = qb + i * p.q_rs;
        let grow = gb + i * D4;
        var s: array<f32, BR>;
        var dp: array<f32, BR>;
        for (var e = 0u; e < D4; e++) {
            let qv = ql(qrow + e);
            let gv = gl(grow + e);
            for (var j = 0u; j < BR; j++) {
                s[j] += dot(ks[j * D4 + e], qv);
                dp[j] += dot(vs[j * D4 + e], gv);
            }
        }
        let l = lse[p.lse_off + z * p.lse_rs + i];
        let dl = delta[z * p.nq + i];
        let live = i0 + lid < p.nq;
        for (var j = 0u; j < BR; j++) {
            let pr = select(0.0, exp(s[j] - l), live);
            pt[j * 64u + lid] = pr;
            dt[j * 64u + lid] = pr * (dp[j] - dl);
        }
        workgroupBarrier();
        let n = min(64u, p.nq - i0);
        for (var t = 0u; t < n; t++) {
            let qrow_t = qb + (i0 + t) * p.q_rs;
            let grow_t = gb + (i0 + t) * D4;
            for (var u = 0u; u < OWN; u++) {
                let e = min(oc + CT * u, D4 - 1u);
                let gv = gl(grow_t + e);
                let qv = ql(qrow_t + e);
                for (var r = 0u; r < 4u; r++) {
                    dv[r][u] = fma(vec4<f32>(pt[(r0 + r) * 64u + t]), gv, dv[r][u]);
                    dk[r][u] = fma(vec4<f32>(dt[(r0 + r) * 64u + t]), qv, dk[r][u]);
                }
            }
        }
        workgroupBarrier();
    }
    let dv_at = p.b * p.nk * D4;
    for (var r = 0u; r < 4u; r++) {
        if (j0 + r0 + r < p.nk) {
            let orow = (z * p.nk + j0 + r0 + r) * D4;
            for (var u = 0u; u < OWN; u++) {
                let e = oc + CT * u;
                if (e < D4) {
                    out[orow + e] = dk[r][u] * p.scale;
                    out[dv_at + orow + e] = dv[r][u];
                }
            }
        }
    }
}
#else
// FWD, LSE and GRAD_Q: BR queries per workgroup, tiles of 64 keys.
var<workgroup> qs: array<vec4<f32>, BR * D4>;   // q rows, scaled
var<workgroup> wt: array<f32, BR * 64u>;        // weights [query][key of the tile]: P, or dS
#ifdef GRAD_Q
var<workgroup> gs: array<vec4<f32>, BR * D4>;   // dO rows
var<workgroup> lrow: array<f32, BR>;            // each query's log-sum-exp
var<workgroup> drow: array<f32, BR>;            // each query's delta
#else
var<workgroup> mrow: array<f32, BR>;            // running max of each query's scores
var<workgroup> lrow: array<f32, BR>;            // running sum of exp(score - max)
var<workgroup> crow: array<f32, BR>;            // this tile's rescale exp(m_old - m_new)
#endif

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let blocks = (p.nq + BR - 1u) / BR;
    let blk = linear_group(wg, nwg);
    if (blk >= p.b * blocks) { return; }
    let z = blk / blocks;
    let i0 = (blk % blocks) * BR;
    let qb = q_base(p, z);
    for (var x = lid; x < BR * D4; x += 64u) {
        let i = min(i0 + x / D4, p.nq - 1u);
        qs[x] = ql(qb + i * p.q_rs + x % D4) * p.scale;
#ifdef GRAD_Q
        gs[x] = gl(g_base(p, z) + i * D4 + x % D4);
#endif
    }
#ifdef GRAD_Q
    if (lid < BR) {
        let i = min(i0 + lid, p.nq - 1u);
        lrow[lid] = lse[p.lse_off + z * p.lse_rs + i];
        drow[lid] = delta[z * p.nq + i];
    }
#else
    if (lid < BR) { mrow[lid] = NEG; lrow[lid] = 0.0; }
#endif
    let r0 = (lid / CT) * 4u;
    let oc = lid % CT;
    var acc: array<array<vec4<f32>, OWN>, 4>;
    workgroupBarrier();
    let kb = k_base(p, z);
#ifndef SCORES_ONLY
    let vb = v_base(p, z);
#endif
    for (var j0 = 0u; j0 < p.nk; j0 += 64u) {
        let live = j0 + lid < p.nk;
        let krow = kb + min(j0 + lid, p.nk - 1u) * p.k_rs;
        var s: array<f32, BR>;
#ifdef GRAD_Q
        let vrow = vb + min(j0 + lid, p.nk - 1u) * p.v_rs;
        var dp: array<f32, BR>;
        for (var e = 0u; e < D4; e++) {
            let kv = kl(krow + e);
            let vv = vl(vrow + e);
            for (var i = 0u; i < BR; i++) {
                s[i] += dot(qs[i * D4 + e], kv);
                dp[i] += dot(gs[i * D4 + e], vv);
            }
        }
        for (var i = 0u; i < BR; i++) {
            let pr = select(0.0, exp(s[i] - lrow[i]), live);
            wt[i * 64u + lid] = pr * (dp[i] - drow[i]);
        }
        workgroupBarrier();
#else
        for (var e = 0u; e < D4; e++) {
            let kv = kl(krow + e);
            for (var i = 0u; i < BR; i++) { s[i] += dot(qs[i * D4 + e], kv); }
        }
        for (var i = 0u; i < BR; i++) { wt[i * 64u + lid] = select(NEG, s[i], live); }
        workgroupBarrier();
        // The new running max of each query, and the rescale of what came before.
        if (lid < BR) {
            var mx = mrow[lid];
            for (var t = 0u; t < 64u; t++) { mx = max(mx, wt[lid * 64u + t]); }
            crow[lid] = exp(mrow[lid] - mx);
            mrow[lid] = mx;
        }
        workgroupBarrier();
        for (var i = 0u; i < BR; i++) { wt[i * 64u + lid] = select(0.0, exp(s[i] - mrow[i]), live); }
        workgroupBarrier();
        if (lid < BR) {
            var l = lrow[lid] * crow[lid];
            for (var t = 0u; t < 64u; t++) { l += wt[lid * 64u + t]; }
            lrow[lid] = l;
        }
#endif
#ifndef SCORES_ONLY
        // The weighted sum of the tile's rows: V by P (FWD), K by dS (GRAD_Q).
        let n = min(64u, p.nk - j0);
#ifdef FWD
        for (var r = 0u; r < 4u; r++) {
            let c = vec4<f32>(crow[r0 + r]);
            for (var u = 0u; u < OWN; u++) { acc[r][u] *= c; }
        }
#endif
        for (var t = 0u; t < n; t++) {
#ifdef FWD
            let row = vb + (j0 + t) * p.v_rs;
#else
            let row = kb + (j0 + t) * p.k_rs;
#endif
            for (var u = 0u; u < OWN; u++) {
#ifdef FWD
                let x = vl(row + min(oc + CT * u, D4 - 1u));
#else
                let x = kl(row + min(oc + CT * u, D4 - 1u));
#endif
                for (var r = 0u; r < 4u; r++) { acc[r][u] = fma(vec4<f32>(wt[(r0 + r) * 64u + t]), x, acc[r][u]); }
            }
        }
#endif
        workgroupBarrier();
    }
#ifdef GRAD_Q
    for (var r = 0u; r < 4u; r++) {
        if (i0 + r0 + r < p.nq) {
            let orow = (z * p.nq + i0 + r0 + r) * D4;
            for (var u = 0u; u < OWN; u++) {
                let e = oc + CT * u;
                if (e < D4) { out[orow + e] = acc[r][u] * p.scale; }
            }
        }
    }
#endif
#ifdef FWD
    for (var r = 0u; r < 4u; r++) {
        if (i0 + r0 + r < p.nq) {
            let inv = 1.0 / lrow[r0 + r];
            let orow = o_base(p, z) + (i0 + r0 + r) * p.o_rs;
            for (var u = 0u; u < OWN; u++) {
                let e = oc + CT * u;
                if (e < D4) { o[orow + e] = acc[r][u] * inv; }
            }
        }
    }
#ifdef LSE
    // The log-sum-exps of queries i0 + 4t .. i0 + 4t + 3 (the region holds whole vec4s of 16
    // queries per batch entry, and BR divides 16).
    if (lid < BR / 4u) {
        let a = lid * 4u;
        let m = vec4<f32>(mrow[a], mrow[a + 1u], mrow[a + 2u], mrow[a + 3u]);
        let l = vec4<f32>(lrow[a], lrow[a + 1u], lrow[a + 2u], lrow[a + 3u]);
        o[p.lse_off + z * p.lse_rs + i0 / 4u + lid] = m + log(l);
    }
#endif
#else
#ifdef LSE
    if (lid < BR && i0 + lid < p.nq) { out[z * p.nq + i0 + lid] = mrow[lid] + log(lrow[lid]); }
#endif
#endif
}
#endif

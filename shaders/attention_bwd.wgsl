// The attention backward, FlashAttention-2's algorithm on subgroup clusters (SG: subgroups of 8
// to 64 lanes, seen as clusters of 8 lanes, as in attention.wgsl). With s = scale q k^T, the
// forward's log-sum-exp lse = log(sum_j exp(s_ij)), P = exp(s - lse), dP = dO v^T,
// delta = rowsum(dO * o) and dS = P * (dP - delta):
//   LSE:     lse per query (the scores once more, with an online max);
//   GRAD_Q:  dq = scale dS k, a cluster per 16 queries walking the keys in blocks of 8;
//   GRAD_KV: dv = P^T dO and dk = scale dS^T q, a cluster per 16 keys walking the queries.
// No score tile is stored. q, k, v (B, N, d) are strided views with contiguous rows, batch
// z = (zb, zh) as in attention.wgsl; g = dO (B, Nq, d) and delta (B, Nq) are compact, lse (B, Nq)
// has rows lse_rs apart from lse_off (the forward writes it after its output). Out:
// LSE (B, Nq); GRAD_Q dq (B, Nq, d); GRAD_KV (2, B, Nk, d), dk then dv. D4 = d / 4.
//
// Every dot product (a score, a dP entry) is one chain of FMAs over a row loaded first, and every
// accumulator takes 8 FMAs per step (the 8 keys or queries of a block, their weights read by
// shuffles within the cluster): on lavapipe a lane's arrays live in memory, so an accumulator
// updated once per step costs a load and a store per FMA. Lane c of a cluster owns the output
// vec4s c, c + 8, .. (OWN = ceil(D4 / 8)). No lane returns early, so every shuffle sees its whole
// cluster. These are the kernel shapes of CPU adapters; GPUs take attention_tiles.wgsl, whose
// registers stay bounded.
#include "common/index.wgsl"

#include "common/attention_bwd_io.wgsl"
// A cluster takes RN = 16 rows (queries for LSE and GRAD_Q, keys for GRAD_KV), so each row the
// walk loads serves 16; rows 8 - 15 are the second half of each block below.
#define RN 16u
const OWN: u32 = (D4 + 7u) / 8u;

fn hsum(s: vec4<f32>) -> f32 { return s.x + s.y + s.z + s.w; }
#include "common/cluster.wgsl"

#ifdef LSE
// A cluster per RN queries: lane c takes key j0 + c of each block of 8 and dots it with the RN
// query rows (held pre-shuffled), keeping a running max m and sum l per query; the lane of each
// query writes m + log(l) summed over the cluster.
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32, @builtin(subgroup_invocation_id) lane: u32) {
    let p = params;
    let cl = linear_group(wg, nwg) * 8u + lid / 8u;
    let sid = lane % 8u;
    let cb = lane - sid;
    let blocks = (p.nq + RN - 1u) / RN;
    let z = min(cl / blocks, p.b - 1u);
    let i0 = (cl % blocks) * RN;
    var qr: array<vec4<f32>, D4>;
    var qb0: array<vec4<f32>, D4>;
    var qb1: array<vec4<f32>, D4>;
    var qb2: array<vec4<f32>, D4>;
    var qb3: array<vec4<f32>, D4>;
    var qb4: array<vec4<f32>, D4>;
    var qb5: array<vec4<f32>, D4>;
    var qb6: array<vec4<f32>, D4>;
    var qb7: array<vec4<f32>, D4>;
    var qb8: array<vec4<f32>, D4>;
    var qb9: array<vec4<f32>, D4>;
    var qb10: array<vec4<f32>, D4>;
    var qb11: array<vec4<f32>, D4>;
    var qb12: array<vec4<f32>, D4>;
    var qb13: array<vec4<f32>, D4>;
    var qb14: array<vec4<f32>, D4>;
    var qb15: array<vec4<f32>, D4>;
    for (var e = 0u; e < D4; e++) { qr[e] = ql(q_base(p, z) + min(i0 + sid, p.nq - 1u) * p.q_rs + e) * p.scale; }
    for (var e = 0u; e < D4; e++) {
        qb0[e] = subgroupShuffle(qr[e], cb + 0u); qb1[e] = subgroupShuffle(qr[e], cb + 1u); qb2[e] = subgroupShuffle(qr[e], cb + 2u); qb3[e] = subgroupShuffle(qr[e], cb + 3u); qb4[e] = subgroupShuffle(qr[e], cb + 4u); qb5[e] = subgroupShuffle(qr[e], cb + 5u); qb6[e] = subgroupShuffle(qr[e], cb + 6u); qb7[e] = subgroupShuffle(qr[e], cb + 7u);
    }
    for (var e = 0u; e < D4; e++) { qr[e] = ql(q_base(p, z) + min(i0 + 8u + sid, p.nq - 1u) * p.q_rs + e) * p.scale; }
    for (var e = 0u; e < D4; e++) {
        qb8[e] = subgroupShuffle(qr[e], cb + 0u); qb9[e] = subgroupShuffle(qr[e], cb + 1u); qb10[e] = subgroupShuffle(qr[e], cb + 2u); qb11[e] = subgroupShuffle(qr[e], cb + 3u); qb12[e] = subgroupShuffle(qr[e], cb + 4u); qb13[e] = subgroupShuffle(qr[e], cb + 5u); qb14[e] = subgroupShuffle(qr[e], cb + 6u); qb15[e] = subgroupShuffle(qr[e], cb + 7u);
    }
    var m0 = NEG; var l0 = 0.0;
    var m1 = NEG; var l1 = 0.0;
    var m2 = NEG; var l2 = 0.0;
    var m3 = NEG; var l3 = 0.0;
    var m4 = NEG; var l4 = 0.0;
    var m5 = NEG; var l5 = 0.0;
    var m6 = NEG; var l6 = 0.0;
    var m7 = NEG; var l7 = 0.0;
    var m8 = NEG; var l8 = 0.0;
    var m9 = NEG; var l9 = 0.0;
    var m10 = NEG; var l10 = 0.0;
    var m11 = NEG; var l11 = 0.0;
    var m12 = NEG; var l12 = 0.0;
    var m13 = NEG; var l13 = 0.0;
    var m14 = NEG; var l14 = 0.0;
    var m15 = NEG; var l15 = 0.0;
    let kb = k_base(p, z);
    var kr: array<vec4<f32>, D4>;
    for (var j0 = 0u; j0 < p.nk; j0 += 8u) {
        let krow = kb + min(j0 + sid, p.nk - 1u) * p.k_rs;
        for (var e = 0u; e < D4; e++) { kr[e] = kl(krow + e); }
        let valid = j0 + sid < p.nk;
        var s0 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s0 = fma(qb0[e], kr[e], s0); }
        let mn0 = max(m0, cmax(select(NEG, hsum(s0), valid)));
        l0 = l0 * exp(m0 - mn0) + select(0.0, exp(hsum(s0) - mn0), valid); m0 = mn0;
        var s1 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s1 = fma(qb1[e], kr[e], s1); }
        let mn1 = max(m1, cmax(select(NEG, hsum(s1), valid)));
        l1 = l1 * exp(m1 - mn1) + select(0.0, exp(hsum(s1) - mn1), valid); m1 = mn1;
        var s2 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s2 = fma(qb2[e], kr[e], s2); }
        let mn2 = max(m2, cmax(select(NEG, hsum(s2), valid)));
        l2 = l2 * exp(m2 - mn2) + select(0.0, exp(hsum(s2) - mn2), valid); m2 = mn2;
        var s3 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s3 = fma(qb3[e], kr[e], s3); }
        let mn3 = max(m3, cmax(select(NEG, hsum(s3), valid)));
        l3 = l3 * exp(m3 - mn3) + select(0.0, exp(hsum(s3) - mn3), valid); m3 = mn3;
        var s4 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s4 = fma(qb4[e], kr[e], s4); }
        let mn4 = max(m4, cmax(select(NEG, hsum(s4), valid)));
        l4 = l4 * exp(m4 - mn4) + select(0.0, exp(hsum(s4) - mn4), valid); m4 = mn4;
        var s5 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s5 = fma(qb5[e], kr[e], s5); }
        let mn5 = max(m5, cmax(select(NEG, hsum(s5), valid)));
        l5 = l5 * exp(m5 - mn5) + select(0.0, exp(hsum(s5) - mn5), valid); m5 = mn5;
        var s6 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s6 = fma(qb6[e], kr[e], s6); }
        let mn6 = max(m6, cmax(select(NEG, hsum(s6), valid)));
        l6 = l6 * exp(m6 - mn6) + select(0.0, exp(hsum(s6) - mn6), valid); m6 = mn6;
        var s7 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s7 = fma(qb7[e], kr[e], s7); }
        let mn7 = max(m7, cmax(select(NEG, hsum(s7), valid)));
        l7 = l7 * exp(m7 - mn7) + select(0.0, exp(hsum(s7) - mn7), valid); m7 = mn7;
        var s8 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s8 = fma(qb8[e], kr[e], s8); }
        let mn8 = max(m8, cmax(select(NEG, hsum(s8), valid)));
        l8 = l8 * exp(m8 - mn8) + select(0.0, exp(hsum(s8) - mn8), valid); m8 = mn8;
        var s9 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s9 = fma(qb9[e], kr[e], s9); }
        let mn9 = max(m9, cmax(select(NEG, hsum(s9), valid)));
        l9 = l9 * exp(m9 - mn9) + select(0.0, exp(hsum(s9) - mn9), valid); m9 = mn9;
        var s10 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s10 = fma(qb10[e], kr[e], s10); }
        let mn10 = max(m10, cmax(select(NEG, hsum(s10), valid)));
        l10 = l10 * exp(m10 - mn10) + select(0.0, exp(hsum(s10) - mn10), valid); m10 = mn10;
        var s11 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s11 = fma(qb11[e], kr[e], s11); }
        let mn11 = max(m11, cmax(select(NEG, hsum(s11), valid)));
        l11 = l11 * exp(m11 - mn11) + select(0.0, exp(hsum(s11) - mn11), valid); m11 = mn11;
        var s12 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s12 = fma(qb12[e], kr[e], s12); }
        let mn12 = max(m12, cmax(select(NEG, hsum(s12), valid)));
        l12 = l12 * exp(m12 - mn12) + select(0.0, exp(hsum(s12) - mn12), valid); m12 = mn12;
        var s13 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s13 = fma(qb13[e], kr[e], s13); }
        let mn13 = max(m13, cmax(select(NEG, hsum(s13), valid)));
        l13 = l13 * exp(m13 - mn13) + select(0.0, exp(hsum(s13) - mn13), valid); m13 = mn13;
        var s14 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s14 = fma(qb14[e], kr[e], s14); }
        let mn14 = max(m14, cmax(select(NEG, hsum(s14), valid)));
        l14 = l14 * exp(m14 - mn14) + select(0.0, exp(hsum(s14) - mn14), valid); m14 = mn14;
        var s15 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s15 = fma(qb15[e], kr[e], s15); }
        let mn15 = max(m15, cmax(select(NEG, hsum(s15), valid)));
        l15 = l15 * exp(m15 - mn15) + select(0.0, exp(hsum(s15) - mn15), valid); m15 = mn15;
    }
    let t0 = m0 + log(csum(l0));
    let t1 = m1 + log(csum(l1));
    let t2 = m2 + log(csum(l2));
    let t3 = m3 + log(csum(l3));
    let t4 = m4 + log(csum(l4));
    let t5 = m5 + log(csum(l5));
    let t6 = m6 + log(csum(l6));
    let t7 = m7 + log(csum(l7));
    let t8 = m8 + log(csum(l8));
    let t9 = m9 + log(csum(l9));
    let t10 = m10 + log(csum(l10));
    let t11 = m11 + log(csum(l11));
    let t12 = m12 + log(csum(l12));
    let t13 = m13 + log(csum(l13));
    let t14 = m14 + log(csum(l14));
    let t15 = m15 + log(csum(l15));
    var mine0 = t0;
    if (sid == 1u) { mine0 = t1; }
    if (sid == 2u) { mine0 = t2; }
    if (sid == 3u) { mine0 = t3; }
    if (sid == 4u) { mine0 = t4; }
    if (sid == 5u) { mine0 = t5; }
    if (sid == 6u) { mine0 = t6; }
    if (sid == 7u) { mine0 = t7; }
    var mine1 = t8;
    if (sid == 1u) { mine1 = t9; }
    if (sid == 2u) { mine1 = t10; }
    if (sid == 3u) { mine1 = t11; }
    if (sid == 4u) { mine1 = t12; }
    if (sid == 5u) { mine1 = t13; }
    if (sid == 6u) { mine1 = t14; }
    if (sid == 7u) { mine1 = t15; }
    if (cl < p.b * blocks && i0 + sid < p.nq) { out[z * p.nq + i0 + sid] = mine0; }
    if (cl < p.b * blocks && i0 + 8u + sid < p.nq) { out[z * p.nq + i0 + 8u + sid] = mine1; }
}
#endif

#ifdef GRAD_Q
// A cluster per RN queries, as LSE: lane c takes key j0 + c of each block of 8 (its K and V
// rows), forms the queries' scores and dP entries by chains against the pre-shuffled q and dO
// rows, and dS = P (dP - delta); then each lane adds the block's 8 keys, weighted by the dS
// shuffled from their lanes, into the dq vec4s it owns.
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32, @builtin(subgroup_invocation_id) lane: u32) {
    let p = params;
    let cl = linear_group(wg, nwg) * 8u + lid / 8u;
    let sid = lane % 8u;
    let cb = lane - sid;
    let blocks = (p.nq + RN - 1u) / RN;
    let z = min(cl / blocks, p.b - 1u);
    let i0 = (cl % blocks) * RN;
    var qr: array<vec4<f32>, D4>;
    var gr: array<vec4<f32>, D4>;
    var qb0: array<vec4<f32>, D4>;
    var qb1: array<vec4<f32>, D4>;
    var qb2: array<vec4<f32>, D4>;
    var qb3: array<vec4<f32>, D4>;
    var qb4: array<vec4<f32>, D4>;
    var qb5: array<vec4<f32>, D4>;
    var qb6: array<vec4<f32>, D4>;
    var qb7: array<vec4<f32>, D4>;
    var qb8: array<vec4<f32>, D4>;
    var qb9: array<vec4<f32>, D4>;
    var qb10: array<vec4<f32>, D4>;
    var qb11: array<vec4<f32>, D4>;
    var qb12: array<vec4<f32>, D4>;
    var qb13: array<vec4<f32>, D4>;
    var qb14: array<vec4<f32>, D4>;
    var qb15: array<vec4<f32>, D4>;
    var gb0: array<vec4<f32>, D4>;
    var gb1: array<vec4<f32>, D4>;
    var gb2: array<vec4<f32>, D4>;
    var gb3: array<vec4<f32>, D4>;
    var gb4: array<vec4<f32>, D4>;
    var gb5: array<vec4<f32>, D4>;
    var gb6: array<vec4<f32>, D4>;
    var gb7: array<vec4<f32>, D4>;
    var gb8: array<vec4<f32>, D4>;
    var gb9: array<vec4<f32>, D4>;
    var gb10: array<vec4<f32>, D4>;
    var gb11: array<vec4<f32>, D4>;
    var gb12: array<vec4<f32>, D4>;
    var gb13: array<vec4<f32>, D4>;
    var gb14: array<vec4<f32>, D4>;
    var gb15: array<vec4<f32>, D4>;
    let qa = min(i0 + sid, p.nq - 1u);
    for (var e = 0u; e < D4; e++) { qr[e] = ql(q_base(p, z) + qa * p.q_rs + e) * p.scale; gr[e] = gl(g_base(p, z) + qa * D4 + e); }
    for (var e = 0u; e < D4; e++) {
        qb0[e] = subgroupShuffle(qr[e], cb + 0u); qb1[e] = subgroupShuffle(qr[e], cb + 1u); qb2[e] = subgroupShuffle(qr[e], cb + 2u); qb3[e] = subgroupShuffle(qr[e], cb + 3u); qb4[e] = subgroupShuffle(qr[e], cb + 4u); qb5[e] = subgroupShuffle(qr[e], cb + 5u); qb6[e] = subgroupShuffle(qr[e], cb + 6u); qb7[e] = subgroupShuffle(qr[e], cb + 7u);
    }
    for (var e = 0u; e < D4; e++) {
        gb0[e] = subgroupShuffle(gr[e], cb + 0u); gb1[e] = subgroupShuffle(gr[e], cb + 1u); gb2[e] = subgroupShuffle(gr[e], cb + 2u); gb3[e] = subgroupShuffle(gr[e], cb + 3u); gb4[e] = subgroupShuffle(gr[e], cb + 4u); gb5[e] = subgroupShuffle(gr[e], cb + 5u); gb6[e] = subgroupShuffle(gr[e], cb + 6u); gb7[e] = subgroupShuffle(gr[e], cb + 7u);
    }
    let lse_a = lse[p.lse_off + z * p.lse_rs + qa];
    let delta_a = delta[z * p.nq + qa];
    let ls0 = subgroupShuffle(lse_a, cb + 0u); let dl0 = subgroupShuffle(delta_a, cb + 0u);
    let ls1 = subgroupShuffle(lse_a, cb + 1u); let dl1 = subgroupShuffle(delta_a, cb + 1u);
    let ls2 = subgroupShuffle(lse_a, cb + 2u); let dl2 = subgroupShuffle(delta_a, cb + 2u);
    let ls3 = subgroupShuffle(lse_a, cb + 3u); let dl3 = subgroupShuffle(delta_a, cb + 3u);
    let ls4 = subgroupShuffle(lse_a, cb + 4u); let dl4 = subgroupShuffle(delta_a, cb + 4u);
    let ls5 = subgroupShuffle(lse_a, cb + 5u); let dl5 = subgroupShuffle(delta_a, cb + 5u);
    let ls6 = subgroupShuffle(lse_a, cb + 6u); let dl6 = subgroupShuffle(delta_a, cb + 6u);
    let ls7 = subgroupShuffle(lse_a, cb + 7u); let dl7 = subgroupShuffle(delta_a, cb + 7u);
    let qc = min(i0 + 8u + sid, p.nq - 1u);
    for (var e = 0u; e < D4; e++) { qr[e] = ql(q_base(p, z) + qc * p.q_rs + e) * p.scale; gr[e] = gl(g_base(p, z) + qc * D4 + e); }
    for (var e = 0u; e < D4; e++) {
        qb8[e] = subgroupShuffle(qr[e], cb + 0u); qb9[e] = subgroupShuffle(qr[e], cb + 1u); qb10[e] = subgroupShuffle(qr[e], cb + 2u); qb11[e] = subgroupShuffle(qr[e], cb + 3u); qb12[e] = subgroupShuffle(qr[e], cb + 4u); qb13[e] = subgroupShuffle(qr[e], cb + 5u); qb14[e] = subgroupShuffle(qr[e], cb + 6u); qb15[e] = subgroupShuffle(qr[e], cb + 7u);
    }
    for (var e = 0u; e < D4; e++) {
        gb8[e] = subgroupShuffle(gr[e], cb + 0u); gb9[e] = subgroupShuffle(gr[e], cb + 1u); gb10[e] = subgroupShuffle(gr[e], cb + 2u); gb11[e] = subgroupShuffle(gr[e], cb + 3u); gb12[e] = subgroupShuffle(gr[e], cb + 4u); gb13[e] = subgroupShuffle(gr[e], cb + 5u); gb14[e] = subgroupShuffle(gr[e], cb + 6u); gb15[e] = subgroupShuffle(gr[e], cb + 7u);
    }
    let lse_b = lse[p.lse_off + z * p.lse_rs + qc];
    let delta_b = delta[z * p.nq + qc];
    let ls8 = subgroupShuffle(lse_b, cb + 0u); let dl8 = subgroupShuffle(delta_b, cb + 0u);
    let ls9 = subgroupShuffle(lse_b, cb + 1u); let dl9 = subgroupShuffle(delta_b, cb + 1u);
    let ls10 = subgroupShuffle(lse_b, cb + 2u); let dl10 = subgroupShuffle(delta_b, cb + 2u);
    let ls11 = subgroupShuffle(lse_b, cb + 3u); let dl11 = subgroupShuffle(delta_b, cb + 3u);
    let ls12 = subgroupShuffle(lse_b, cb + 4u); let dl12 = subgroupShuffle(delta_b, cb + 4u);
    let ls13 = subgroupShuffle(lse_b, cb + 5u); let dl13 = subgroupShuffle(delta_b, cb + 5u);
    let ls14 = subgroupShuffle(lse_b, cb + 6u); let dl14 = subgroupShuffle(delta_b, cb + 6u);
    let ls15 = subgroupShuffle(lse_b, cb + 7u); let dl15 = subgroupShuffle(delta_b, cb + 7u);
    var acc0: array<vec4<f32>, OWN>;
    var acc1: array<vec4<f32>, OWN>;
    var acc2: array<vec4<f32>, OWN>;
    var acc3: array<vec4<f32>, OWN>;
    var acc4: array<vec4<f32>, OWN>;
    var acc5: array<vec4<f32>, OWN>;
    var acc6: array<vec4<f32>, OWN>;
    var acc7: array<vec4<f32>, OWN>;
    var acc8: array<vec4<f32>, OWN>;
    var acc9: array<vec4<f32>, OWN>;
    var acc10: array<vec4<f32>, OWN>;
    var acc11: array<vec4<f32>, OWN>;
    var acc12: array<vec4<f32>, OWN>;
    var acc13: array<vec4<f32>, OWN>;
    var acc14: array<vec4<f32>, OWN>;
    var acc15: array<vec4<f32>, OWN>;
    let kb = k_base(p, z);
    let vb = v_base(p, z);
    var kr: array<vec4<f32>, D4>;
    var vr: array<vec4<f32>, D4>;
    for (var j0 = 0u; j0 < p.nk; j0 += 8u) {
        let jj = min(j0 + sid, p.nk - 1u);
        let krow = kb + jj * p.k_rs;
        let vrow = vb + jj * p.v_rs;
        for (var e = 0u; e < D4; e++) { kr[e] = kl(krow + e); }
        for (var e = 0u; e < D4; e++) { vr[e] = vl(vrow + e); }
        let valid = j0 + sid < p.nk;
        var s0 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s0 = fma(qb0[e], kr[e], s0); }
        var t0 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t0 = fma(gb0[e], vr[e], t0); }
        let ds0 = select(0.0, exp(hsum(s0) - ls0), valid) * (hsum(t0) - dl0);
        var s1 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s1 = fma(qb1[e], kr[e], s1); }
        var t1 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t1 = fma(gb1[e], vr[e], t1); }
        let ds1 = select(0.0, exp(hsum(s1) - ls1), valid) * (hsum(t1) - dl1);
        var s2 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s2 = fma(qb2[e], kr[e], s2); }
        var t2 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t2 = fma(gb2[e], vr[e], t2); }
        let ds2 = select(0.0, exp(hsum(s2) - ls2), valid) * (hsum(t2) - dl2);
        var s3 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s3 = fma(qb3[e], kr[e], s3); }
        var t3 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t3 = fma(gb3[e], vr[e], t3); }
        let ds3 = select(0.0, exp(hsum(s3) - ls3), valid) * (hsum(t3) - dl3);
        var s4 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s4 = fma(qb4[e], kr[e], s4); }
        var t4 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t4 = fma(gb4[e], vr[e], t4); }
        let ds4 = select(0.0, exp(hsum(s4) - ls4), valid) * (hsum(t4) - dl4);
        var s5 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s5 = fma(qb5[e], kr[e], s5); }
        var t5 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t5 = fma(gb5[e], vr[e], t5); }
        let ds5 = select(0.0, exp(hsum(s5) - ls5), valid) * (hsum(t5) - dl5);
        var s6 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s6 = fma(qb6[e], kr[e], s6); }
        var t6 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t6 = fma(gb6[e], vr[e], t6); }
        let ds6 = select(0.0, exp(hsum(s6) - ls6), valid) * (hsum(t6) - dl6);
        var s7 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s7 = fma(qb7[e], kr[e], s7); }
        var t7 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t7 = fma(gb7[e], vr[e], t7); }
        let ds7 = select(0.0, exp(hsum(s7) - ls7), valid) * (hsum(t7) - dl7);
        var s8 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s8 = fma(qb8[e], kr[e], s8); }
        var t8 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t8 = fma(gb8[e], vr[e], t8); }
        let ds8 = select(0.0, exp(hsum(s8) - ls8), valid) * (hsum(t8) - dl8);
        var s9 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s9 = fma(qb9[e], kr[e], s9); }
        var t9 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t9 = fma(gb9[e], vr[e], t9); }
        let ds9 = select(0.0, exp(hsum(s9) - ls9), valid) * (hsum(t9) - dl9);
        var s10 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s10 = fma(qb10[e], kr[e], s10); }
        var t10 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t10 = fma(gb10[e], vr[e], t10); }
        let ds10 = select(0.0, exp(hsum(s10) - ls10), valid) * (hsum(t10) - dl10);
        var s11 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s11 = fma(qb11[e], kr[e], s11); }
        var t11 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t11 = fma(gb11[e], vr[e], t11); }
        let ds11 = select(0.0, exp(hsum(s11) - ls11), valid) * (hsum(t11) - dl11);
        var s12 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s12 = fma(qb12[e], kr[e], s12); }
        var t12 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t12 = fma(gb12[e], vr[e], t12); }
        let ds12 = select(0.0, exp(hsum(s12) - ls12), valid) * (hsum(t12) - dl12);
        var s13 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s13 = fma(qb13[e], kr[e], s13); }
        var t13 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t13 = fma(gb13[e], vr[e], t13); }
        let ds13 = select(0.0, exp(hsum(s13) - ls13), valid) * (hsum(t13) - dl13);
        var s14 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s14 = fma(qb14[e], kr[e], s14); }
        var t14 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t14 = fma(gb14[e], vr[e], t14); }
        let ds14 = select(0.0, exp(hsum(s14) - ls14), valid) * (hsum(t14) - dl14);
        var s15 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s15 = fma(qb15[e], kr[e], s15); }
        var t15 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t15 = fma(gb15[e], vr[e], t15); }
        let ds15 = select(0.0, exp(hsum(s15) - ls15), valid) * (hsum(t15) - dl15);
        let ds0_0 = subgroupShuffle(ds0, cb + 0u); let ds0_1 = subgroupShuffle(ds0, cb + 1u); let ds0_2 = subgroupShuffle(ds0, cb + 2u); let ds0_3 = subgroupShuffle(ds0, cb + 3u); let ds0_4 = subgroupShuffle(ds0, cb + 4u); let ds0_5 = subgroupShuffle(ds0, cb + 5u); let ds0_6 = subgroupShuffle(ds0, cb + 6u); let ds0_7 = subgroupShuffle(ds0, cb + 7u);
        let ds1_0 = subgroupShuffle(ds1, cb + 0u); let ds1_1 = subgroupShuffle(ds1, cb + 1u); let ds1_2 = subgroupShuffle(ds1, cb + 2u); let ds1_3 = subgroupShuffle(ds1, cb + 3u); let ds1_4 = subgroupShuffle(ds1, cb + 4u); let ds1_5 = subgroupShuffle(ds1, cb + 5u); let ds1_6 = subgroupShuffle(ds1, cb + 6u); let ds1_7 = subgroupShuffle(ds1, cb + 7u);
        let ds2_0 = subgroupShuffle(ds2, cb + 0u); let ds2_1 = subgroupShuffle(ds2, cb + 1u); let ds2_2 = subgroupShuffle(ds2, cb + 2u); let ds2_3 = subgroupShuffle(ds2, cb + 3u); let ds2_4 = subgroupShuffle(ds2, cb + 4u); let ds2_5 = subgroupShuffle(ds2, cb + 5u); let ds2_6 = subgroupShuffle(ds2, cb + 6u); let ds2_7 = subgroupShuffle(ds2, cb + 7u);
        let ds3_0 = subgroupShuffle(ds3, cb + 0u); let ds3_1 = subgroupShuffle(ds3, cb + 1u); let ds3_2 = subgroupShuffle(ds3, cb + 2u); let ds3_3 = subgroupShuffle(ds3, cb + 3u); let ds3_4 = subgroupShuffle(ds3, cb + 4u); let ds3_5 = subgroupShuffle(ds3, cb + 5u); let ds3_6 = subgroupShuffle(ds3, cb + 6u); let ds3_7 = subgroupShuffle(ds3, cb + 7u);
        let ds4_0 = subgroupShuffle(ds4, cb + 0u); let ds4_1 = subgroupShuffle(ds4, cb + 1u); let ds4_2 = subgroupShuffle(ds4, cb + 2u); let ds4_3 = subgroupShuffle(ds4, cb + 3u); let ds4_4 = subgroupShuffle(ds4, cb + 4u); let ds4_5 = subgroupShuffle(ds4, cb + 5u); let ds4_6 = subgroupShuffle(ds4, cb + 6u); let ds4_7 = subgroupShuffle(ds4, cb + 7u);
        let ds5_0 = subgroupShuffle(ds5, cb + 0u); let ds5_1 = subgroupShuffle(ds5, cb + 1u); let ds5_2 = subgroupShuffle(ds5, cb + 2u); let ds5_3 = subgroupShuffle(ds5, cb + 3u); let ds5_4 = subgroupShuffle(ds5, cb + 4u); let ds5_5 = subgroupShuffle(ds5, cb + 5u); let ds5_6 = subgroupShuffle(ds5, cb + 6u); let ds5_7 = subgroupShuffle(ds5, cb + 7u);
        let ds6_0 = subgroupShuffle(ds6, cb + 0u); let ds6_1 = subgroupShuffle(ds6, cb + 1u); let ds6_2 = subgroupShuffle(ds6, cb + 2u); let ds6_3 = subgroupShuffle(ds6, cb + 3u); let ds6_4 = subgroupShuffle(ds6, cb + 4u); let ds6_5 = subgroupShuffle(ds6, cb + 5u); let ds6_6 = subgroupShuffle(ds6, cb + 6u); let ds6_7 = subgroupShuffle(ds6, cb + 7u);
        let ds7_0 = subgroupShuffle(ds7, cb + 0u); let ds7_1 = subgroupShuffle(ds7, cb + 1u); let ds7_2 = subgroupShuffle(ds7, cb + 2u); let ds7_3 = subgroupShuffle(ds7, cb + 3u); let ds7_4 = subgroupShuffle(ds7, cb + 4u); let ds7_5 = subgroupShuffle(ds7, cb + 5u); let ds7_6 = subgroupShuffle(ds7, cb + 6u); let ds7_7 = subgroupShuffle(ds7, cb + 7u);
        let ds8_0 = subgroupShuffle(ds8, cb + 0u); let ds8_1 = subgroupShuffle(ds8, cb + 1u); let ds8_2 = subgroupShuffle(ds8, cb + 2u); let ds8_3 = subgroupShuffle(ds8, cb + 3u); let ds8_4 = subgroupShuffle(ds8, cb + 4u); let ds8_5 = subgroupShuffle(ds8, cb + 5u); let ds8_6 = subgroupShuffle(ds8, cb + 6u); let ds8_7 = subgroupShuffle(ds8, cb + 7u);
        let ds9_0 = subgroupShuffle(ds9, cb + 0u); let ds9_1 = subgroupShuffle(ds9, cb + 1u); let ds9_2 = subgroupShuffle(ds9, cb + 2u); let ds9_3 = subgroupShuffle(ds9, cb + 3u); let ds9_4 = subgroupShuffle(ds9, cb + 4u); let ds9_5 = subgroupShuffle(ds9, cb + 5u); let ds9_6 = subgroupShuffle(ds9, cb + 6u); let ds9_7 = subgroupShuffle(ds9, cb + 7u);
        let ds10_0 = subgroupShuffle(ds10, cb + 0u); let ds10_1 = subgroupShuffle(ds10, cb + 1u); let ds10_2 = subgroupShuffle(ds10, cb + 2u); let ds10_3 = subgroupShuffle(ds10, cb + 3u); let ds10_4 = subgroupShuffle(ds10, cb + 4u); let ds10_5 = subgroupShuffle(ds10, cb + 5u); let ds10_6 = subgroupShuffle(ds10, cb + 6u); let ds10_7 = subgroupShuffle(ds10, cb + 7u);
        let ds11_0 = subgroupShuffle(ds11, cb + 0u); let ds11_1 = subgroupShuffle(ds11, cb + 1u); let ds11_2 = subgroupShuffle(ds11, cb + 2u); let ds11_3 = subgroupShuffle(ds11, cb + 3u); let ds11_4 = subgroupShuffle(ds11, cb + 4u); let ds11_5 = subgroupShuffle(ds11, cb + 5u); let ds11_6 = subgroupShuffle(ds11, cb + 6u); let ds11_7 = subgroupShuffle(ds11, cb + 7u);
        let ds12_0 = subgroupShuffle(ds12, cb + 0u); let ds12_1 = subgroupShuffle(ds12, cb + 1u); let ds12_2 = subgroupShuffle(ds12, cb + 2u); let ds12_3 = subgroupShuffle(ds12, cb + 3u); let ds12_4 = subgroupShuffle(ds12, cb + 4u); let ds12_5 = subgroupShuffle(ds12, cb + 5u); let ds12_6 = subgroupShuffle(ds12, cb + 6u); let ds12_7 = subgroupShuffle(ds12, cb + 7u);
        let ds13_0 = subgroupShuffle(ds13, cb + 0u); let ds13_1 = subgroupShuffle(ds13, cb + 1u); let ds13_2 = subgroupShuffle(ds13, cb + 2u); let ds13_3 = subgroupShuffle(ds13, cb + 3u); let ds13_4 = subgroupShuffle(ds13, cb + 4u); let ds13_5 = subgroupShuffle(ds13, cb + 5u); let ds13_6 = subgroupShuffle(ds13, cb + 6u); let ds13_7 = subgroupShuffle(ds13, cb + 7u);
        let ds14_0 = subgroupShuffle(ds14, cb + 0u); let ds14_1 = subgroupShuffle(ds14, cb + 1u); let ds14_2 = subgroupShuffle(ds14, cb + 2u); let ds14_3 = subgroupShuffle(ds14, cb + 3u); let ds14_4 = subgroupShuffle(ds14, cb + 4u); let ds14_5 = subgroupShuffle(ds14, cb + 5u); let ds14_6 = subgroupShuffle(ds14, cb + 6u); let ds14_7 = subgroupShuffle(ds14, cb + 7u);
        let ds15_0 = subgroupShuffle(ds15, cb + 0u); let ds15_1 = subgroupShuffle(ds15, cb + 1u); let ds15_2 = subgroupShuffle(ds15, cb + 2u); let ds15_3 = subgroupShuffle(ds15, cb + 3u); let ds15_4 = subgroupShuffle(ds15, cb + 4u); let ds15_5 = subgroupShuffle(ds15, cb + 5u); let ds15_6 = subgroupShuffle(ds15, cb + 6u); let ds15_7 = subgroupShuffle(ds15, cb + 7u);
        for (var t = 0u; t < OWN; t++) {
            let ev = min(sid + 8u * t, D4 - 1u);
            let k0 = kl(kb + min(j0 + 0u, p.nk - 1u) * p.k_rs + ev);
            let k1 = kl(kb + min(j0 + 1u, p.nk - 1u) * p.k_rs + ev);
            let k2 = kl(kb + min(j0 + 2u, p.nk - 1u) * p.k_rs + ev);
            let k3 = kl(kb + min(j0 + 3u, p.nk - 1u) * p.k_rs + ev);
            let k4 = kl(kb + min(j0 + 4u, p.nk - 1u) * p.k_rs + ev);
            let k5 = kl(kb + min(j0 + 5u, p.nk - 1u) * p.k_rs + ev);
            let k6 = kl(kb + min(j0 + 6u, p.nk - 1u) * p.k_rs + ev);
            let k7 = kl(kb + min(j0 + 7u, p.nk - 1u) * p.k_rs + ev);
            acc0[t] = fma(vec4<f32>(ds0_0), k0, fma(vec4<f32>(ds0_1), k1, fma(vec4<f32>(ds0_2), k2, fma(vec4<f32>(ds0_3), k3, fma(vec4<f32>(ds0_4), k4, fma(vec4<f32>(ds0_5), k5, fma(vec4<f32>(ds0_6), k6, fma(vec4<f32>(ds0_7), k7, acc0[t]))))))));
            acc1[t] = fma(vec4<f32>(ds1_0), k0, fma(vec4<f32>(ds1_1), k1, fma(vec4<f32>(ds1_2), k2, fma(vec4<f32>(ds1_3), k3, fma(vec4<f32>(ds1_4), k4, fma(vec4<f32>(ds1_5), k5, fma(vec4<f32>(ds1_6), k6, fma(vec4<f32>(ds1_7), k7, acc1[t]))))))));
            acc2[t] = fma(vec4<f32>(ds2_0), k0, fma(vec4<f32>(ds2_1), k1, fma(vec4<f32>(ds2_2), k2, fma(vec4<f32>(ds2_3), k3, fma(vec4<f32>(ds2_4), k4, fma(vec4<f32>(ds2_5), k5, fma(vec4<f32>(ds2_6), k6, fma(vec4<f32>(ds2_7), k7, acc2[t]))))))));
            acc3[t] = fma(vec4<f32>(ds3_0), k0, fma(vec4<f32>(ds3_1), k1, fma(vec4<f32>(ds3_2), k2, fma(vec4<f32>(ds3_3), k3, fma(vec4<f32>(ds3_4), k4, fma(vec4<f32>(ds3_5), k5, fma(vec4<f32>(ds3_6), k6, fma(vec4<f32>(ds3_7), k7, acc3[t]))))))));
            acc4[t] = fma(vec4<f32>(ds4_0), k0, fma(vec4<f32>(ds4_1), k1, fma(vec4<f32>(ds4_2), k2, fma(vec4<f32>(ds4_3), k3, fma(vec4<f32>(ds4_4), k4, fma(vec4<f32>(ds4_5), k5, fma(vec4<f32>(ds4_6), k6, fma(vec4<f32>(ds4_7), k7, acc4[t]))))))));
            acc5[t] = fma(vec4<f32>(ds5_0), k0, fma(vec4<f32>(ds5_1), k1, fma(vec4<f32>(ds5_2), k2, fma(vec4<f32>(ds5_3), k3, fma(vec4<f32>(ds5_4), k4, fma(vec4<f32>(ds5_5), k5, fma(vec4<f32>(ds5_6), k6, fma(vec4<f32>(ds5_7), k7, acc5[t]))))))));
            acc6[t] = fma(vec4<f32>(ds6_0), k0, fma(vec4<f32>(ds6_1), k1, fma(vec4<f32>(ds6_2), k2, fma(vec4<f32>(ds6_3), k3, fma(vec4<f32>(ds6_4), k4, fma(vec4<f32>(ds6_5), k5, fma(vec4<f32>(ds6_6), k6, fma(vec4<f32>(ds6_7), k7, acc6[t]))))))));
            acc7[t] = fma(vec4<f32>(ds7_0), k0, fma(vec4<f32>(ds7_1), k1, fma(vec4<f32>(ds7_2), k2, fma(vec4<f32>(ds7_3), k3, fma(vec4<f32>(ds7_4), k4, fma(vec4<f32>(ds7_5), k5, fma(vec4<f32>(ds7_6), k6, fma(vec4<f32>(ds7_7), k7, acc7[t]))))))));
            acc8[t] = fma(vec4<f32>(ds8_0), k0, fma(vec4<f32>(ds8_1), k1, fma(vec4<f32>(ds8_2), k2, fma(vec4<f32>(ds8_3), k3, fma(vec4<f32>(ds8_4), k4, fma(vec4<f32>(ds8_5), k5, fma(vec4<f32>(ds8_6), k6, fma(vec4<f32>(ds8_7), k7, acc8[t]))))))));
            acc9[t] = fma(vec4<f32>(ds9_0), k0, fma(vec4<f32>(ds9_1), k1, fma(vec4<f32>(ds9_2), k2, fma(vec4<f32>(ds9_3), k3, fma(vec4<f32>(ds9_4), k4, fma(vec4<f32>(ds9_5), k5, fma(vec4<f32>(ds9_6), k6, fma(vec4<f32>(ds9_7), k7, acc9[t]))))))));
            acc10[t] = fma(vec4<f32>(ds10_0), k0, fma(vec4<f32>(ds10_1), k1, fma(vec4<f32>(ds10_2), k2, fma(vec4<f32>(ds10_3), k3, fma(vec4<f32>(ds10_4), k4, fma(vec4<f32>(ds10_5), k5, fma(vec4<f32>(ds10_6), k6, fma(vec4<f32>(ds10_7), k7, acc10[t]))))))));
            acc11[t] = fma(vec4<f32>(ds11_0), k0, fma(vec4<f32>(ds11_1), k1, fma(vec4<f32>(ds11_2), k2, fma(vec4<f32>(ds11_3), k3, fma(vec4<f32>(ds11_4), k4, fma(vec4<f32>(ds11_5), k5, fma(vec4<f32>(ds11_6), k6, fma(vec4<f32>(ds11_7), k7, acc11[t]))))))));
            acc12[t] = fma(vec4<f32>(ds12_0), k0, fma(vec4<f32>(ds12_1), k1, fma(vec4<f32>(ds12_2), k2, fma(vec4<f32>(ds12_3), k3, fma(vec4<f32>(ds12_4), k4, fma(vec4<f32>(ds12_5), k5, fma(vec4<f32>(ds12_6), k6, fma(vec4<f32>(ds12_7), k7, acc12[t]))))))));
            acc13[t] = fma(vec4<f32>(ds13_0), k0, fma(vec4<f32>(ds13_1), k1, fma(vec4<f32>(ds13_2), k2, fma(vec4<f32>(ds13_3), k3, fma(vec4<f32>(ds13_4), k4, fma(vec4<f32>(ds13_5), k5, fma(vec4<f32>(ds13_6), k6, fma(vec4<f32>(ds13_7), k7, acc13[t]))))))));
            acc14[t] = fma(vec4<f32>(ds14_0), k0, fma(vec4<f32>(ds14_1), k1, fma(vec4<f32>(ds14_2), k2, fma(vec4<f32>(ds14_3), k3, fma(vec4<f32>(ds14_4), k4, fma(vec4<f32>(ds14_5), k5, fma(vec4<f32>(ds14_6), k6, fma(vec4<f32>(ds14_7), k7, acc14[t]))))))));
            acc15[t] = fma(vec4<f32>(ds15_0), k0, fma(vec4<f32>(ds15_1), k1, fma(vec4<f32>(ds15_2), k2, fma(vec4<f32>(ds15_3), k3, fma(vec4<f32>(ds15_4), k4, fma(vec4<f32>(ds15_5), k5, fma(vec4<f32>(ds15_6), k6, fma(vec4<f32>(ds15_7), k7, acc15[t]))))))));
        }
    }
    let orow = (z * p.nq + i0) * D4;
    for (var t = 0u; t < OWN; t++) {
        let e = sid + 8u * t;
        if (e < D4 && cl < p.b * blocks) {
            if (i0 + 0u < p.nq) { out[orow + 0u * D4 + e] = acc0[t] * p.scale; }
            if (i0 + 1u < p.nq) { out[orow + 1u * D4 + e] = acc1[t] * p.scale; }
            if (i0 + 2u < p.nq) { out[orow + 2u * D4 + e] = acc2[t] * p.scale; }
            if (i0 + 3u < p.nq) { out[orow + 3u * D4 + e] = acc3[t] * p.scale; }
            if (i0 + 4u < p.nq) { out[orow + 4u * D4 + e] = acc4[t] * p.scale; }
            if (i0 + 5u < p.nq) { out[orow + 5u * D4 + e] = acc5[t] * p.scale; }
            if (i0 + 6u < p.nq) { out[orow + 6u * D4 + e] = acc6[t] * p.scale; }
            if (i0 + 7u < p.nq) { out[orow + 7u * D4 + e] = acc7[t] * p.scale; }
            if (i0 + 8u < p.nq) { out[orow + 8u * D4 + e] = acc8[t] * p.scale; }
            if (i0 + 9u < p.nq) { out[orow + 9u * D4 + e] = acc9[t] * p.scale; }
            if (i0 + 10u < p.nq) { out[orow + 10u * D4 + e] = acc10[t] * p.scale; }
            if (i0 + 11u < p.nq) { out[orow + 11u * D4 + e] = acc11[t] * p.scale; }
            if (i0 + 12u < p.nq) { out[orow + 12u * D4 + e] = acc12[t] * p.scale; }
            if (i0 + 13u < p.nq) { out[orow + 13u * D4 + e] = acc13[t] * p.scale; }
            if (i0 + 14u < p.nq) { out[orow + 14u * D4 + e] = acc14[t] * p.scale; }
            if (i0 + 15u < p.nq) { out[orow + 15u * D4 + e] = acc15[t] * p.scale; }
        }
    }
}
#endif

#ifdef GRAD_KV
// A cluster per RN keys: their K and V rows are held pre-shuffled; lane c takes query i0 + c of
// each block of 8 (its q and dO rows, lse and delta), forms the keys' scores and dP entries by
// chains, P and dS; then each lane adds the block's 8 queries, weighted by the P (for dv) and dS
// (for dk) shuffled from their lanes, into the dk and dv vec4s it owns.
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32, @builtin(subgroup_invocation_id) lane: u32) {
    let p = params;
    let cl = linear_group(wg, nwg) * 8u + lid / 8u;
    let sid = lane % 8u;
    let cb = lane - sid;
    let blocks = (p.nk + RN - 1u) / RN;
    let z = min(cl / blocks, p.b - 1u);
    let j0 = (cl % blocks) * RN;
    let kb = k_base(p, z);
    let vb = v_base(p, z);
    var kr: array<vec4<f32>, D4>;
    var vr: array<vec4<f32>, D4>;
    var kb0: array<vec4<f32>, D4>;
    var kb1: array<vec4<f32>, D4>;
    var kb2: array<vec4<f32>, D4>;
    var kb3: array<vec4<f32>, D4>;
    var kb4: array<vec4<f32>, D4>;
    var kb5: array<vec4<f32>, D4>;
    var kb6: array<vec4<f32>, D4>;
    var kb7: array<vec4<f32>, D4>;
    var kb8: array<vec4<f32>, D4>;
    var kb9: array<vec4<f32>, D4>;
    var kb10: array<vec4<f32>, D4>;
    var kb11: array<vec4<f32>, D4>;
    var kb12: array<vec4<f32>, D4>;
    var kb13: array<vec4<f32>, D4>;
    var kb14: array<vec4<f32>, D4>;
    var kb15: array<vec4<f32>, D4>;
    var vb0: array<vec4<f32>, D4>;
    var vb1: array<vec4<f32>, D4>;
    var vb2: array<vec4<f32>, D4>;
    var vb3: array<vec4<f32>, D4>;
    var vb4: array<vec4<f32>, D4>;
    var vb5: array<vec4<f32>, D4>;
    var vb6: array<vec4<f32>, D4>;
    var vb7: array<vec4<f32>, D4>;
    var vb8: array<vec4<f32>, D4>;
    var vb9: array<vec4<f32>, D4>;
    var vb10: array<vec4<f32>, D4>;
    var vb11: array<vec4<f32>, D4>;
    var vb12: array<vec4<f32>, D4>;
    var vb13: array<vec4<f32>, D4>;
    var vb14: array<vec4<f32>, D4>;
    var vb15: array<vec4<f32>, D4>;
    let ja = min(j0 + sid, p.nk - 1u);
    for (var e = 0u; e < D4; e++) { kr[e] = kl(kb + ja * p.k_rs + e); vr[e] = vl(vb + ja * p.v_rs + e); }
    for (var e = 0u; e < D4; e++) {
        kb0[e] = subgroupShuffle(kr[e], cb + 0u); kb1[e] = subgroupShuffle(kr[e], cb + 1u); kb2[e] = subgroupShuffle(kr[e], cb + 2u); kb3[e] = subgroupShuffle(kr[e], cb + 3u); kb4[e] = subgroupShuffle(kr[e], cb + 4u); kb5[e] = subgroupShuffle(kr[e], cb + 5u); kb6[e] = subgroupShuffle(kr[e], cb + 6u); kb7[e] = subgroupShuffle(kr[e], cb + 7u);
    }
    for (var e = 0u; e < D4; e++) {
        vb0[e] = subgroupShuffle(vr[e], cb + 0u); vb1[e] = subgroupShuffle(vr[e], cb + 1u); vb2[e] = subgroupShuffle(vr[e], cb + 2u); vb3[e] = subgroupShuffle(vr[e], cb + 3u); vb4[e] = subgroupShuffle(vr[e], cb + 4u); vb5[e] = subgroupShuffle(vr[e], cb + 5u); vb6[e] = subgroupShuffle(vr[e], cb + 6u); vb7[e] = subgroupShuffle(vr[e], cb + 7u);
    }
    let jc = min(j0 + 8u + sid, p.nk - 1u);
    for (var e = 0u; e < D4; e++) { kr[e] = kl(kb + jc * p.k_rs + e); vr[e] = vl(vb + jc * p.v_rs + e); }
    for (var e = 0u; e < D4; e++) {
        kb8[e] = subgroupShuffle(kr[e], cb + 0u); kb9[e] = subgroupShuffle(kr[e], cb + 1u); kb10[e] = subgroupShuffle(kr[e], cb + 2u); kb11[e] = subgroupShuffle(kr[e], cb + 3u); kb12[e] = subgroupShuffle(kr[e], cb + 4u); kb13[e] = subgroupShuffle(kr[e], cb + 5u); kb14[e] = subgroupShuffle(kr[e], cb + 6u); kb15[e] = subgroupShuffle(kr[e], cb + 7u);
    }
    for (var e = 0u; e < D4; e++) {
        vb8[e] = subgroupShuffle(vr[e], cb + 0u); vb9[e] = subgroupShuffle(vr[e], cb + 1u); vb10[e] = subgroupShuffle(vr[e], cb + 2u); vb11[e] = subgroupShuffle(vr[e], cb + 3u); vb12[e] = subgroupShuffle(vr[e], cb + 4u); vb13[e] = subgroupShuffle(vr[e], cb + 5u); vb14[e] = subgroupShuffle(vr[e], cb + 6u); vb15[e] = subgroupShuffle(vr[e], cb + 7u);
    }
    var dk0: array<vec4<f32>, OWN>; var dv0: array<vec4<f32>, OWN>;
    var dk1: array<vec4<f32>, OWN>; var dv1: array<vec4<f32>, OWN>;
    var dk2: array<vec4<f32>, OWN>; var dv2: array<vec4<f32>, OWN>;
    var dk3: array<vec4<f32>, OWN>; var dv3: array<vec4<f32>, OWN>;
    var dk4: array<vec4<f32>, OWN>; var dv4: array<vec4<f32>, OWN>;
    var dk5: array<vec4<f32>, OWN>; var dv5: array<vec4<f32>, OWN>;
    var dk6: array<vec4<f32>, OWN>; var dv6: array<vec4<f32>, OWN>;
    var dk7: array<vec4<f32>, OWN>; var dv7: array<vec4<f32>, OWN>;
    var dk8: array<vec4<f32>, OWN>; var dv8: array<vec4<f32>, OWN>;
    var dk9: array<vec4<f32>, OWN>; var dv9: array<vec4<f32>, OWN>;
    var dk10: array<vec4<f32>, OWN>; var dv10: array<vec4<f32>, OWN>;
    var dk11: array<vec4<f32>, OWN>; var dv11: array<vec4<f32>, OWN>;
    var dk12: array<vec4<f32>, OWN>; var dv12: array<vec4<f32>, OWN>;
    var dk13: array<vec4<f32>, OWN>; var dv13: array<vec4<f32>, OWN>;
    var dk14: array<vec4<f32>, OWN>; var dv14: array<vec4<f32>, OWN>;
    var dk15: array<vec4<f32>, OWN>; var dv15: array<vec4<f32>, OWN>;
    let qb = q_base(p, z);
    let gbase = g_base(p, z);
    var qr: array<vec4<f32>, D4>;
    var gr: array<vec4<f32>, D4>;
    for (var i0 = 0u; i0 < p.nq; i0 += 8u) {
        let qi = min(i0 + sid, p.nq - 1u);
        let qrow = qb + qi * p.q_rs;
        let grow = gbase + qi * D4;
        for (var e = 0u; e < D4; e++) { qr[e] = ql(qrow + e) * p.scale; }
        for (var e = 0u; e < D4; e++) { gr[e] = gl(grow + e); }
        let valid = i0 + sid < p.nq;
        let lse_mine = lse[p.lse_off + z * p.lse_rs + qi];
        let delta_mine = delta[z * p.nq + qi];
        var s0 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s0 = fma(kb0[e], qr[e], s0); }
        var t0 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t0 = fma(vb0[e], gr[e], t0); }
        let pr0 = select(0.0, exp(hsum(s0) - lse_mine), valid);
        let ds0 = pr0 * (hsum(t0) - delta_mine);
        var s1 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s1 = fma(kb1[e], qr[e], s1); }
        var t1 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t1 = fma(vb1[e], gr[e], t1); }
        let pr1 = select(0.0, exp(hsum(s1) - lse_mine), valid);
        let ds1 = pr1 * (hsum(t1) - delta_mine);
        var s2 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s2 = fma(kb2[e], qr[e], s2); }
        var t2 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t2 = fma(vb2[e], gr[e], t2); }
        let pr2 = select(0.0, exp(hsum(s2) - lse_mine), valid);
        let ds2 = pr2 * (hsum(t2) - delta_mine);
        var s3 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s3 = fma(kb3[e], qr[e], s3); }
        var t3 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t3 = fma(vb3[e], gr[e], t3); }
        let pr3 = select(0.0, exp(hsum(s3) - lse_mine), valid);
        let ds3 = pr3 * (hsum(t3) - delta_mine);
        var s4 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s4 = fma(kb4[e], qr[e], s4); }
        var t4 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t4 = fma(vb4[e], gr[e], t4); }
        let pr4 = select(0.0, exp(hsum(s4) - lse_mine), valid);
        let ds4 = pr4 * (hsum(t4) - delta_mine);
        var s5 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s5 = fma(kb5[e], qr[e], s5); }
        var t5 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t5 = fma(vb5[e], gr[e], t5); }
        let pr5 = select(0.0, exp(hsum(s5) - lse_mine), valid);
        let ds5 = pr5 * (hsum(t5) - delta_mine);
        var s6 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s6 = fma(kb6[e], qr[e], s6); }
        var t6 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t6 = fma(vb6[e], gr[e], t6); }
        let pr6 = select(0.0, exp(hsum(s6) - lse_mine), valid);
        let ds6 = pr6 * (hsum(t6) - delta_mine);
        var s7 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s7 = fma(kb7[e], qr[e], s7); }
        var t7 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t7 = fma(vb7[e], gr[e], t7); }
        let pr7 = select(0.0, exp(hsum(s7) - lse_mine), valid);
        let ds7 = pr7 * (hsum(t7) - delta_mine);
        var s8 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s8 = fma(kb8[e], qr[e], s8); }
        var t8 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t8 = fma(vb8[e], gr[e], t8); }
        let pr8 = select(0.0, exp(hsum(s8) - lse_mine), valid);
        let ds8 = pr8 * (hsum(t8) - delta_mine);
        var s9 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s9 = fma(kb9[e], qr[e], s9); }
        var t9 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t9 = fma(vb9[e], gr[e], t9); }
        let pr9 = select(0.0, exp(hsum(s9) - lse_mine), valid);
        let ds9 = pr9 * (hsum(t9) - delta_mine);
        var s10 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s10 = fma(kb10[e], qr[e], s10); }
        var t10 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t10 = fma(vb10[e], gr[e], t10); }
        let pr10 = select(0.0, exp(hsum(s10) - lse_mine), valid);
        let ds10 = pr10 * (hsum(t10) - delta_mine);
        var s11 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s11 = fma(kb11[e], qr[e], s11); }
        var t11 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t11 = fma(vb11[e], gr[e], t11); }
        let pr11 = select(0.0, exp(hsum(s11) - lse_mine), valid);
        let ds11 = pr11 * (hsum(t11) - delta_mine);
        var s12 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s12 = fma(kb12[e], qr[e], s12); }
        var t12 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t12 = fma(vb12[e], gr[e], t12); }
        let pr12 = select(0.0, exp(hsum(s12) - lse_mine), valid);
        let ds12 = pr12 * (hsum(t12) - delta_mine);
        var s13 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s13 = fma(kb13[e], qr[e], s13); }
        var t13 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t13 = fma(vb13[e], gr[e], t13); }
        let pr13 = select(0.0, exp(hsum(s13) - lse_mine), valid);
        let ds13 = pr13 * (hsum(t13) - delta_mine);
        var s14 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s14 = fma(kb14[e], qr[e], s14); }
        var t14 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t14 = fma(vb14[e], gr[e], t14); }
        let pr14 = select(0.0, exp(hsum(s14) - lse_mine), valid);
        let ds14 = pr14 * (hsum(t14) - delta_mine);
        var s15 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s15 = fma(kb15[e], qr[e], s15); }
        var t15 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { t15 = fma(vb15[e], gr[e], t15); }
        let pr15 = select(0.0, exp(hsum(s15) - lse_mine), valid);
        let ds15 = pr15 * (hsum(t15) - delta_mine);
        let pr0_0 = subgroupShuffle(pr0, cb + 0u); let pr0_1 = subgroupShuffle(pr0, cb + 1u); let pr0_2 = subgroupShuffle(pr0, cb + 2u); let pr0_3 = subgroupShuffle(pr0, cb + 3u); let pr0_4 = subgroupShuffle(pr0, cb + 4u); let pr0_5 = subgroupShuffle(pr0, cb + 5u); let pr0_6 = subgroupShuffle(pr0, cb + 6u); let pr0_7 = subgroupShuffle(pr0, cb + 7u);
        let pr1_0 = subgroupShuffle(pr1, cb + 0u); let pr1_1 = subgroupShuffle(pr1, cb + 1u); let pr1_2 = subgroupShuffle(pr1, cb + 2u); let pr1_3 = subgroupShuffle(pr1, cb + 3u); let pr1_4 = subgroupShuffle(pr1, cb + 4u); let pr1_5 = subgroupShuffle(pr1, cb + 5u); let pr1_6 = subgroupShuffle(pr1, cb + 6u); let pr1_7 = subgroupShuffle(pr1, cb + 7u);
        let pr2_0 = subgroupShuffle(pr2, cb + 0u); let pr2_1 = subgroupShuffle(pr2, cb + 1u); let pr2_2 = subgroupShuffle(pr2, cb + 2u); let pr2_3 = subgroupShuffle(pr2, cb + 3u); let pr2_4 = subgroupShuffle(pr2, cb + 4u); let pr2_5 = subgroupShuffle(pr2, cb + 5u); let pr2_6 = subgroupShuffle(pr2, cb + 6u); let pr2_7 = subgroupShuffle(pr2, cb + 7u);
        let pr3_0 = subgroupShuffle(pr3, cb + 0u); let pr3_1 = subgroupShuffle(pr3, cb + 1u); let pr3_2 = subgroupShuffle(pr3, cb + 2u); let pr3_3 = subgroupShuffle(pr3, cb + 3u); let pr3_4 = subgroupShuffle(pr3, cb + 4u); let pr3_5 = subgroupShuffle(pr3, cb + 5u); let pr3_6 = subgroupShuffle(pr3, cb + 6u); let pr3_7 = subgroupShuffle(pr3, cb + 7u);
        let pr4_0 = subgroupShuffle(pr4, cb + 0u); let pr4_1 = subgroupShuffle(pr4, cb + 1u); let pr4_2 = subgroupShuffle(pr4, cb + 2u); let pr4_3 = subgroupShuffle(pr4, cb + 3u); let pr4_4 = subgroupShuffle(pr4, cb + 4u); let pr4_5 = subgroupShuffle(pr4, cb + 5u); let pr4_6 = subgroupShuffle(pr4, cb + 6u); let pr4_7 = subgroupShuffle(pr4, cb + 7u);
        let pr5_0 = subgroupShuffle(pr5, cb + 0u); let pr5_1 = subgroupShuffle(pr5, cb + 1u); let pr5_2 = subgroupShuffle(pr5, cb + 2u); let pr5_3 = subgroupShuffle(pr5, cb + 3u); let pr5_4 = subgroupShuffle(pr5, cb + 4u); let pr5_5 = subgroupShuffle(pr5, cb + 5u); let pr5_6 = subgroupShuffle(pr5, cb + 6u); let pr5_7 = subgroupShuffle(pr5, cb + 7u);
        let pr6_0 = subgroupShuffle(pr6, cb + 0u); let pr6_1 = subgroupShuffle(pr6, cb + 1u); let pr6_2 = subgroupShuffle(pr6, cb + 2u); let pr6_3 = subgroupShuffle(pr6, cb + 3u); let pr6_4 = subgroupShuffle(pr6, cb + 4u); let pr6_5 = subgroupShuffle(pr6, cb + 5u); let pr6_6 = subgroupShuffle(pr6, cb + 6u); let pr6_7 = subgroupShuffle(pr6, cb + 7u);
        let pr7_0 = subgroupShuffle(pr7, cb + 0u); let pr7_1 = subgroupShuffle(pr7, cb + 1u); let pr7_2 = subgroupShuffle(pr7, cb + 2u); let pr7_3 = subgroupShuffle(pr7, cb + 3u); let pr7_4 = subgroupShuffle(pr7, cb + 4u); let pr7_5 = subgroupShuffle(pr7, cb + 5u); let pr7_6 = subgroupShuffle(pr7, cb + 6u); let pr7_7 = subgroupShuffle(pr7, cb + 7u);
        let pr8_0 = subgroupShuffle(pr8, cb + 0u); let pr8_1 = subgroupShuffle(pr8, cb + 1u); let pr8_2 = subgroupShuffle(pr8, cb + 2u); let pr8_3 = subgroupShuffle(pr8, cb + 3u); let pr8_4 = subgroupShuffle(pr8, cb + 4u); let pr8_5 = subgroupShuffle(pr8, cb + 5u); let pr8_6 = subgroupShuffle(pr8, cb + 6u); let pr8_7 = subgroupShuffle(pr8, cb + 7u);
        let pr9_0 = subgroupShuffle(pr9, cb + 0u); let pr9_1 = subgroupShuffle(pr9, cb + 1u); let pr9_2 = subgroupShuffle(pr9, cb + 2u); let pr9_3 = subgroupShuffle(pr9, cb + 3u); let pr9_4 = subgroupShuffle(pr9, cb + 4u); let pr9_5 = subgroupShuffle(pr9, cb + 5u); let pr9_6 = subgroupShuffle(pr9, cb + 6u); let pr9_7 = subgroupShuffle(pr9, cb + 7u);
        let pr10_0 = subgroupShuffle(pr10, cb + 0u); let pr10_1 = subgroupShuffle(pr10, cb + 1u); let pr10_2 = subgroupShuffle(pr10, cb + 2u); let pr10_3 = subgroupShuffle(pr10, cb + 3u); let pr10_4 = subgroupShuffle(pr10, cb + 4u); let pr10_5 = subgroupShuffle(pr10, cb + 5u); let pr10_6 = subgroupShuffle(pr10, cb + 6u); let pr10_7 = subgroupShuffle(pr10, cb + 7u);
        let pr11_0 = subgroupShuffle(pr11, cb + 0u); let pr11_1 = subgroupShuffle(pr11, cb + 1u); let pr11_2 = subgroupShuffle(pr11, cb + 2u); let pr11_3 = subgroupShuffle(pr11, cb + 3u); let pr11_4 = subgroupShuffle(pr11, cb + 4u); let pr11_5 = subgroupShuffle(pr11, cb + 5u); let pr11_6 = subgroupShuffle(pr11, cb + 6u); let pr11_7 = subgroupShuffle(pr11, cb + 7u);
        let pr12_0 = subgroupShuffle(pr12, cb + 0u); let pr12_1 = subgroupShuffle(pr12, cb + 1u); let pr12_2 = subgroupShuffle(pr12, cb + 2u); let pr12_3 = subgroupShuffle(pr12, cb + 3u); let pr12_4 = subgroupShuffle(pr12, cb + 4u); let pr12_5 = subgroupShuffle(pr12, cb + 5u); let pr12_6 = subgroupShuffle(pr12, cb + 6u); let pr12_7 = subgroupShuffle(pr12, cb + 7u);
        let pr13_0 = subgroupShuffle(pr13, cb + 0u); let pr13_1 = subgroupShuffle(pr13, cb + 1u); let pr13_2 = subgroupShuffle(pr13, cb + 2u); let pr13_3 = subgroupShuffle(pr13, cb + 3u); let pr13_4 = subgroupShuffle(pr13, cb + 4u); let pr13_5 = subgroupShuffle(pr13, cb + 5u); let pr13_6 = subgroupShuffle(pr13, cb + 6u); let pr13_7 = subgroupShuffle(pr13, cb + 7u);
        let pr14_0 = subgroupShuffle(pr14, cb + 0u); let pr14_1 = subgroupShuffle(pr14, cb + 1u); let pr14_2 = subgroupShuffle(pr14, cb + 2u); let pr14_3 = subgroupShuffle(pr14, cb + 3u); let pr14_4 = subgroupShuffle(pr14, cb + 4u); let pr14_5 = subgroupShuffle(pr14, cb + 5u); let pr14_6 = subgroupShuffle(pr14, cb + 6u); let pr14_7 = subgroupShuffle(pr14, cb + 7u);
        let pr15_0 = subgroupShuffle(pr15, cb + 0u); let pr15_1 = subgroupShuffle(pr15, cb + 1u); let pr15_2 = subgroupShuffle(pr15, cb + 2u); let pr15_3 = subgroupShuffle(pr15, cb + 3u); let pr15_4 = subgroupShuffle(pr15, cb + 4u); let pr15_5 = subgroupShuffle(pr15, cb + 5u); let pr15_6 = subgroupShuffle(pr15, cb + 6u); let pr15_7 = subgroupShuffle(pr15, cb + 7u);
        let ds0_0 = subgroupShuffle(ds0, cb + 0u); let ds0_1 = subgroupShuffle(ds0, cb + 1u); let ds0_2 = subgroupShuffle(ds0, cb + 2u); let ds0_3 = subgroupShuffle(ds0, cb + 3u); let ds0_4 = subgroupShuffle(ds0, cb + 4u); let ds0_5 = subgroupShuffle(ds0, cb + 5u); let ds0_6 = subgroupShuffle(ds0, cb + 6u); let ds0_7 = subgroupShuffle(ds0, cb + 7u);
        let ds1_0 = subgroupShuffle(ds1, cb + 0u); let ds1_1 = subgroupShuffle(ds1, cb + 1u); let ds1_2 = subgroupShuffle(ds1, cb + 2u); let ds1_3 = subgroupShuffle(ds1, cb + 3u); let ds1_4 = subgroupShuffle(ds1, cb + 4u); let ds1_5 = subgroupShuffle(ds1, cb + 5u); let ds1_6 = subgroupShuffle(ds1, cb + 6u); let ds1_7 = subgroupShuffle(ds1, cb + 7u);
        let ds2_0 = subgroupShuffle(ds2, cb + 0u); let ds2_1 = subgroupShuffle(ds2, cb + 1u); let ds2_2 = subgroupShuffle(ds2, cb + 2u); let ds2_3 = subgroupShuffle(ds2, cb + 3u); let ds2_4 = subgroupShuffle(ds2, cb + 4u); let ds2_5 = subgroupShuffle(ds2, cb + 5u); let ds2_6 = subgroupShuffle(ds2, cb + 6u); let ds2_7 = subgroupShuffle(ds2, cb + 7u);
        let ds3_0 = subgroupShuffle(ds3, cb + 0u); let ds3_1 = subgroupShuffle(ds3, cb + 1u); let ds3_2 = subgroupShuffle(ds3, cb + 2u); let ds3_3 = subgroupShuffle(ds3, cb + 3u); let ds3_4 = subgroupShuffle(ds3, cb + 4u); let ds3_5 = subgroupShuffle(ds3, cb + 5u); let ds3_6 = subgroupShuffle(ds3, cb + 6u); let ds3_7 = subgroupShuffle(ds3, cb + 7u);
        let ds4_0 = subgroupShuffle(ds4, cb + 0u); let ds4_1 = subgroupShuffle(ds4, cb + 1u); let ds4_2 = subgroupShuffle(ds4, cb + 2u); let ds4_3 = subgroupShuffle(ds4, cb + 3u); let ds4_4 = subgroupShuffle(ds4, cb + 4u); let ds4_5 = subgroupShuffle(ds4, cb + 5u); let ds4_6 = subgroupShuffle(ds4, cb + 6u); let ds4_7 = subgroupShuffle(ds4, cb + 7u);
        let ds5_0 = subgroupShuffle(ds5, cb + 0u); let ds5_1 = subgroupShuffle(ds5, cb + 1u); let ds5_2 = subgroupShuffle(ds5, cb + 2u); let ds5_3 = subgroupShuffle(ds5, cb + 3u); let ds5_4 = subgroupShuffle(ds5, cb + 4u); let ds5_5 = subgroupShuffle(ds5, cb + 5u); let ds5_6 = subgroupShuffle(ds5, cb + 6u); let ds5_7 = subgroupShuffle(ds5, cb + 7u);
        let ds6_0 = subgroupShuffle(ds6, cb + 0u); let ds6_1 = subgroupShuffle(ds6, cb + 1u); let ds6_2 = subgroupShuffle(ds6, cb + 2u); let ds6_3 = subgroupShuffle(ds6, cb + 3u); let ds6_4 = subgroupShuffle(ds6, cb + 4u); let ds6_5 = subgroupShuffle(ds6, cb + 5u); let ds6_6 = subgroupShuffle(ds6, cb + 6u); let ds6_7 = subgroupShuffle(ds6, cb + 7u);
        let ds7_0 = subgroupShuffle(ds7, cb + 0u); let ds7_1 = subgroupShuffle(ds7, cb + 1u); let ds7_2 = subgroupShuffle(ds7, cb + 2u); let ds7_3 = subgroupShuffle(ds7, cb + 3u); let ds7_4 = subgroupShuffle(ds7, cb + 4u); let ds7_5 = subgroupShuffle(ds7, cb + 5u); let ds7_6 = subgroupShuffle(ds7, cb + 6u); let ds7_7 = subgroupShuffle(ds7, cb + 7u);
        let ds8_0 = subgroupShuffle(ds8, cb + 0u); let ds8_1 = subgroupShuffle(ds8, cb + 1u); let ds8_2 = subgroupShuffle(ds8, cb + 2u); let ds8_3 = subgroupShuffle(ds8, cb + 3u); let ds8_4 = subgroupShuffle(ds8, cb + 4u); let ds8_5 = subgroupShuffle(ds8, cb + 5u); let ds8_6 = subgroupShuffle(ds8, cb + 6u); let ds8_7 = subgroupShuffle(ds8, cb + 7u);
        let ds9_0 = subgroupShuffle(ds9, cb + 0u); let ds9_1 = subgroupShuffle(ds9, cb + 1u); let ds9_2 = subgroupShuffle(ds9, cb + 2u); let ds9_3 = subgroupShuffle(ds9, cb + 3u); let ds9_4 = subgroupShuffle(ds9, cb + 4u); let ds9_5 = subgroupShuffle(ds9, cb + 5u); let ds9_6 = subgroupShuffle(ds9, cb + 6u); let ds9_7 = subgroupShuffle(ds9, cb + 7u);
        let ds10_0 = subgroupShuffle(ds10, cb + 0u); let ds10_1 = subgroupShuffle(ds10, cb + 1u); let ds10_2 = subgroupShuffle(ds10, cb + 2u); let ds10_3 = subgroupShuffle(ds10, cb + 3u); let ds10_4 = subgroupShuffle(ds10, cb + 4u); let ds10_5 = subgroupShuffle(ds10, cb + 5u); let ds10_6 = subgroupShuffle(ds10, cb + 6u); let ds10_7 = subgroupShuffle(ds10, cb + 7u);
        let ds11_0 = subgroupShuffle(ds11, cb + 0u); let ds11_1 = subgroupShuffle(ds11, cb + 1u); let ds11_2 = subgroupShuffle(ds11, cb + 2u); let ds11_3 = subgroupShuffle(ds11, cb + 3u); let ds11_4 = subgroupShuffle(ds11, cb + 4u); let ds11_5 = subgroupShuffle(ds11, cb + 5u); let ds11_6 = subgroupShuffle(ds11, cb + 6u); let ds11_7 = subgroupShuffle(ds11, cb + 7u);
        let ds12_0 = subgroupShuffle(ds12, cb + 0u); let ds12_1 = subgroupShuffle(ds12, cb + 1u); let ds12_2 = subgroupShuffle(ds12, cb + 2u); let ds12_3 = subgroupShuffle(ds12, cb + 3u); let ds12_4 = subgroupShuffle(ds12, cb + 4u); let ds12_5 = subgroupShuffle(ds12, cb + 5u); let ds12_6 = subgroupShuffle(ds12, cb + 6u); let ds12_7 = subgroupShuffle(ds12, cb + 7u);
        let ds13_0 = subgroupShuffle(ds13, cb + 0u); let ds13_1 = subgroupShuffle(ds13, cb + 1u); let ds13_2 = subgroupShuffle(ds13, cb + 2u); let ds13_3 = subgroupShuffle(ds13, cb + 3u); let ds13_4 = subgroupShuffle(ds13, cb + 4u); let ds13_5 = subgroupShuffle(ds13, cb + 5u); let ds13_6 = subgroupShuffle(ds13, cb + 6u); let ds13_7 = subgroupShuffle(ds13, cb + 7u);
        let ds14_0 = subgroupShuffle(ds14, cb + 0u); let ds14_1 = subgroupShuffle(ds14, cb + 1u); let ds14_2 = subgroupShuffle(ds14, cb + 2u); let ds14_3 = subgroupShuffle(ds14, cb + 3u); let ds14_4 = subgroupShuffle(ds14, cb + 4u); let ds14_5 = subgroupShuffle(ds14, cb + 5u); let ds14_6 = subgroupShuffle(ds14, cb + 6u); let ds14_7 = subgroupShuffle(ds14, cb + 7u);
        let ds15_0 = subgroupShuffle(ds15, cb + 0u); let ds15_1 = subgroupShuffle(ds15, cb + 1u); let ds15_2 = subgroupShuffle(ds15, cb + 2u); let ds15_3 = subgroupShuffle(ds15, cb + 3u); let ds15_4 = subgroupShuffle(ds15, cb + 4u); let ds15_5 = subgroupShuffle(ds15, cb + 5u); let ds15_6 = subgroupShuffle(ds15, cb + 6u); let ds15_7 = subgroupShuffle(ds15, cb + 7u);
        for (var t = 0u; t < OWN; t++) {
            let ev = min(sid + 8u * t, D4 - 1u);
            let g0 = gl(gbase + min(i0 + 0u, p.nq - 1u) * D4 + ev);
            let g1 = gl(gbase + min(i0 + 1u, p.nq - 1u) * D4 + ev);
            let g2 = gl(gbase + min(i0 + 2u, p.nq - 1u) * D4 + ev);
            let g3 = gl(gbase + min(i0 + 3u, p.nq - 1u) * D4 + ev);
            let g4 = gl(gbase + min(i0 + 4u, p.nq - 1u) * D4 + ev);
            let g5 = gl(gbase + min(i0 + 5u, p.nq - 1u) * D4 + ev);
            let g6 = gl(gbase + min(i0 + 6u, p.nq - 1u) * D4 + ev);
            let g7 = gl(gbase + min(i0 + 7u, p.nq - 1u) * D4 + ev);
            let q0 = ql(qb + min(i0 + 0u, p.nq - 1u) * p.q_rs + ev);
            let q1 = ql(qb + min(i0 + 1u, p.nq - 1u) * p.q_rs + ev);
            let q2 = ql(qb + min(i0 + 2u, p.nq - 1u) * p.q_rs + ev);
            let q3 = ql(qb + min(i0 + 3u, p.nq - 1u) * p.q_rs + ev);
            let q4 = ql(qb + min(i0 + 4u, p.nq - 1u) * p.q_rs + ev);
            let q5 = ql(qb + min(i0 + 5u, p.nq - 1u) * p.q_rs + ev);
            let q6 = ql(qb + min(i0 + 6u, p.nq - 1u) * p.q_rs + ev);
            let q7 = ql(qb + min(i0 + 7u, p.nq - 1u) * p.q_rs + ev);
            dv0[t] = fma(vec4<f32>(pr0_0), g0, fma(vec4<f32>(pr0_1), g1, fma(vec4<f32>(pr0_2), g2, fma(vec4<f32>(pr0_3), g3, fma(vec4<f32>(pr0_4), g4, fma(vec4<f32>(pr0_5), g5, fma(vec4<f32>(pr0_6), g6, fma(vec4<f32>(pr0_7), g7, dv0[t]))))))));
            dv1[t] = fma(vec4<f32>(pr1_0), g0, fma(vec4<f32>(pr1_1), g1, fma(vec4<f32>(pr1_2), g2, fma(vec4<f32>(pr1_3), g3, fma(vec4<f32>(pr1_4), g4, fma(vec4<f32>(pr1_5), g5, fma(vec4<f32>(pr1_6), g6, fma(vec4<f32>(pr1_7), g7, dv1[t]))))))));
            dv2[t] = fma(vec4<f32>(pr2_0), g0, fma(vec4<f32>(pr2_1), g1, fma(vec4<f32>(pr2_2), g2, fma(vec4<f32>(pr2_3), g3, fma(vec4<f32>(pr2_4), g4, fma(vec4<f32>(pr2_5), g5, fma(vec4<f32>(pr2_6), g6, fma(vec4<f32>(pr2_7), g7, dv2[t]))))))));
            dv3[t] = fma(vec4<f32>(pr3_0), g0, fma(vec4<f32>(pr3_1), g1, fma(vec4<f32>(pr3_2), g2, fma(vec4<f32>(pr3_3), g3, fma(vec4<f32>(pr3_4), g4, fma(vec4<f32>(pr3_5), g5, fma(vec4<f32>(pr3_6), g6, fma(vec4<f32>(pr3_7), g7, dv3[t]))))))));
            dv4[t] = fma(vec4<f32>(pr4_0), g0, fma(vec4<f32>(pr4_1), g1, fma(vec4<f32>(pr4_2), g2, fma(vec4<f32>(pr4_3), g3, fma(vec4<f32>(pr4_4), g4, fma(vec4<f32>(pr4_5), g5, fma(vec4<f32>(pr4_6), g6, fma(vec4<f32>(pr4_7), g7, dv4[t]))))))));
            dv5[t] = fma(vec4<f32>(pr5_0), g0, fma(vec4<f32>(pr5_1), g1, fma(vec4<f32>(pr5_2), g2, fma(vec4<f32>(pr5_3), g3, fma(vec4<f32>(pr5_4), g4, fma(vec4<f32>(pr5_5), g5, fma(vec4<f32>(pr5_6), g6, fma(vec4<f32>(pr5_7), g7, dv5[t]))))))));
            dv6[t] = fma(vec4<f32>(pr6_0), g0, fma(vec4<f32>(pr6_1), g1, fma(vec4<f32>(pr6_2), g2, fma(vec4<f32>(pr6_3), g3, fma(vec4<f32>(pr6_4), g4, fma(vec4<f32>(pr6_5), g5, fma(vec4<f32>(pr6_6), g6, fma(vec4<f32>(pr6_7), g7, dv6[t]))))))));
            dv7[t] = fma(vec4<f32>(pr7_0), g0, fma(vec4<f32>(pr7_1), g1, fma(vec4<f32>(pr7_2), g2, fma(vec4<f32>(pr7_3), g3, fma(vec4<f32>(pr7_4), g4, fma(vec4<f32>(pr7_5), g5, fma(vec4<f32>(pr7_6), g6, fma(vec4<f32>(pr7_7), g7, dv7[t]))))))));
            dv8[t] = fma(vec4<f32>(pr8_0), g0, fma(vec4<f32>(pr8_1), g1, fma(vec4<f32>(pr8_2), g2, fma(vec4<f32>(pr8_3), g3, fma(vec4<f32>(pr8_4), g4, fma(vec4<f32>(pr8_5), g5, fma(vec4<f32>(pr8_6), g6, fma(vec4<f32>(pr8_7), g7, dv8[t]))))))));
            dv9[t] = fma(vec4<f32>(pr9_0), g0, fma(vec4<f32>(pr9_1), g1, fma(vec4<f32>(pr9_2), g2, fma(vec4<f32>(pr9_3), g3, fma(vec4<f32>(pr9_4), g4, fma(vec4<f32>(pr9_5), g5, fma(vec4<f32>(pr9_6), g6, fma(vec4<f32>(pr9_7), g7, dv9[t]))))))));
            dv10[t] = fma(vec4<f32>(pr10_0), g0, fma(vec4<f32>(pr10_1), g1, fma(vec4<f32>(pr10_2), g2, fma(vec4<f32>(pr10_3), g3, fma(vec4<f32>(pr10_4), g4, fma(vec4<f32>(pr10_5), g5, fma(vec4<f32>(pr10_6), g6, fma(vec4<f32>(pr10_7), g7, dv10[t]))))))));
            dv11[t] = fma(vec4<f32>(pr11_0), g0, fma(vec4<f32>(pr11_1), g1, fma(vec4<f32>(pr11_2), g2, fma(vec4<f32>(pr11_3), g3, fma(vec4<f32>(pr11_4), g4, fma(vec4<f32>(pr11_5), g5, fma(vec4<f32>(pr11_6), g6, fma(vec4<f32>(pr11_7), g7, dv11[t]))))))));
            dv12[t] = fma(vec4<f32>(pr12_0), g0, fma(vec4<f32>(pr12_1), g1, fma(vec4<f32>(pr12_2), g2, fma(vec4<f32>(pr12_3), g3, fma(vec4<f32>(pr12_4), g4, fma(vec4<f32>(pr12_5), g5, fma(vec4<f32>(pr12_6), g6, fma(vec4<f32>(pr12_7), g7, dv12[t]))))))));
            dv13[t] = fma(vec4<f32>(pr13_0), g0, fma(vec4<f32>(pr13_1), g1, fma(vec4<f32>(pr13_2), g2, fma(vec4<f32>(pr13_3), g3, fma(vec4<f32>(pr13_4), g4, fma(vec4<f32>(pr13_5), g5, fma(vec4<f32>(pr13_6), g6, fma(vec4<f32>(pr13_7), g7, dv13[t]))))))));
            dv14[t] = fma(vec4<f32>(pr14_0), g0, fma(vec4<f32>(pr14_1), g1, fma(vec4<f32>(pr14_2), g2, fma(vec4<f32>(pr14_3), g3, fma(vec4<f32>(pr14_4), g4, fma(vec4<f32>(pr14_5), g5, fma(vec4<f32>(pr14_6), g6, fma(vec4<f32>(pr14_7), g7, dv14[t]))))))));
            dv15[t] = fma(vec4<f32>(pr15_0), g0, fma(vec4<f32>(pr15_1), g1, fma(vec4<f32>(pr15_2), g2, fma(vec4<f32>(pr15_3), g3, fma(vec4<f32>(pr15_4), g4, fma(vec4<f32>(pr15_5), g5, fma(vec4<f32>(pr15_6), g6, fma(vec4<f32>(pr15_7), g7, dv15[t]))))))));
            dk0[t] = fma(vec4<f32>(ds0_0), q0, fma(vec4<f32>(ds0_1), q1, fma(vec4<f32>(ds0_2), q2, fma(vec4<f32>(ds0_3), q3, fma(vec4<f32>(ds0_4), q4, fma(vec4<f32>(ds0_5), q5, fma(vec4<f32>(ds0_6), q6, fma(vec4<f32>(ds0_7), q7, dk0[t]))))))));
            dk1[t] = fma(vec4<f32>(ds1_0), q0, fma(vec4<f32>(ds1_1), q1, fma(vec4<f32>(ds1_2), q2, fma(vec4<f32>(ds1_3), q3, fma(vec4<f32>(ds1_4), q4, fma(vec4<f32>(ds1_5), q5, fma(vec4<f32>(ds1_6), q6, fma(vec4<f32>(ds1_7), q7, dk1[t]))))))));
            dk2[t] = fma(vec4<f32>(ds2_0), q0, fma(vec4<f32>(ds2_1), q1, fma(vec4<f32>(ds2_2), q2, fma(vec4<f32>(ds2_3), q3, fma(vec4<f32>(ds2_4), q4, fma(vec4<f32>(ds2_5), q5, fma(vec4<f32>(ds2_6), q6, fma(vec4<f32>(ds2_7), q7, dk2[t]))))))));
            dk3[t] = fma(vec4<f32>(ds3_0), q0, fma(vec4<f32>(ds3_1), q1, fma(vec4<f32>(ds3_2), q2, fma(vec4<f32>(ds3_3), q3, fma(vec4<f32>(ds3_4), q4, fma(vec4<f32>(ds3_5), q5, fma(vec4<f32>(ds3_6), q6, fma(vec4<f32>(ds3_7), q7, dk3[t]))))))));
            dk4[t] = fma(vec4<f32>(ds4_0), q0, fma(vec4<f32>(ds4_1), q1, fma(vec4<f32>(ds4_2), q2, fma(vec4<f32>(ds4_3), q3, fma(vec4<f32>(ds4_4), q4, fma(vec4<f32>(ds4_5), q5, fma(vec4<f32>(ds4_6), q6, fma(vec4<f32>(ds4_7), q7, dk4[t]))))))));
            dk5[t] = fma(vec4<f32>(ds5_0), q0, fma(vec4<f32>(ds5_1), q1, fma(vec4<f32>(ds5_2), q2, fma(vec4<f32>(ds5_3), q3, fma(vec4<f32>(ds5_4), q4, fma(vec4<f32>(ds5_5), q5, fma(vec4<f32>(ds5_6), q6, fma(vec4<f32>(ds5_7), q7, dk5[t]))))))));
            dk6[t] = fma(vec4<f32>(ds6_0), q0, fma(vec4<f32>(ds6_1), q1, fma(vec4<f32>(ds6_2), q2, fma(vec4<f32>(ds6_3), q3, fma(vec4<f32>(ds6_4), q4, fma(vec4<f32>(ds6_5), q5, fma(vec4<f32>(ds6_6), q6, fma(vec4<f32>(ds6_7), q7, dk6[t]))))))));
            dk7[t] = fma(vec4<f32>(ds7_0), q0, fma(vec4<f32>(ds7_1), q1, fma(vec4<f32>(ds7_2), q2, fma(vec4<f32>(ds7_3), q3, fma(vec4<f32>(ds7_4), q4, fma(vec4<f32>(ds7_5), q5, fma(vec4<f32>(ds7_6), q6, fma(vec4<f32>(ds7_7), q7, dk7[t]))))))));
            dk8[t] = fma(vec4<f32>(ds8_0), q0, fma(vec4<f32>(ds8_1), q1, fma(vec4<f32>(ds8_2), q2, fma(vec4<f32>(ds8_3), q3, fma(vec4<f32>(ds8_4), q4, fma(vec4<f32>(ds8_5), q5, fma(vec4<f32>(ds8_6), q6, fma(vec4<f32>(ds8_7), q7, dk8[t]))))))));
            dk9[t] = fma(vec4<f32>(ds9_0), q0, fma(vec4<f32>(ds9_1), q1, fma(vec4<f32>(ds9_2), q2, fma(vec4<f32>(ds9_3), q3, fma(vec4<f32>(ds9_4), q4, fma(vec4<f32>(ds9_5), q5, fma(vec4<f32>(ds9_6), q6, fma(vec4<f32>(ds9_7), q7, dk9[t]))))))));
            dk10[t] = fma(vec4<f32>(ds10_0), q0, fma(vec4<f32>(ds10_1), q1, fma(vec4<f32>(ds10_2), q2, fma(vec4<f32>(ds10_3), q3, fma(vec4<f32>(ds10_4), q4, fma(vec4<f32>(ds10_5), q5, fma(vec4<f32>(ds10_6), q6, fma(vec4<f32>(ds10_7), q7, dk10[t]))))))));
            dk11[t] = fma(vec4<f32>(ds11_0), q0, fma(vec4<f32>(ds11_1), q1, fma(vec4<f32>(ds11_2), q2, fma(vec4<f32>(ds11_3), q3, fma(vec4<f32>(ds11_4), q4, fma(vec4<f32>(ds11_5), q5, fma(vec4<f32>(ds11_6), q6, fma(vec4<f32>(ds11_7), q7, dk11[t]))))))));
            dk12[t] = fma(vec4<f32>(ds12_0), q0, fma(vec4<f32>(ds12_1), q1, fma(vec4<f32>(ds12_2), q2, fma(vec4<f32>(ds12_3), q3, fma(vec4<f32>(ds12_4), q4, fma(vec4<f32>(ds12_5), q5, fma(vec4<f32>(ds12_6), q6, fma(vec4<f32>(ds12_7), q7, dk12[t]))))))));
            dk13[t] = fma(vec4<f32>(ds13_0), q0, fma(vec4<f32>(ds13_1), q1, fma(vec4<f32>(ds13_2), q2, fma(vec4<f32>(ds13_3), q3, fma(vec4<f32>(ds13_4), q4, fma(vec4<f32>(ds13_5), q5, fma(vec4<f32>(ds13_6), q6, fma(vec4<f32>(ds13_7), q7, dk13[t]))))))));
            dk14[t] = fma(vec4<f32>(ds14_0), q0, fma(vec4<f32>(ds14_1), q1, fma(vec4<f32>(ds14_2), q2, fma(vec4<f32>(ds14_3), q3, fma(vec4<f32>(ds14_4), q4, fma(vec4<f32>(ds14_5), q5, fma(vec4<f32>(ds14_6), q6, fma(vec4<f32>(ds14_7), q7, dk14[t]))))))));
            dk15[t] = fma(vec4<f32>(ds15_0), q0, fma(vec4<f32>(ds15_1), q1, fma(vec4<f32>(ds15_2), q2, fma(vec4<f32>(ds15_3), q3, fma(vec4<f32>(ds15_4), q4, fma(vec4<f32>(ds15_5), q5, fma(vec4<f32>(ds15_6), q6, fma(vec4<f32>(ds15_7), q7, dk15[t]))))))));
        }
    }
    // dk = dS^T (scale q): the q rows above are unscaled.
    let krow = (z * p.nk + j0) * D4;
    let vrow = ((p.b + z) * p.nk + j0) * D4;
    for (var t = 0u; t < OWN; t++) {
        let e = sid + 8u * t;
        if (e < D4 && cl < p.b * blocks) {
            if (j0 + 0u < p.nk) { out[krow + 0u * D4 + e] = dk0[t] * p.scale; out[vrow + 0u * D4 + e] = dv0[t]; }
            if (j0 + 1u < p.nk) { out[krow + 1u * D4 + e] = dk1[t] * p.scale; out[vrow + 1u * D4 + e] = dv1[t]; }
            if (j0 + 2u < p.nk) { out[krow + 2u * D4 + e] = dk2[t] * p.scale; out[vrow + 2u * D4 + e] = dv2[t]; }
            if (j0 + 3u < p.nk) { out[krow + 3u * D4 + e] = dk3[t] * p.scale; out[vrow + 3u * D4 + e] = dv3[t]; }
            if (j0 + 4u < p.nk) { out[krow + 4u * D4 + e] = dk4[t] * p.scale; out[vrow + 4u * D4 + e] = dv4[t]; }
            if (j0 + 5u < p.nk) { out[krow + 5u * D4 + e] = dk5[t] * p.scale; out[vrow + 5u * D4 + e] = dv5[t]; }
            if (j0 + 6u < p.nk) { out[krow + 6u * D4 + e] = dk6[t] * p.scale; out[vrow + 6u * D4 + e] = dv6[t]; }
            if (j0 + 7u < p.nk) { out[krow + 7u * D4 + e] = dk7[t] * p.scale; out[vrow + 7u * D4 + e] = dv7[t]; }
            if (j0 + 8u < p.nk) { out[krow + 8u * D4 + e] = dk8[t] * p.scale; out[vrow + 8u * D4 + e] = dv8[t]; }
            if (j0 + 9u < p.nk) { out[krow + 9u * D4 + e] = dk9[t] * p.scale; out[vrow + 9u * D4 + e] = dv9[t]; }
            if (j0 + 10u < p.nk) { out[krow + 10u * D4 + e] = dk10[t] * p.scale; out[vrow + 10u * D4 + e] = dv10[t]; }
            if (j0 + 11u < p.nk) { out[krow + 11u * D4 + e] = dk11[t] * p.scale; out[vrow + 11u * D4 + e] = dv11[t]; }
            if (j0 + 12u < p.nk) { out[krow + 12u * D4 + e] = dk12[t] * p.scale; out[vrow + 12u * D4 + e] = dv12[t]; }
            if (j0 + 13u < p.nk) { out[krow + 13u * D4 + e] = dk13[t] * p.scale; out[vrow + 13u * D4 + e] = dv13[t]; }
            if (j0 + 14u < p.nk) { out[krow + 14u * D4 + e] = dk14[t] * p.scale; out[vrow + 14u * D4 + e] = dv14[t]; }
            if (j0 + 15u < p.nk) { out[krow + 15u * D4 + e] = dk15[t] * p.scale; out[vrow + 15u * D4 + e] = dv15[t]; }
        }
    }
}
#endif

// Fused scaled dot-product attention, one thread per query row, online softmax: the
// (Nq x Nk) score matrix is never stored. q (B, Nq, d), k and v (B, Nk, d); D4 = d / 4. Each
// operand is a strided view with contiguous rows: batch z = (zb, zh) with zb = z / heads, zh =
// z % heads (heads of a fused qkv projection read in place); the output is written with its own
// strides ([B, Nq, d], or [b, Nq, heads, d] for the output projection).
// o = softmax(scale q k^T) v; with SG (subgroups of 8 to 64 lanes) each cluster of 8 lanes shares
// its K and V loads among 16 queries through subgroup shuffles (see below). These are the kernel
// shapes of CPU adapters, where a lane's arrays live in memory anyway; GPUs take
// attention_tiles.wgsl, whose registers stay bounded. The backward pass: attention_bwd.wgsl
// (FlashAttention-2), or products on the matmul kernels (tensor::attention::backward). With LSE
// (SG only) the kernel also writes each query's log-sum-exp m + log(l) after the output, for the
// backward pass.
#include "common/index.wgsl"

#include "common/attention_fwd_io.wgsl"

fn dot_row(x: array<vec4<f32>, D4>, base: u32) -> f32 {
    var s = vec4<f32>(0.0);
    for (var e = 0u; e < D4; e++) { s += x[e] * kl(base + e); }
    return s.x + s.y + s.z + s.w;
}

#ifdef SG
const OWN: u32 = (D4 + 7u) / 8u;

// SG: subgroups of 8 to 64 lanes, seen as clusters of 8 lanes: a lane is lane c = `sid` of the
// cluster that starts at subgroup lane `cb`. A 64-invocation workgroup holds 8 clusters, each for
// QN = 16 queries (each K and V load serves all 16); cluster k is invocations 8k .. 8k + 7 (subgroups
// take consecutive invocations, as the convolutions' SGW also assumes). Scores: lane c takes key
// j0 + c of each block of 8 keys and dots it with all QN query rows (held pre-shuffled in qb*): the
// key's D4 vec4s are loaded first, then each query's dot is one chain of FMAs (on lavapipe
// interleaved accumulators spill, a load and a store per FMA). Values: lane c owns the output
// vec4s c, c + 8, .. (OWN = ceil(D4 / 8) of them) and reads the 8 probabilities of each key by
// shuffles within its cluster. A lane loads D4 + 8 * OWN vec4 per block of 8 keys instead of
// QN * 2 * D4; the row sums l* stay per lane until the end. Reductions over a cluster are three
// xor-shuffles (lanes 1, 2, 4 apart), which stay inside it; no lane returns early, so every
// shuffle sees its whole cluster. Queries 8 - 15 of a cluster are the second half of each
// block below (qrow1, qb8 - qb15, acc8 - acc15).
#include "common/cluster.wgsl"

#define QN 16u
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32, @builtin(subgroup_invocation_id) lane: u32) {
    let p = params;
    let blocks = (p.nq + QN - 1u) / QN;
    let g = linear_group(wg, nwg) * 8u + lid / 8u;
    let sid = lane % 8u;
    let cb = lane - sid;
    let z = min(g / blocks, p.b - 1u);
    let i0 = (g % blocks) * QN;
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
    let qrow0 = q_base(p, z) + min(i0 + 0u + sid, p.nq - 1u) * p.q_rs;
    for (var e = 0u; e < D4; e++) { qr[e] = ql(qrow0 + e) * p.scale; }
    for (var e = 0u; e < D4; e++) {
        qb0[e] = subgroupShuffle(qr[e], cb + 0u); qb1[e] = subgroupShuffle(qr[e], cb + 1u); qb2[e] = subgroupShuffle(qr[e], cb + 2u); qb3[e] = subgroupShuffle(qr[e], cb + 3u); qb4[e] = subgroupShuffle(qr[e], cb + 4u); qb5[e] = subgroupShuffle(qr[e], cb + 5u); qb6[e] = subgroupShuffle(qr[e], cb + 6u); qb7[e] = subgroupShuffle(qr[e], cb + 7u);
    }
    let qrow1 = q_base(p, z) + min(i0 + 8u + sid, p.nq - 1u) * p.q_rs;
    for (var e = 0u; e < D4; e++) { qr[e] = ql(qrow1 + e) * p.scale; }
    for (var e = 0u; e < D4; e++) {
        qb8[e] = subgroupShuffle(qr[e], cb + 0u); qb9[e] = subgroupShuffle(qr[e], cb + 1u); qb10[e] = subgroupShuffle(qr[e], cb + 2u); qb11[e] = subgroupShuffle(qr[e], cb + 3u); qb12[e] = subgroupShuffle(qr[e], cb + 4u); qb13[e] = subgroupShuffle(qr[e], cb + 5u); qb14[e] = subgroupShuffle(qr[e], cb + 6u); qb15[e] = subgroupShuffle(qr[e], cb + 7u);
    }
    var acc0: array<vec4<f32>, OWN>; var m0 = NEG; var l0 = 0.0;
    var acc1: array<vec4<f32>, OWN>; var m1 = NEG; var l1 = 0.0;
    var acc2: array<vec4<f32>, OWN>; var m2 = NEG; var l2 = 0.0;
    var acc3: array<vec4<f32>, OWN>; var m3 = NEG; var l3 = 0.0;
    var acc4: array<vec4<f32>, OWN>; var m4 = NEG; var l4 = 0.0;
    var acc5: array<vec4<f32>, OWN>; var m5 = NEG; var l5 = 0.0;
    var acc6: array<vec4<f32>, OWN>; var m6 = NEG; var l6 = 0.0;
    var acc7: array<vec4<f32>, OWN>; var m7 = NEG; var l7 = 0.0;
    var acc8: array<vec4<f32>, OWN>; var m8 = NEG; var l8 = 0.0;
    var acc9: array<vec4<f32>, OWN>; var m9 = NEG; var l9 = 0.0;
    var acc10: array<vec4<f32>, OWN>; var m10 = NEG; var l10 = 0.0;
    var acc11: array<vec4<f32>, OWN>; var m11 = NEG; var l11 = 0.0;
    var acc12: array<vec4<f32>, OWN>; var m12 = NEG; var l12 = 0.0;
    var acc13: array<vec4<f32>, OWN>; var m13 = NEG; var l13 = 0.0;
    var acc14: array<vec4<f32>, OWN>; var m14 = NEG; var l14 = 0.0;
    var acc15: array<vec4<f32>, OWN>; var m15 = NEG; var l15 = 0.0;
    let kb = k_base(p, z);
    let vb = v_base(p, z);
    var kr: array<vec4<f32>, D4>;
    for (var j0 = 0u; j0 < p.nk; j0 += 8u) {
        let krow = kb + min(j0 + sid, p.nk - 1u) * p.k_rs;
        for (var e = 0u; e < D4; e++) { kr[e] = kl(krow + e); }
        let valid = j0 + sid < p.nk;
        var s0 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s0 = fma(qb0[e], kr[e], s0); }
        let mn0 = max(m0, cmax(select(NEG, s0.x + s0.y + s0.z + s0.w, valid)));
        let p0 = select(0.0, exp(s0.x + s0.y + s0.z + s0.w - mn0), valid); let c0 = exp(m0 - mn0); l0 = l0 * c0 + p0; m0 = mn0;
        var s1 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s1 = fma(qb1[e], kr[e], s1); }
        let mn1 = max(m1, cmax(select(NEG, s1.x + s1.y + s1.z + s1.w, valid)));
        let p1 = select(0.0, exp(s1.x + s1.y + s1.z + s1.w - mn1), valid); let c1 = exp(m1 - mn1); l1 = l1 * c1 + p1; m1 = mn1;
        var s2 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s2 = fma(qb2[e], kr[e], s2); }
        let mn2 = max(m2, cmax(select(NEG, s2.x + s2.y + s2.z + s2.w, valid)));
        let p2 = select(0.0, exp(s2.x + s2.y + s2.z + s2.w - mn2), valid); let c2 = exp(m2 - mn2); l2 = l2 * c2 + p2; m2 = mn2;
        var s3 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s3 = fma(qb3[e], kr[e], s3); }
        let mn3 = max(m3, cmax(select(NEG, s3.x + s3.y + s3.z + s3.w, valid)));
        let p3 = select(0.0, exp(s3.x + s3.y + s3.z + s3.w - mn3), valid); let c3 = exp(m3 - mn3); l3 = l3 * c3 + p3; m3 = mn3;
        var s4 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s4 = fma(qb4[e], kr[e], s4); }
        let mn4 = max(m4, cmax(select(NEG, s4.x + s4.y + s4.z + s4.w, valid)));
        let p4 = select(0.0, exp(s4.x + s4.y + s4.z + s4.w - mn4), valid); let c4 = exp(m4 - mn4); l4 = l4 * c4 + p4; m4 = mn4;
        var s5 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s5 = fma(qb5[e], kr[e], s5); }
        let mn5 = max(m5, cmax(select(NEG, s5.x + s5.y + s5.z + s5.w, valid)));
        let p5 = select(0.0, exp(s5.x + s5.y + s5.z + s5.w - mn5), valid); let c5 = exp(m5 - mn5); l5 = l5 * c5 + p5; m5 = mn5;
        var s6 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s6 = fma(qb6[e], kr[e], s6); }
        let mn6 = max(m6, cmax(select(NEG, s6.x + s6.y + s6.z + s6.w, valid)));
        let p6 = select(0.0, exp(s6.x + s6.y + s6.z + s6.w - mn6), valid); let c6 = exp(m6 - mn6); l6 = l6 * c6 + p6; m6 = mn6;
        var s7 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s7 = fma(qb7[e], kr[e], s7); }
        let mn7 = max(m7, cmax(select(NEG, s7.x + s7.y + s7.z + s7.w, valid)));
        let p7 = select(0.0, exp(s7.x + s7.y + s7.z + s7.w - mn7), valid); let c7 = exp(m7 - mn7); l7 = l7 * c7 + p7; m7 = mn7;
        var s8 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s8 = fma(qb8[e], kr[e], s8); }
        let mn8 = max(m8, cmax(select(NEG, s8.x + s8.y + s8.z + s8.w, valid)));
        let p8 = select(0.0, exp(s8.x + s8.y + s8.z + s8.w - mn8), valid); let c8 = exp(m8 - mn8); l8 = l8 * c8 + p8; m8 = mn8;
        var s9 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s9 = fma(qb9[e], kr[e], s9); }
        let mn9 = max(m9, cmax(select(NEG, s9.x + s9.y + s9.z + s9.w, valid)));
        let p9 = select(0.0, exp(s9.x + s9.y + s9.z + s9.w - mn9), valid); let c9 = exp(m9 - mn9); l9 = l9 * c9 + p9; m9 = mn9;
        var s10 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s10 = fma(qb10[e], kr[e], s10); }
        let mn10 = max(m10, cmax(select(NEG, s10.x + s10.y + s10.z + s10.w, valid)));
        let p10 = select(0.0, exp(s10.x + s10.y + s10.z + s10.w - mn10), valid); let c10 = exp(m10 - mn10); l10 = l10 * c10 + p10; m10 = mn10;
        var s11 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s11 = fma(qb11[e], kr[e], s11); }
        let mn11 = max(m11, cmax(select(NEG, s11.x + s11.y + s11.z + s11.w, valid)));
        let p11 = select(0.0, exp(s11.x + s11.y + s11.z + s11.w - mn11), valid); let c11 = exp(m11 - mn11); l11 = l11 * c11 + p11; m11 = mn11;
        var s12 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s12 = fma(qb12[e], kr[e], s12); }
        let mn12 = max(m12, cmax(select(NEG, s12.x + s12.y + s12.z + s12.w, valid)));
        let p12 = select(0.0, exp(s12.x + s12.y + s12.z + s12.w - mn12), valid); let c12 = exp(m12 - mn12); l12 = l12 * c12 + p12; m12 = mn12;
        var s13 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s13 = fma(qb13[e], kr[e], s13); }
        let mn13 = max(m13, cmax(select(NEG, s13.x + s13.y + s13.z + s13.w, valid)));
        let p13 = select(0.0, exp(s13.x + s13.y + s13.z + s13.w - mn13), valid); let c13 = exp(m13 - mn13); l13 = l13 * c13 + p13; m13 = mn13;
        var s14 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s14 = fma(qb14[e], kr[e], s14); }
        let mn14 = max(m14, cmax(select(NEG, s14.x + s14.y + s14.z + s14.w, valid)));
        let p14 = select(0.0, exp(s14.x + s14.y + s14.z + s14.w - mn14), valid); let c14 = exp(m14 - mn14); l14 = l14 * c14 + p14; m14 = mn14;
        var s15 = vec4<f32>(0.0); for (var e = 0u; e < D4; e++) { s15 = fma(qb15[e], kr[e], s15); }
        let mn15 = max(m15, cmax(select(NEG, s15.x + s15.y + s15.z + s15.w, valid)));
        let p15 = select(0.0, exp(s15.x + s15.y + s15.z + s15.w - mn15), valid); let c15 = exp(m15 - mn15); l15 = l15 * c15 + p15; m15 = mn15;
        for (var t = 0u; t < OWN; t++) {
            acc0[t] *= c0; acc1[t] *= c1; acc2[t] *= c2; acc3[t] *= c3; acc4[t] *= c4; acc5[t] *= c5; acc6[t] *= c6; acc7[t] *= c7;
            acc8[t] *= c8; acc9[t] *= c9; acc10[t] *= c10; acc11[t] *= c11; acc12[t] *= c12; acc13[t] *= c13; acc14[t] *= c14; acc15[t] *= c15;
        }
        let p0_0 = subgroupShuffle(p0, cb + 0u); let p1_0 = subgroupShuffle(p1, cb + 0u); let p2_0 = subgroupShuffle(p2, cb + 0u); let p3_0 = subgroupShuffle(p3, cb + 0u); let p4_0 = subgroupShuffle(p4, cb + 0u); let p5_0 = subgroupShuffle(p5, cb + 0u); let p6_0 = subgroupShuffle(p6, cb + 0u); let p7_0 = subgroupShuffle(p7, cb + 0u);
        let p0_1 = subgroupShuffle(p0, cb + 1u); let p1_1 = subgroupShuffle(p1, cb + 1u); let p2_1 = subgroupShuffle(p2, cb + 1u); let p3_1 = subgroupShuffle(p3, cb + 1u); let p4_1 = subgroupShuffle(p4, cb + 1u); let p5_1 = subgroupShuffle(p5, cb + 1u); let p6_1 = subgroupShuffle(p6, cb + 1u); let p7_1 = subgroupShuffle(p7, cb + 1u);
        let p0_2 = subgroupShuffle(p0, cb + 2u); let p1_2 = subgroupShuffle(p1, cb + 2u); let p2_2 = subgroupShuffle(p2, cb + 2u); let p3_2 = subgroupShuffle(p3, cb + 2u); let p4_2 = subgroupShuffle(p4, cb + 2u); let p5_2 = subgroupShuffle(p5, cb + 2u); let p6_2 = subgroupShuffle(p6, cb + 2u); let p7_2 = subgroupShuffle(p7, cb + 2u);
        let p0_3 = subgroupShuffle(p0, cb + 3u); let p1_3 = subgroupShuffle(p1, cb + 3u); let p2_3 = subgroupShuffle(p2, cb + 3u); let p3_3 = subgroupShuffle(p3, cb + 3u); let p4_3 = subgroupShuffle(p4, cb + 3u); let p5_3 = subgroupShuffle(p5, cb + 3u); let p6_3 = subgroupShuffle(p6, cb + 3u); let p7_3 = subgroupShuffle(p7, cb + 3u);
        let p0_4 = subgroupShuffle(p0, cb + 4u); let p1_4 = subgroupShuffle(p1, cb + 4u); let p2_4 = subgroupShuffle(p2, cb + 4u); let p3_4 = subgroupShuffle(p3, cb + 4u); let p4_4 = subgroupShuffle(p4, cb + 4u); let p5_4 = subgroupShuffle(p5, cb + 4u); let p6_4 = subgroupShuffle(p6, cb + 4u); let p7_4 = subgroupShuffle(p7, cb + 4u);
        let p0_5 = subgroupShuffle(p0, cb + 5u); let p1_5 = subgroupShuffle(p1, cb + 5u); let p2_5 = subgroupShuffle(p2, cb + 5u); let p3_5 = subgroupShuffle(p3, cb + 5u); let p4_5 = subgroupShuffle(p4, cb + 5u); let p5_5 = subgroupShuffle(p5, cb + 5u); let p6_5 = subgroupShuffle(p6, cb + 5u); let p7_5 = subgroupShuffle(p7, cb + 5u);
        let p0_6 = subgroupShuffle(p0, cb + 6u); let p1_6 = subgroupShuffle(p1, cb + 6u); let p2_6 = subgroupShuffle(p2, cb + 6u); let p3_6 = subgroupShuffle(p3, cb + 6u); let p4_6 = subgroupShuffle(p4, cb + 6u); let p5_6 = subgroupShuffle(p5, cb + 6u); let p6_6 = subgroupShuffle(p6, cb + 6u); let p7_6 = subgroupShuffle(p7, cb + 6u);
        let p0_7 = subgroupShuffle(p0, cb + 7u); let p1_7 = subgroupShuffle(p1, cb + 7u); let p2_7 = subgroupShuffle(p2, cb + 7u); let p3_7 = subgroupShuffle(p3, cb + 7u); let p4_7 = subgroupShuffle(p4, cb + 7u); let p5_7 = subgroupShuffle(p5, cb + 7u); let p6_7 = subgroupShuffle(p6, cb + 7u); let p7_7 = subgroupShuffle(p7, cb + 7u);
        let p8_0 = subgroupShuffle(p8, cb + 0u); let p9_0 = subgroupShuffle(p9, cb + 0u); let p10_0 = subgroupShuffle(p10, cb + 0u); let p11_0 = subgroupShuffle(p11, cb + 0u); let p12_0 = subgroupShuffle(p12, cb + 0u); let p13_0 = subgroupShuffle(p13, cb + 0u); let p14_0 = subgroupShuffle(p14, cb + 0u); let p15_0 = subgroupShuffle(p15, cb + 0u);
        let p8_1 = subgroupShuffle(p8, cb + 1u); let p9_1 = subgroupShuffle(p9, cb + 1u); let p10_1 = subgroupShuffle(p10, cb + 1u); let p11_1 = subgroupShuffle(p11, cb + 1u); let p12_1 = subgroupShuffle(p12, cb + 1u); let p13_1 = subgroupShuffle(p13, cb + 1u); let p14_1 = subgroupShuffle(p14, cb + 1u); let p15_1 = subgroupShuffle(p15, cb + 1u);
        let p8_2 = subgroupShuffle(p8, cb + 2u); let p9_2 = subgroupShuffle(p9, cb + 2u); let p10_2 = subgroupShuffle(p10, cb + 2u); let p11_2 = subgroupShuffle(p11, cb + 2u); let p12_2 = subgroupShuffle(p12, cb + 2u); let p13_2 = subgroupShuffle(p13, cb + 2u); let p14_2 = subgroupShuffle(p14, cb + 2u); let p15_2 = subgroupShuffle(p15, cb + 2u);
        let p8_3 = subgroupShuffle(p8, cb + 3u); let p9_3 = subgroupShuffle(p9, cb + 3u); let p10_3 = subgroupShuffle(p10, cb + 3u); let p11_3 = subgroupShuffle(p11, cb + 3u); let p12_3 = subgroupShuffle(p12, cb + 3u); let p13_3 = subgroupShuffle(p13, cb + 3u); let p14_3 = subgroupShuffle(p14, cb + 3u); let p15_3 = subgroupShuffle(p15, cb + 3u);
        let p8_4 = subgroupShuffle(p8, cb + 4u); let p9_4 = subgroupShuffle(p9, cb + 4u); let p10_4 = subgroupShuffle(p10, cb + 4u); let p11_4 = subgroupShuffle(p11, cb + 4u); let p12_4 = subgroupShuffle(p12, cb + 4u); let p13_4 = subgroupShuffle(p13, cb + 4u); let p14_4 = subgroupShuffle(p14, cb + 4u); let p15_4 = subgroupShuffle(p15, cb + 4u);
        let p8_5 = subgroupShuffle(p8, cb + 5u); let p9_5 = subgroupShuffle(p9, cb + 5u); let p10_5 = subgroupShuffle(p10, cb + 5u); let p11_5 = subgroupShuffle(p11, cb + 5u); let p12_5 = subgroupShuffle(p12, cb + 5u); let p13_5 = subgroupShuffle(p13, cb + 5u); let p14_5 = subgroupShuffle(p14, cb + 5u); let p15_5 = subgroupShuffle(p15, cb + 5u);
        let p8_6 = subgroupShuffle(p8, cb + 6u); let p9_6 = subgroupShuffle(p9, cb + 6u); let p10_6 = subgroupShuffle(p10, cb + 6u); let p11_6 = subgroupShuffle(p11, cb + 6u); let p12_6 = subgroupShuffle(p12, cb + 6u); let p13_6 = subgroupShuffle(p13, cb + 6u); let p14_6 = subgroupShuffle(p14, cb + 6u); let p15_6 = subgroupShuffle(p15, cb + 6u);
        let p8_7 = subgroupShuffle(p8, cb + 7u); let p9_7 = subgroupShuffle(p9, cb + 7u); let p10_7 = subgroupShuffle(p10, cb + 7u); let p11_7 = subgroupShuffle(p11, cb + 7u); let p12_7 = subgroupShuffle(p12, cb + 7u); let p13_7 = subgroupShuffle(p13, cb + 7u); let p14_7 = subgroupShuffle(p14, cb + 7u); let p15_7 = subgroupShuffle(p15, cb + 7u);
        for (var t = 0u; t < OWN; t++) {
            let ev = min(sid + 8u * t, D4 - 1u);
            let v0 = vl(vb + min(j0 + 0u, p.nk - 1u) * p.v_rs + ev);
            let v1 = vl(vb + min(j0 + 1u, p.nk - 1u) * p.v_rs + ev);
            let v2 = vl(vb + min(j0 + 2u, p.nk - 1u) * p.v_rs + ev);
            let v3 = vl(vb + min(j0 + 3u, p.nk - 1u) * p.v_rs + ev);
            let v4 = vl(vb + min(j0 + 4u, p.nk - 1u) * p.v_rs + ev);
            let v5 = vl(vb + min(j0 + 5u, p.nk - 1u) * p.v_rs + ev);
            let v6 = vl(vb + min(j0 + 6u, p.nk - 1u) * p.v_rs + ev);
            let v7 = vl(vb + min(j0 + 7u, p.nk - 1u) * p.v_rs + ev);
            acc0[t] = fma(vec4<f32>(p0_0), v0, fma(vec4<f32>(p0_1), v1, fma(vec4<f32>(p0_2), v2, fma(vec4<f32>(p0_3), v3, fma(vec4<f32>(p0_4), v4, fma(vec4<f32>(p0_5), v5, fma(vec4<f32>(p0_6), v6, fma(vec4<f32>(p0_7), v7, acc0[t]))))))));
            acc1[t] = fma(vec4<f32>(p1_0), v0, fma(vec4<f32>(p1_1), v1, fma(vec4<f32>(p1_2), v2, fma(vec4<f32>(p1_3), v3, fma(vec4<f32>(p1_4), v4, fma(vec4<f32>(p1_5), v5, fma(vec4<f32>(p1_6), v6, fma(vec4<f32>(p1_7), v7, acc1[t]))))))));
            acc2[t] = fma(vec4<f32>(p2_0), v0, fma(vec4<f32>(p2_1), v1, fma(vec4<f32>(p2_2), v2, fma(vec4<f32>(p2_3), v3, fma(vec4<f32>(p2_4), v4, fma(vec4<f32>(p2_5), v5, fma(vec4<f32>(p2_6), v6, fma(vec4<f32>(p2_7), v7, acc2[t]))))))));
            acc3[t] = fma(vec4<f32>(p3_0), v0, fma(vec4<f32>(p3_1), v1, fma(vec4<f32>(p3_2), v2, fma(vec4<f32>(p3_3), v3, fma(vec4<f32>(p3_4), v4, fma(vec4<f32>(p3_5), v5, fma(vec4<f32>(p3_6), v6, fma(vec4<f32>(p3_7), v7, acc3[t]))))))));
            acc4[t] = fma(vec4<f32>(p4_0), v0, fma(vec4<f32>(p4_1), v1, fma(vec4<f32>(p4_2), v2, fma(vec4<f32>(p4_3), v3, fma(vec4<f32>(p4_4), v4, fma(vec4<f32>(p4_5), v5, fma(vec4<f32>(p4_6), v6, fma(vec4<f32>(p4_7), v7, acc4[t]))))))));
            acc5[t] = fma(vec4<f32>(p5_0), v0, fma(vec4<f32>(p5_1), v1, fma(vec4<f32>(p5_2), v2, fma(vec4<f32>(p5_3), v3, fma(vec4<f32>(p5_4), v4, fma(vec4<f32>(p5_5), v5, fma(vec4<f32>(p5_6), v6, fma(vec4<f32>(p5_7), v7, acc5[t]))))))));
            acc6[t] = fma(vec4<f32>(p6_0), v0, fma(vec4<f32>(p6_1), v1, fma(vec4<f32>(p6_2), v2, fma(vec4<f32>(p6_3), v3, fma(vec4<f32>(p6_4), v4, fma(vec4<f32>(p6_5), v5, fma(vec4<f32>(p6_6), v6, fma(vec4<f32>(p6_7), v7, acc6[t]))))))));
            acc7[t] = fma(vec4<f32>(p7_0), v0, fma(vec4<f32>(p7_1), v1, fma(vec4<f32>(p7_2), v2, fma(vec4<f32>(p7_3), v3, fma(vec4<f32>(p7_4), v4, fma(vec4<f32>(p7_5), v5, fma(vec4<f32>(p7_6), v6, fma(vec4<f32>(p7_7), v7, acc7[t]))))))));
            acc8[t] = fma(vec4<f32>(p8_0), v0, fma(vec4<f32>(p8_1), v1, fma(vec4<f32>(p8_2), v2, fma(vec4<f32>(p8_3), v3, fma(vec4<f32>(p8_4), v4, fma(vec4<f32>(p8_5), v5, fma(vec4<f32>(p8_6), v6, fma(vec4<f32>(p8_7), v7, acc8[t]))))))));
            acc9[t] = fma(vec4<f32>(p9_0), v0, fma(vec4<f32>(p9_1), v1, fma(vec4<f32>(p9_2), v2, fma(vec4<f32>(p9_3), v3, fma(vec4<f32>(p9_4), v4, fma(vec4<f32>(p9_5), v5, fma(vec4<f32>(p9_6), v6, fma(vec4<f32>(p9_7), v7, acc9[t]))))))));
            acc10[t] = fma(vec4<f32>(p10_0), v0, fma(vec4<f32>(p10_1), v1, fma(vec4<f32>(p10_2), v2, fma(vec4<f32>(p10_3), v3, fma(vec4<f32>(p10_4), v4, fma(vec4<f32>(p10_5), v5, fma(vec4<f32>(p10_6), v6, fma(vec4<f32>(p10_7), v7, acc10[t]))))))));
            acc11[t] = fma(vec4<f32>(p11_0), v0, fma(vec4<f32>(p11_1), v1, fma(vec4<f32>(p11_2), v2, fma(vec4<f32>(p11_3), v3, fma(vec4<f32>(p11_4), v4, fma(vec4<f32>(p11_5), v5, fma(vec4<f32>(p11_6), v6, fma(vec4<f32>(p11_7), v7, acc11[t]))))))));
            acc12[t] = fma(vec4<f32>(p12_0), v0, fma(vec4<f32>(p12_1), v1, fma(vec4<f32>(p12_2), v2, fma(vec4<f32>(p12_3), v3, fma(vec4<f32>(p12_4), v4, fma(vec4<f32>(p12_5), v5, fma(vec4<f32>(p12_6), v6, fma(vec4<f32>(p12_7), v7, acc12[t]))))))));
            acc13[t] = fma(vec4<f32>(p13_0), v0, fma(vec4<f32>(p13_1), v1, fma(vec4<f32>(p13_2), v2, fma(vec4<f32>(p13_3), v3, fma(vec4<f32>(p13_4), v4, fma(vec4<f32>(p13_5), v5, fma(vec4<f32>(p13_6), v6, fma(vec4<f32>(p13_7), v7, acc13[t]))))))));
            acc14[t] = fma(vec4<f32>(p14_0), v0, fma(vec4<f32>(p14_1), v1, fma(vec4<f32>(p14_2), v2, fma(vec4<f32>(p14_3), v3, fma(vec4<f32>(p14_4), v4, fma(vec4<f32>(p14_5), v5, fma(vec4<f32>(p14_6), v6, fma(vec4<f32>(p14_7), v7, acc14[t]))))))));
            acc15[t] = fma(vec4<f32>(p15_0), v0, fma(vec4<f32>(p15_1), v1, fma(vec4<f32>(p15_2), v2, fma(vec4<f32>(p15_3), v3, fma(vec4<f32>(p15_4), v4, fma(vec4<f32>(p15_5), v5, fma(vec4<f32>(p15_6), v6, fma(vec4<f32>(p15_7), v7, acc15[t]))))))));
        }
    }
    let inv0 = 1.0 / csum(l0);
    let inv1 = 1.0 / csum(l1);
    let inv2 = 1.0 / csum(l2);
    let inv3 = 1.0 / csum(l3);
    let inv4 = 1.0 / csum(l4);
    let inv5 = 1.0 / csum(l5);
    let inv6 = 1.0 / csum(l6);
    let inv7 = 1.0 / csum(l7);
    let inv8 = 1.0 / csum(l8);
    let inv9 = 1.0 / csum(l9);
    let inv10 = 1.0 / csum(l10);
    let inv11 = 1.0 / csum(l11);
    let inv12 = 1.0 / csum(l12);
    let inv13 = 1.0 / csum(l13);
    let inv14 = 1.0 / csum(l14);
    let inv15 = 1.0 / csum(l15);
#ifdef LSE
    // Every lane holds the cluster's sums; lane t writes the log-sum-exps of queries 4t .. 4t + 3
    // (the region is padded to whole vec4s per batch entry, so a cluster writes only its own).
    let lse_at = p.lse_off + z * p.lse_rs + i0 / 4u + sid;
    var lse4 = vec4<f32>(m0 - log(inv0), m1 - log(inv1), m2 - log(inv2), m3 - log(inv3));
    if (sid == 1u) { lse4 = vec4<f32>(m4 - log(inv4), m5 - log(inv5), m6 - log(inv6), m7 - log(inv7)); }
    if (sid == 2u) { lse4 = vec4<f32>(m8 - log(inv8), m9 - log(inv9), m10 - log(inv10), m11 - log(inv11)); }
    if (sid == 3u) { lse4 = vec4<f32>(m12 - log(inv12), m13 - log(inv13), m14 - log(inv14), m15 - log(inv15)); }
    if (sid < QN / 4u && g < p.b * blocks) { o[lse_at] = lse4; }
#endif
    let orow = o_base(p, z) + i0 * p.o_rs;
    for (var t = 0u; t < OWN; t++) {
        let e = sid + 8u * t;
        if (e < D4 && g < p.b * blocks) {
            if (i0 + 0u < p.nq) { o[orow + 0u * p.o_rs + e] = acc0[t] * inv0; }
            if (i0 + 1u < p.nq) { o[orow + 1u * p.o_rs + e] = acc1[t] * inv1; }
            if (i0 + 2u < p.nq) { o[orow + 2u * p.o_rs + e] = acc2[t] * inv2; }
            if (i0 + 3u < p.nq) { o[orow + 3u * p.o_rs + e] = acc3[t] * inv3; }
            if (i0 + 4u < p.nq) { o[orow + 4u * p.o_rs + e] = acc4[t] * inv4; }
            if (i0 + 5u < p.nq) { o[orow + 5u * p.o_rs + e] = acc5[t] * inv5; }
            if (i0 + 6u < p.nq) { o[orow + 6u * p.o_rs + e] = acc6[t] * inv6; }
            if (i0 + 7u < p.nq) { o[orow + 7u * p.o_rs + e] = acc7[t] * inv7; }
            if (i0 + 8u < p.nq) { o[orow + 8u * p.o_rs + e] = acc8[t] * inv8; }
            if (i0 + 9u < p.nq) { o[orow + 9u * p.o_rs + e] = acc9[t] * inv9; }
            if (i0 + 10u < p.nq) { o[orow + 10u * p.o_rs + e] = acc10[t] * inv10; }
            if (i0 + 11u < p.nq) { o[orow + 11u * p.o_rs + e] = acc11[t] * inv11; }
            if (i0 + 12u < p.nq) { o[orow + 12u * p.o_rs + e] = acc12[t] * inv12; }
            if (i0 + 13u < p.nq) { o[orow + 13u * p.o_rs + e] = acc13[t] * inv13; }
            if (i0 + 14u < p.nq) { o[orow + 14u * p.o_rs + e] = acc14[t] * inv14; }
            if (i0 + 15u < p.nq) { o[orow + 15u * p.o_rs + e] = acc15[t] * inv15; }
        }
    }
}
#else
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let row = linear_id(wg, nwg, lid, 64u);
    if (row >= p.b * p.nq) { return; }
    let z = row / p.nq;
    var qr: array<vec4<f32>, D4>;
    var acc: array<vec4<f32>, D4>;
    let qrow = q_base(p, z) + (row % p.nq) * p.q_rs;
    for (var e = 0u; e < D4; e++) { qr[e] = ql(qrow + e) * p.scale; acc[e] = vec4<f32>(0.0); }
    let kb = k_base(p, z);
    let vb = v_base(p, z);
    var m = NEG;
    var l = 0.0;
    for (var j = 0u; j < p.nk; j += 4u) {
        let j1 = min(j + 1u, p.nk - 1u);
        let j2 = min(j + 2u, p.nk - 1u);
        let j3 = min(j + 3u, p.nk - 1u);
        let s0 = dot_row(qr, kb + j * p.k_rs);
        let s1 = select(NEG, dot_row(qr, kb + j1 * p.k_rs), j + 1u < p.nk);
        let s2 = select(NEG, dot_row(qr, kb + j2 * p.k_rs), j + 2u < p.nk);
        let s3 = select(NEG, dot_row(qr, kb + j3 * p.k_rs), j + 3u < p.nk);
        let mn = max(m, max(max(s0, s1), max(s2, s3)));
        let corr = exp(m - mn);
        let p0 = exp(s0 - mn);
        let p1 = exp(s1 - mn);
        let p2 = exp(s2 - mn);
        let p3 = exp(s3 - mn);
        l = l * corr + p0 + p1 + p2 + p3;
        for (var e = 0u; e < D4; e++) {
            acc[e] = acc[e] * corr + p0 * vl(vb + j * p.v_rs + e) + p1 * vl(vb + j1 * p.v_rs + e)
                + p2 * vl(vb + j2 * p.v_rs + e) + p3 * vl(vb + j3 * p.v_rs + e);
        }
        m = mn;
    }
    let inv = 1.0 / l;
    let orow = o_base(p, z) + (row % p.nq) * p.o_rs;
    for (var e = 0u; e < D4; e++) { o[orow + e] = acc[e] * inv; }
}
#endif

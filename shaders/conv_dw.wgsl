// The weight gradient of a convolution (CONV_DW of ops::conv): img (B, C, H, W), gy (B, O, OH, OW)
// at w_off -> partial weight gradients (S, O, C*KH*KW), split over S chunks of the B*OH*OW
// reduction (summed by the caller); the weight gradient of CONV (img = x) and of CONVT (img = dy,
// gy = x). Geometry as conv.wgsl's: iy = oy * SH - PH + ky, ix = ox * SW - PW + kx.
// A thread sums 8 output channels (OBW: 16, OB32: 32, as CONV) x 8 consecutive columns (c, ky, kx)
// over one split of the (b, oy, ox) reduction, four pixels a step: each accumulator takes the four
// pixels as one chain of fused multiply-adds (on lavapipe the accumulators live in memory, and a
// chain is one load and one store per four FMAs). Per pixel 8 image loads and 8 gradient loads per
// 8 channels; the pixel counters step without divisions, and the pixels past the split's end are
// masked to 0. SGW (subgroups of 8 to 64 lanes): the threads of one (split, channel block) are
// whole subgroups (blocks_x of them, a multiple of the largest subgroup size), so they share the
// pixel loop and the gradient values: lane s loads channels o0 + s % 8, o0 + 8 + s % 8, ..., the
// others broadcast.
#include "common/index.wgsl"

struct Params {
    n: u32,      // threads
    b: u32,
    c: u32,      // img channels
    o: u32,      // gy channels
    h: u32,
    w: u32,
    oh: u32,
    ow: u32,
    kh: u32,
    kw: u32,
    sh: u32,
    sw: u32,
    ph: u32,
    pw: u32,
    x_off: u32,
    w_off: u32,
    blocks_x: u32,  // threads per (split, channel block)
    r_len: u32,     // reduction elements per split
}
@group(0) @binding(0) var<storage, read> params: Params;
#ifdef TEX
// TEX: img and gy were copied into r32float array textures in the flat layout of device::TexLayout
// (element e at (e % 64, (e / 64) % 16384, layer e / 2^20); x_off and w_off are then 0).
@group(0) @binding(1) var tx: texture_2d_array<f32>;
@group(0) @binding(2) var tg: texture_2d_array<f32>;

fn xl(i: i32) -> f32 {
    let e = u32(i);
    return textureLoad(tx, vec2<u32>(e & 63u, (e >> 6u) & 16383u), e >> 20u, 0).x;
}

fn gl(e: u32) -> f32 {
    return textureLoad(tg, vec2<u32>(e & 63u, (e >> 6u) & 16383u), e >> 20u, 0).x;
}
#else
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> gy: array<f32>;

fn xl(i: i32) -> f32 {
    return x[i];
}

fn gl(e: u32) -> f32 {
    return gy[e];
}
#endif
@group(0) @binding(3) var<storage, read_write> y: array<f32>;

// Row o of split `split`'s partial weight gradient, columns n0 .. n0 + 7 (clipped).
fn put_dw(p: Params, lo: vec4<f32>, hi: vec4<f32>, o: u32, split: u32, ncols: u32, n0: u32) {
    if (o >= p.o) { return; }
    let base = (split * p.o + o) * ncols;
    for (var j = 0u; j < 4u; j++) {
        if (n0 + j < ncols) { y[base + n0 + j] = lo[j]; }
        if (n0 + 4u + j < ncols) { y[base + n0 + 4u + j] = hi[j]; }
    }
}

// What a thread reads of one pixel: the image values of its 8 columns (lo, hi) and the offset
// of the pixel in gy's channel plane of image bz (gz); everything 0 where `live` is false.
struct Pixel {
    lo: vec4<f32>,
    hi: vec4<f32>,
    gz: u32,
    live: bool,
}

// The pixel (bz, oy, ox) for the columns' channel planes pa / pb and tap offsets dy* / dx*.
fn pixel(p: Params, bz: u32, oy: u32, ox: u32, pix: u32, pa: vec4<i32>, pb: vec4<i32>, dya: vec4<i32>, dyb: vec4<i32>, dxa: vec4<i32>, dxb: vec4<i32>, live: bool) -> Pixel {
    let hh = i32(p.h);
    let ww = i32(p.w);
    let iya = vec4<i32>(i32(oy * p.sh)) + dya;
    let iyb = vec4<i32>(i32(oy * p.sh)) + dyb;
    let ixa = vec4<i32>(i32(ox * p.sw)) + dxa;
    let ixb = vec4<i32>(i32(ox * p.sw)) + dxb;
    let lv = vec4<bool>(live);
    let oka = (iya >= vec4<i32>(0)) & (iya < vec4<i32>(hh)) & (ixa >= vec4<i32>(0)) & (ixa < vec4<i32>(ww)) & lv;
    let okb = (iyb >= vec4<i32>(0)) & (iyb < vec4<i32>(hh)) & (ixb >= vec4<i32>(0)) & (ixb < vec4<i32>(ww)) & lv;
    let img = i32(min(bz, p.b - 1u) * p.c * p.h * p.w);
    let qa = select(vec4<i32>(0), pa + iya * ww + ixa + vec4<i32>(img), oka);
    let qb = select(vec4<i32>(0), pb + iyb * ww + ixb + vec4<i32>(img), okb);
    let lo = select(vec4<f32>(0.0), vec4<f32>(xl(qa.x), xl(qa.y), xl(qa.z), xl(qa.w)), oka);
    let hi = select(vec4<f32>(0.0), vec4<f32>(xl(qb.x), xl(qb.y), xl(qb.z), xl(qb.w)), okb);
    let gz = select(0u, bz * p.o * p.oh * p.ow + pix, live);
    return Pixel(lo, hi, gz, live);
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32,
#ifdef SGW
        @builtin(subgroup_invocation_id) sid: u32
#endif
        ) {
    let p = params;
    let t = linear_id(wg, nwg, lid, 64u);
    if (t >= p.n) { return; }
    let kk = p.kh * p.kw;
    let ncols = p.c * kk;
    let ncb = (ncols + 7u) / 8u;
#ifdef OB32
    let ob_size = 32u;
#else
#ifdef OBW
    let ob_size = 16u;
#else
    let ob_size = 8u;
#endif
#endif
    let nob = (p.o + ob_size - 1u) / ob_size;
    let per = p.blocks_x;
    let grp = t / per;
    let cb = t % per;
    let live = cb < ncb;
#ifndef SGW
    if (!live) { return; }
#endif
    let ob = grp % nob;
    let split = grp / nob;
    let o0 = ob * ob_size;
    let n0 = min(cb, ncb - 1u) * 8u;
    let chw = i32(p.h * p.w);
    // The 8 columns' channel planes and tap offsets, clamped to the last column (never stored).
    var pa = vec4<i32>(0); var pb = vec4<i32>(0);
    var dya = vec4<i32>(0); var dyb = vec4<i32>(0);
    var dxa = vec4<i32>(0); var dxb = vec4<i32>(0);
    for (var j = 0u; j < 4u; j++) {
        let ca = min(n0 + j, ncols - 1u);
        let cbb = min(n0 + 4u + j, ncols - 1u);
        pa[j] = i32(ca / kk) * chw + i32(p.x_off);
        pb[j] = i32(cbb / kk) * chw + i32(p.x_off);
        dya[j] = i32((ca % kk) / p.kw) - i32(p.ph);
        dyb[j] = i32((cbb % kk) / p.kw) - i32(p.ph);
        dxa[j] = i32(ca % p.kw) - i32(p.pw);
        dxb[j] = i32(cbb % p.kw) - i32(p.pw);
    }
    let plane = p.oh * p.ow;
    let total = p.b * plane;
    let r_start = min(split * p.r_len, total);
    let r_end = min(r_start + p.r_len, total);
    let ow = p.ow;
    let oh = p.oh;
    let olast = p.o - 1u;
    let goff = p.w_off;
#ifdef SGW
    let gl0 = min(o0 + 0u + sid % 8u, olast) * plane + goff;
#else
    let ga0 = vec4<u32>(min(o0 + 0u, olast), min(o0 + 1u, olast), min(o0 + 2u, olast), min(o0 + 3u, olast)) * plane + goff;
    let gb0 = vec4<u32>(min(o0 + 4u, olast), min(o0 + 5u, olast), min(o0 + 6u, olast), min(o0 + 7u, olast)) * plane + goff;
#endif
#ifdef OBW
#ifdef SGW
    let gl1 = min(o0 + 8u + sid % 8u, olast) * plane + goff;
#else
    let ga1 = vec4<u32>(min(o0 + 8u, olast), min(o0 + 9u, olast), min(o0 + 10u, olast), min(o0 + 11u, olast)) * plane + goff;
    let gb1 = vec4<u32>(min(o0 + 12u, olast), min(o0 + 13u, olast), min(o0 + 14u, olast), min(o0 + 15u, olast)) * plane + goff;
#endif
#endif
#ifdef OB32
#ifdef SGW
    let gl2 = min(o0 + 16u + sid % 8u, olast) * plane + goff;
#else
    let ga2 = vec4<u32>(min(o0 + 16u, olast), min(o0 + 17u, olast), min(o0 + 18u, olast), min(o0 + 19u, olast)) * plane + goff;
    let gb2 = vec4<u32>(min(o0 + 20u, olast), min(o0 + 21u, olast), min(o0 + 22u, olast), min(o0 + 23u, olast)) * plane + goff;
#endif
#ifdef SGW
    let gl3 = min(o0 + 24u + sid % 8u, olast) * plane + goff;
#else
    let ga3 = vec4<u32>(min(o0 + 24u, olast), min(o0 + 25u, olast), min(o0 + 26u, olast), min(o0 + 27u, olast)) * plane + goff;
    let gb3 = vec4<u32>(min(o0 + 28u, olast), min(o0 + 29u, olast), min(o0 + 30u, olast), min(o0 + 31u, olast)) * plane + goff;
#endif
#endif
    var bz = r_start / plane;
    var pix = r_start % plane;
    var oy = pix / ow;
    var ox = pix % ow;
    var a0 = vec4<f32>(0.0); var c0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0); var c1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0); var c2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0); var c3 = vec4<f32>(0.0);
    var a4 = vec4<f32>(0.0); var c4 = vec4<f32>(0.0);
    var a5 = vec4<f32>(0.0); var c5 = vec4<f32>(0.0);
    var a6 = vec4<f32>(0.0); var c6 = vec4<f32>(0.0);
    var a7 = vec4<f32>(0.0); var c7 = vec4<f32>(0.0);
#ifdef OBW
    var a8 = vec4<f32>(0.0); var c8 = vec4<f32>(0.0);
    var a9 = vec4<f32>(0.0); var c9 = vec4<f32>(0.0);
    var a10 = vec4<f32>(0.0); var c10 = vec4<f32>(0.0);
    var a11 = vec4<f32>(0.0); var c11 = vec4<f32>(0.0);
    var a12 = vec4<f32>(0.0); var c12 = vec4<f32>(0.0);
    var a13 = vec4<f32>(0.0); var c13 = vec4<f32>(0.0);
    var a14 = vec4<f32>(0.0); var c14 = vec4<f32>(0.0);
    var a15 = vec4<f32>(0.0); var c15 = vec4<f32>(0.0);
#endif
#ifdef OB32
    var a16 = vec4<f32>(0.0); var c16 = vec4<f32>(0.0);
    var a17 = vec4<f32>(0.0); var c17 = vec4<f32>(0.0);
    var a18 = vec4<f32>(0.0); var c18 = vec4<f32>(0.0);
    var a19 = vec4<f32>(0.0); var c19 = vec4<f32>(0.0);
    var a20 = vec4<f32>(0.0); var c20 = vec4<f32>(0.0);
    var a21 = vec4<f32>(0.0); var c21 = vec4<f32>(0.0);
    var a22 = vec4<f32>(0.0); var c22 = vec4<f32>(0.0);
    var a23 = vec4<f32>(0.0); var c23 = vec4<f32>(0.0);
    var a24 = vec4<f32>(0.0); var c24 = vec4<f32>(0.0);
    var a25 = vec4<f32>(0.0); var c25 = vec4<f32>(0.0);
    var a26 = vec4<f32>(0.0); var c26 = vec4<f32>(0.0);
    var a27 = vec4<f32>(0.0); var c27 = vec4<f32>(0.0);
    var a28 = vec4<f32>(0.0); var c28 = vec4<f32>(0.0);
    var a29 = vec4<f32>(0.0); var c29 = vec4<f32>(0.0);
    var a30 = vec4<f32>(0.0); var c30 = vec4<f32>(0.0);
    var a31 = vec4<f32>(0.0); var c31 = vec4<f32>(0.0);
#endif
    for (var rr = r_start; rr < r_end; rr += 4u) {
        let x0 = pixel(p, bz, oy, ox, pix, pa, pb, dya, dyb, dxa, dxb, rr + 0u < r_end);
        ox += 1u;
        pix += 1u;
        if (ox == ow) {
            ox = 0u;
            oy += 1u;
            if (oy == oh) {
                oy = 0u;
                bz += 1u;
                pix = 0u;
            }
        }
        let x1 = pixel(p, bz, oy, ox, pix, pa, pb, dya, dyb, dxa, dxb, rr + 1u < r_end);
        ox += 1u;
        pix += 1u;
        if (ox == ow) {
            ox = 0u;
            oy += 1u;
            if (oy == oh) {
                oy = 0u;
                bz += 1u;
                pix = 0u;
            }
        }
        let x2 = pixel(p, bz, oy, ox, pix, pa, pb, dya, dyb, dxa, dxb, rr + 2u < r_end);
        ox += 1u;
        pix += 1u;
        if (ox == ow) {
            ox = 0u;
            oy += 1u;
            if (oy == oh) {
                oy = 0u;
                bz += 1u;
                pix = 0u;
            }
        }
        let x3 = pixel(p, bz, oy, ox, pix, pa, pb, dya, dyb, dxa, dxb, rr + 3u < r_end);
        ox += 1u;
        pix += 1u;
        if (ox == ow) {
            ox = 0u;
            oy += 1u;
            if (oy == oh) {
                oy = 0u;
                bz += 1u;
                pix = 0u;
            }
        }
#ifdef SGW
        let q0_0 = select(0.0, gl(gl0 + x0.gz), x0.live);
        let q0_1 = select(0.0, gl(gl0 + x1.gz), x1.live);
        let q0_2 = select(0.0, gl(gl0 + x2.gz), x2.live);
        let q0_3 = select(0.0, gl(gl0 + x3.gz), x3.live);
        let g0_0 = subgroupBroadcast(q0_0, 0u); let g0_1 = subgroupBroadcast(q0_1, 0u); let g0_2 = subgroupBroadcast(q0_2, 0u); let g0_3 = subgroupBroadcast(q0_3, 0u);
        let g1_0 = subgroupBroadcast(q0_0, 1u); let g1_1 = subgroupBroadcast(q0_1, 1u); let g1_2 = subgroupBroadcast(q0_2, 1u); let g1_3 = subgroupBroadcast(q0_3, 1u);
        let g2_0 = subgroupBroadcast(q0_0, 2u); let g2_1 = subgroupBroadcast(q0_1, 2u); let g2_2 = subgroupBroadcast(q0_2, 2u); let g2_3 = subgroupBroadcast(q0_3, 2u);
        let g3_0 = subgroupBroadcast(q0_0, 3u); let g3_1 = subgroupBroadcast(q0_1, 3u); let g3_2 = subgroupBroadcast(q0_2, 3u); let g3_3 = subgroupBroadcast(q0_3, 3u);
        let g4_0 = subgroupBroadcast(q0_0, 4u); let g4_1 = subgroupBroadcast(q0_1, 4u); let g4_2 = subgroupBroadcast(q0_2, 4u); let g4_3 = subgroupBroadcast(q0_3, 4u);
        let g5_0 = subgroupBroadcast(q0_0, 5u); let g5_1 = subgroupBroadcast(q0_1, 5u); let g5_2 = subgroupBroadcast(q0_2, 5u); let g5_3 = subgroupBroadcast(q0_3, 5u);
        let g6_0 = subgroupBroadcast(q0_0, 6u); let g6_1 = subgroupBroadcast(q0_1, 6u); let g6_2 = subgroupBroadcast(q0_2, 6u); let g6_3 = subgroupBroadcast(q0_3, 6u);
        let g7_0 = subgroupBroadcast(q0_0, 7u); let g7_1 = subgroupBroadcast(q0_1, 7u); let g7_2 = subgroupBroadcast(q0_2, 7u); let g7_3 = subgroupBroadcast(q0_3, 7u);
#else
        let g0_0 = select(0.0, gl(ga0.x + x0.gz), x0.live); let g0_1 = select(0.0, gl(ga0.x + x1.gz), x1.live); let g0_2 = select(0.0, gl(ga0.x + x2.gz), x2.live); let g0_3 = select(0.0, gl(ga0.x + x3.gz), x3.live);
        let g1_0 = select(0.0, gl(ga0.y + x0.gz), x0.live); let g1_1 = select(0.0, gl(ga0.y + x1.gz), x1.live); let g1_2 = select(0.0, gl(ga0.y + x2.gz), x2.live); let g1_3 = select(0.0, gl(ga0.y + x3.gz), x3.live);
        let g2_0 = select(0.0, gl(ga0.z + x0.gz), x0.live); let g2_1 = select(0.0, gl(ga0.z + x1.gz), x1.live); let g2_2 = select(0.0, gl(ga0.z + x2.gz), x2.live); let g2_3 = select(0.0, gl(ga0.z + x3.gz), x3.live);
        let g3_0 = select(0.0, gl(ga0.w + x0.gz), x0.live); let g3_1 = select(0.0, gl(ga0.w + x1.gz), x1.live); let g3_2 = select(0.0, gl(ga0.w + x2.gz), x2.live); let g3_3 = select(0.0, gl(ga0.w + x3.gz), x3.live);
        let g4_0 = select(0.0, gl(gb0.x + x0.gz), x0.live); let g4_1 = select(0.0, gl(gb0.x + x1.gz), x1.live); let g4_2 = select(0.0, gl(gb0.x + x2.gz), x2.live); let g4_3 = select(0.0, gl(gb0.x + x3.gz), x3.live);
        let g5_0 = select(0.0, gl(gb0.y + x0.gz), x0.live); let g5_1 = select(0.0, gl(gb0.y + x1.gz), x1.live); let g5_2 = select(0.0, gl(gb0.y + x2.gz), x2.live); let g5_3 = select(0.0, gl(gb0.y + x3.gz), x3.live);
        let g6_0 = select(0.0, gl(gb0.z + x0.gz), x0.live); let g6_1 = select(0.0, gl(gb0.z + x1.gz), x1.live); let g6_2 = select(0.0, gl(gb0.z + x2.gz), x2.live); let g6_3 = select(0.0, gl(gb0.z + x3.gz), x3.live);
        let g7_0 = select(0.0, gl(gb0.w + x0.gz), x0.live); let g7_1 = select(0.0, gl(gb0.w + x1.gz), x1.live); let g7_2 = select(0.0, gl(gb0.w + x2.gz), x2.live); let g7_3 = select(0.0, gl(gb0.w + x3.gz), x3.live);
#endif
        a0 = fma(vec4<f32>(g0_3), x3.lo, fma(vec4<f32>(g0_2), x2.lo, fma(vec4<f32>(g0_1), x1.lo, fma(vec4<f32>(g0_0), x0.lo, a0))));
        c0 = fma(vec4<f32>(g0_3), x3.hi, fma(vec4<f32>(g0_2), x2.hi, fma(vec4<f32>(g0_1), x1.hi, fma(vec4<f32>(g0_0), x0.hi, c0))));
        a1 = fma(vec4<f32>(g1_3), x3.lo, fma(vec4<f32>(g1_2), x2.lo, fma(vec4<f32>(g1_1), x1.lo, fma(vec4<f32>(g1_0), x0.lo, a1))));
        c1 = fma(vec4<f32>(g1_3), x3.hi, fma(vec4<f32>(g1_2), x2.hi, fma(vec4<f32>(g1_1), x1.hi, fma(vec4<f32>(g1_0), x0.hi, c1))));
        a2 = fma(vec4<f32>(g2_3), x3.lo, fma(vec4<f32>(g2_2), x2.lo, fma(vec4<f32>(g2_1), x1.lo, fma(vec4<f32>(g2_0), x0.lo, a2))));
        c2 = fma(vec4<f32>(g2_3), x3.hi, fma(vec4<f32>(g2_2), x2.hi, fma(vec4<f32>(g2_1), x1.hi, fma(vec4<f32>(g2_0), x0.hi, c2))));
        a3 = fma(vec4<f32>(g3_3), x3.lo, fma(vec4<f32>(g3_2), x2.lo, fma(vec4<f32>(g3_1), x1.lo, fma(vec4<f32>(g3_0), x0.lo, a3))));
        c3 = fma(vec4<f32>(g3_3), x3.hi, fma(vec4<f32>(g3_2), x2.hi, fma(vec4<f32>(g3_1), x1.hi, fma(vec4<f32>(g3_0), x0.hi, c3))));
        a4 = fma(vec4<f32>(g4_3), x3.lo, fma(vec4<f32>(g4_2), x2.lo, fma(vec4<f32>(g4_1), x1.lo, fma(vec4<f32>(g4_0), x0.lo, a4))));
        c4 = fma(vec4<f32>(g4_3), x3.hi, fma(vec4<f32>(g4_2), x2.hi, fma(vec4<f32>(g4_1), x1.hi, fma(vec4<f32>(g4_0), x0.hi, c4))));
        a5 = fma(vec4<f32>(g5_3), x3.lo, fma(vec4<f32>(g5_2), x2.lo, fma(vec4<f32>(g5_1), x1.lo, fma(vec4<f32>(g5_0), x0.lo, a5))));
        c5 = fma(vec4<f32>(g5_3), x3.hi, fma(vec4<f32>(g5_2), x2.hi, fma(vec4<f32>(g5_1), x1.hi, fma(vec4<f32>(g5_0), x0.hi, c5))));
        a6 = fma(vec4<f32>(g6_3), x3.lo, fma(vec4<f32>(g6_2), x2.lo, fma(vec4<f32>(g6_1), x1.lo, fma(vec4<f32>(g6_0), x0.lo, a6))));
        c6 = fma(vec4<f32>(g6_3), x3.hi, fma(vec4<f32>(g6_2), x2.hi, fma(vec4<f32>(g6_1), x1.hi, fma(vec4<f32>(g6_0), x0.hi, c6))));
        a7 = fma(vec4<f32>(g7_3), x3.lo, fma(vec4<f32>(g7_2), x2.lo, fma(vec4<f32>(g7_1), x1.lo, fma(vec4<f32>(g7_0), x0.lo, a7))));
        c7 = fma(vec4<f32>(g7_3), x3.hi, fma(vec4<f32>(g7_2), x2.hi, fma(vec4<f32>(g7_1), x1.hi, fma(vec4<f32>(g7_0), x0.hi, c7))));
#ifdef OBW
#ifdef SGW
        let q1_0 = select(0.0, gl(gl1 + x0.gz), x0.live);
        let q1_1 = select(0.0, gl(gl1 + x1.gz), x1.live);
        let q1_2 = select(0.0, gl(gl1 + x2.gz), x2.live);
        let q1_3 = select(0.0, gl(gl1 + x3.gz), x3.live);
        let g8_0 = subgroupBroadcast(q1_0, 0u); let g8_1 = subgroupBroadcast(q1_1, 0u); let g8_2 = subgroupBroadcast(q1_2, 0u); let g8_3 = subgroupBroadcast(q1_3, 0u);
        let g9_0 = subgroupBroadcast(q1_0, 1u); let g9_1 = subgroupBroadcast(q1_1, 1u); let g9_2 = subgroupBroadcast(q1_2, 1u); let g9_3 = subgroupBroadcast(q1_3, 1u);
        let g10_0 = subgroupBroadcast(q1_0, 2u); let g10_1 = subgroupBroadcast(q1_1, 2u); let g10_2 = subgroupBroadcast(q1_2, 2u); let g10_3 = subgroupBroadcast(q1_3, 2u);
        let g11_0 = subgroupBroadcast(q1_0, 3u); let g11_1 = subgroupBroadcast(q1_1, 3u); let g11_2 = subgroupBroadcast(q1_2, 3u); let g11_3 = subgroupBroadcast(q1_3, 3u);
        let g12_0 = subgroupBroadcast(q1_0, 4u); let g12_1 = subgroupBroadcast(q1_1, 4u); let g12_2 = subgroupBroadcast(q1_2, 4u); let g12_3 = subgroupBroadcast(q1_3, 4u);
        let g13_0 = subgroupBroadcast(q1_0, 5u); let g13_1 = subgroupBroadcast(q1_1, 5u); let g13_2 = subgroupBroadcast(q1_2, 5u); let g13_3 = subgroupBroadcast(q1_3, 5u);
        let g14_0 = subgroupBroadcast(q1_0, 6u); let g14_1 = subgroupBroadcast(q1_1, 6u); let g14_2 = subgroupBroadcast(q1_2, 6u); let g14_3 = subgroupBroadcast(q1_3, 6u);
        let g15_0 = subgroupBroadcast(q1_0, 7u); let g15_1 = subgroupBroadcast(q1_1, 7u); let g15_2 = subgroupBroadcast(q1_2, 7u); let g15_3 = subgroupBroadcast(q1_3, 7u);
#else
        let g8_0 = select(0.0, gl(ga1.x + x0.gz), x0.live); let g8_1 = select(0.0, gl(ga1.x + x1.gz), x1.live); let g8_2 = select(0.0, gl(ga1.x + x2.gz), x2.live); let g8_3 = select(0.0, gl(ga1.x + x3.gz), x3.live);
        let g9_0 = select(0.0, gl(ga1.y + x0.gz), x0.live); let g9_1 = select(0.0, gl(ga1.y + x1.gz), x1.live); let g9_2 = select(0.0, gl(ga1.y + x2.gz), x2.live); let g9_3 = select(0.0, gl(ga1.y + x3.gz), x3.live);
        let g10_0 = select(0.0, gl(ga1.z + x0.gz), x0.live); let g10_1 = select(0.0, gl(ga1.z + x1.gz), x1.live); let g10_2 = select(0.0, gl(ga1.z + x2.gz), x2.live); let g10_3 = select(0.0, gl(ga1.z + x3.gz), x3.live);
        let g11_0 = select(0.0, gl(ga1.w + x0.gz), x0.live); let g11_1 = select(0.0, gl(ga1.w + x1.gz), x1.live); let g11_2 = select(0.0, gl(ga1.w + x2.gz), x2.live); let g11_3 = select(0.0, gl(ga1.w + x3.gz), x3.live);
        let g12_0 = select(0.0, gl(gb1.x + x0.gz), x0.live); let g12_1 = select(0.0, gl(gb1.x + x1.gz), x1.live); let g12_2 = select(0.0, gl(gb1.x + x2.gz), x2.live); let g12_3 = select(0.0, gl(gb1.x + x3.gz), x3.live);
        let g13_0 = select(0.0, gl(gb1.y + x0.gz), x0.live); let g13_1 = select(0.0, gl(gb1.y + x1.gz), x1.live); let g13_2 = select(0.0, gl(gb1.y + x2.gz), x2.live); let g13_3 = select(0.0, gl(gb1.y + x3.gz), x3.live);
        let g14_0 = select(0.0, gl(gb1.z + x0.gz), x0.live); let g14_1 = select(0.0, gl(gb1.z + x1.gz), x1.live); let g14_2 = select(0.0, gl(gb1.z + x2.gz), x2.live); let g14_3 = select(0.0, gl(gb1.z + x3.gz), x3.live);
        let g15_0 = select(0.0, gl(gb1.w + x0.gz), x0.live); let g15_1 = select(0.0, gl(gb1.w + x1.gz), x1.live); let g15_2 = select(0.0, gl(gb1.w + x2.gz), x2.live); let g15_3 = select(0.0, gl(gb1.w + x3.gz), x3.live);
#endif
        a8 = fma(vec4<f32>(g8_3), x3.lo, fma(vec4<f32>(g8_2), x2.lo, fma(vec4<f32>(g8_1), x1.lo, fma(vec4<f32>(g8_0), x0.lo, a8))));
        c8 = fma(vec4<f32>(g8_3), x3.hi, fma(vec4<f32>(g8_2), x2.hi, fma(vec4<f32>(g8_1), x1.hi, fma(vec4<f32>(g8_0), x0.hi, c8))));
        a9 = fma(vec4<f32>(g9_3), x3.lo, fma(vec4<f32>(g9_2), x2.lo, fma(vec4<f32>(g9_1), x1.lo, fma(vec4<f32>(g9_0), x0.lo, a9))));
        c9 = fma(vec4<f32>(g9_3), x3.hi, fma(vec4<f32>(g9_2), x2.hi, fma(vec4<f32>(g9_1), x1.hi, fma(vec4<f32>(g9_0), x0.hi, c9))));
        a10 = fma(vec4<f32>(g10_3), x3.lo, fma(vec4<f32>(g10_2), x2.lo, fma(vec4<f32>(g10_1), x1.lo, fma(vec4<f32>(g10_0), x0.lo, a10))));
        c10 = fma(vec4<f32>(g10_3), x3.hi, fma(vec4<f32>(g10_2), x2.hi, fma(vec4<f32>(g10_1), x1.hi, fma(vec4<f32>(g10_0), x0.hi, c10))));
        a11 = fma(vec4<f32>(g11_3), x3.lo, fma(vec4<f32>(g11_2), x2.lo, fma(vec4<f32>(g11_1), x1.lo, fma(vec4<f32>(g11_0), x0.lo, a11))));
        c11 = fma(vec4<f32>(g11_3), x3.hi, fma(vec4<f32>(g11_2), x2.hi, fma(vec4<f32>(g11_1), x1.hi, fma(vec4<f32>(g11_0), x0.hi, c11))));
        a12 = fma(vec4<f32>(g12_3), x3.lo, fma(vec4<f32>(g12_2), x2.lo, fma(vec4<f32>(g12_1), x1.lo, fma(vec4<f32>(g12_0), x0.lo, a12))));
        c12 = fma(vec4<f32>(g12_3), x3.hi, fma(vec4<f32>(g12_2), x2.hi, fma(vec4<f32>(g12_1), x1.hi, fma(vec4<f32>(g12_0), x0.hi, c12))));
        a13 = fma(vec4<f32>(g13_3), x3.lo, fma(vec4<f32>(g13_2), x2.lo, fma(vec4<f32>(g13_1), x1.lo, fma(vec4<f32>(g13_0), x0.lo, a13))));
        c13 = fma(vec4<f32>(g13_3), x3.hi, fma(vec4<f32>(g13_2), x2.hi, fma(vec4<f32>(g13_1), x1.hi, fma(vec4<f32>(g13_0), x0.hi, c13))));
        a14 = fma(vec4<f32>(g14_3), x3.lo, fma(vec4<f32>(g14_2), x2.lo, fma(vec4<f32>(g14_1), x1.lo, fma(vec4<f32>(g14_0), x0.lo, a14))));
        c14 = fma(vec4<f32>(g14_3), x3.hi, fma(vec4<f32>(g14_2), x2.hi, fma(vec4<f32>(g14_1), x1.hi, fma(vec4<f32>(g14_0), x0.hi, c14))));
        a15 = fma(vec4<f32>(g15_3), x3.lo, fma(vec4<f32>(g15_2), x2.lo, fma(vec4<f32>(g15_1), x1.lo, fma(vec4<f32>(g15_0), x0.lo, a15))));
        c15 = fma(vec4<f32>(g15_3), x3.hi, fma(vec4<f32>(g15_2), x2.hi, fma(vec4<f32>(g15_1), x1.hi, fma(vec4<f32>(g15_0), x0.hi, c15))));
#endif
#ifdef OB32
#ifdef SGW
        let q2_0 = select(0.0, gl(gl2 + x0.gz), x0.live);
        let q2_1 = select(0.0, gl(gl2 + x1.gz), x1.live);
        let q2_2 = select(0.0, gl(gl2 + x2.gz), x2.live);
        let q2_3 = select(0.0, gl(gl2 + x3.gz), x3.live);
        let g16_0 = subgroupBroadcast(q2_0, 0u); let g16_1 = subgroupBroadcast(q2_1, 0u); let g16_2 = subgroupBroadcast(q2_2, 0u); let g16_3 = subgroupBroadcast(q2_3, 0u);
        let g17_0 = subgroupBroadcast(q2_0, 1u); let g17_1 = subgroupBroadcast(q2_1, 1u); let g17_2 = subgroupBroadcast(q2_2, 1u); let g17_3 = subgroupBroadcast(q2_3, 1u);
        let g18_0 = subgroupBroadcast(q2_0, 2u); let g18_1 = subgroupBroadcast(q2_1, 2u); let g18_2 = subgroupBroadcast(q2_2, 2u); let g18_3 = subgroupBroadcast(q2_3, 2u);
        let g19_0 = subgroupBroadcast(q2_0, 3u); let g19_1 = subgroupBroadcast(q2_1, 3u); let g19_2 = subgroupBroadcast(q2_2, 3u); let g19_3 = subgroupBroadcast(q2_3, 3u);
        let g20_0 = subgroupBroadcast(q2_0, 4u); let g20_1 = subgroupBroadcast(q2_1, 4u); let g20_2 = subgroupBroadcast(q2_2, 4u); let g20_3 = subgroupBroadcast(q2_3, 4u);
        let g21_0 = subgroupBroadcast(q2_0, 5u); let g21_1 = subgroupBroadcast(q2_1, 5u); let g21_2 = subgroupBroadcast(q2_2, 5u); let g21_3 = subgroupBroadcast(q2_3, 5u);
        let g22_0 = subgroupBroadcast(q2_0, 6u); let g22_1 = subgroupBroadcast(q2_1, 6u); let g22_2 = subgroupBroadcast(q2_2, 6u); let g22_3 = subgroupBroadcast(q2_3, 6u);
        let g23_0 = subgroupBroadcast(q2_0, 7u); let g23_1 = subgroupBroadcast(q2_1, 7u); let g23_2 = subgroupBroadcast(q2_2, 7u); let g23_3 = subgroupBroadcast(q2_3, 7u);
#else
        let g16_0 = select(0.0, gl(ga2.x + x0.gz), x0.live); let g16_1 = select(0.0, gl(ga2.x + x1.gz), x1.live); let g16_2 = select(0.0, gl(ga2.x + x2.gz), x2.live); let g16_3 = select(0.0, gl(ga2.x + x3.gz), x3.live);
        let g17_0 = select(0.0, gl(ga2.y + x0.gz), x0.live); let g17_1 = select(0.0, gl(ga2.y + x1.gz), x1.live); let g17_2 = select(0.0, gl(ga2.y + x2.gz), x2.live); let g17_3 = select(0.0, gl(ga2.y + x3.gz), x3.live);
        let g18_0 = select(0.0, gl(ga2.z + x0.gz), x0.live); let g18_1 = select(0.0, gl(ga2.z + x1.gz), x1.live); let g18_2 = select(0.0, gl(ga2.z + x2.gz), x2.live); let g18_3 = select(0.0, gl(ga2.z + x3.gz), x3.live);
        let g19_0 = select(0.0, gl(ga2.w + x0.gz), x0.live); let g19_1 = select(0.0, gl(ga2.w + x1.gz), x1.live); let g19_2 = select(0.0, gl(ga2.w + x2.gz), x2.live); let g19_3 = select(0.0, gl(ga2.w + x3.gz), x3.live);
        let g20_0 = select(0.0, gl(gb2.x + x0.gz), x0.live); let g20_1 = select(0.0, gl(gb2.x + x1.gz), x1.live); let g20_2 = select(0.0, gl(gb2.x + x2.gz), x2.live); let g20_3 = select(0.0, gl(gb2.x + x3.gz), x3.live);
        let g21_0 = select(0.0, gl(gb2.y + x0.gz), x0.live); let g21_1 = select(0.0, gl(gb2.y + x1.gz), x1.live); let g21_2 = select(0.0, gl(gb2.y + x2.gz), x2.live); let g21_3 = select(0.0, gl(gb2.y + x3.gz), x3.live);
        let g22_0 = select(0.0, gl(gb2.z + x0.gz), x0.live); let g22_1 = select(0.0, gl(gb2.z + x1.gz), x1.live); let g22_2 = select(0.0, gl(gb2.z + x2.gz), x2.live); let g22_3 = select(0.0, gl(gb2.z + x3.gz), x3.live);
        let g23_0 = select(0.0, gl(gb2.w + x0.gz), x0.live); let g23_1 = select(0.0, gl(gb2.w + x1.gz), x1.live); let g23_2 = select(0.0, gl(gb2.w + x2.gz), x2.live); let g23_3 = select(0.0, gl(gb2.w + x3.gz), x3.live);
#endif
        a16 = fma(vec4<f32>(g16_3), x3.lo, fma(vec4<f32>(g16_2), x2.lo, fma(vec4<f32>(g16_1), x1.lo, fma(vec4<f32>(g16_0), x0.lo, a16))));
        c16 = fma(vec4<f32>(g16_3), x3.hi, fma(vec4<f32>(g16_2), x2.hi, fma(vec4<f32>(g16_1), x1.hi, fma(vec4<f32>(g16_0), x0.hi, c16))));
        a17 = fma(vec4<f32>(g17_3), x3.lo, fma(vec4<f32>(g17_2), x2.lo, fma(vec4<f32>(g17_1), x1.lo, fma(vec4<f32>(g17_0), x0.lo, a17))));
        c17 = fma(vec4<f32>(g17_3), x3.hi, fma(vec4<f32>(g17_2), x2.hi, fma(vec4<f32>(g17_1), x1.hi, fma(vec4<f32>(g17_0), x0.hi, c17))));
        a18 = fma(vec4<f32>(g18_3), x3.lo, fma(vec4<f32>(g18_2), x2.lo, fma(vec4<f32>(g18_1), x1.lo, fma(vec4<f32>(g18_0), x0.lo, a18))));
        c18 = fma(vec4<f32>(g18_3), x3.hi, fma(vec4<f32>(g18_2), x2.hi, fma(vec4<f32>(g18_1), x1.hi, fma(vec4<f32>(g18_0), x0.hi, c18))));
        a19 = fma(vec4<f32>(g19_3), x3.lo, fma(vec4<f32>(g19_2), x2.lo, fma(vec4<f32>(g19_1), x1.lo, fma(vec4<f32>(g19_0), x0.lo, a19))));
        c19 = fma(vec4<f32>(g19_3), x3.hi, fma(vec4<f32>(g19_2), x2.hi, fma(vec4<f32>(g19_1), x1.hi, fma(vec4<f32>(g19_0), x0.hi, c19))));
        a20 = fma(vec4<f32>(g20_3), x3.lo, fma(vec4<f32>(g20_2), x2.lo, fma(vec4<f32>(g20_1), x1.lo, fma(vec4<f32>(g20_0), x0.lo, a20))));
        c20 = fma(vec4<f32>(g20_3), x3.hi, fma(vec4<f32>(g20_2), x2.hi, fma(vec4<f32>(g20_1), x1.hi, fma(vec4<f32>(g20_0), x0.hi, c20))));
        a21 = fma(vec4<f32>(g21_3), x3.lo, fma(vec4<f32>(g21_2), x2.lo, fma(vec4<f32>(g21_1), x1.lo, fma(vec4<f32>(g21_0), x0.lo, a21))));
        c21 = fma(vec4<f32>(g21_3), x3.hi, fma(vec4<f32>(g21_2), x2.hi, fma(vec4<f32>(g21_1), x1.hi, fma(vec4<f32>(g21_0), x0.hi, c21))));
        a22 = fma(vec4<f32>(g22_3), x3.lo, fma(vec4<f32>(g22_2), x2.lo, fma(vec4<f32>(g22_1), x1.lo, fma(vec4<f32>(g22_0), x0.lo, a22))));
        c22 = fma(vec4<f32>(g22_3), x3.hi, fma(vec4<f32>(g22_2), x2.hi, fma(vec4<f32>(g22_1), x1.hi, fma(vec4<f32>(g22_0), x0.hi, c22))));
        a23 = fma(vec4<f32>(g23_3), x3.lo, fma(vec4<f32>(g23_2), x2.lo, fma(vec4<f32>(g23_1), x1.lo, fma(vec4<f32>(g23_0), x0.lo, a23))));
        c23 = fma(vec4<f32>(g23_3), x3.hi, fma(vec4<f32>(g23_2), x2.hi, fma(vec4<f32>(g23_1), x1.hi, fma(vec4<f32>(g23_0), x0.hi, c23))));
#ifdef SGW
        let q3_0 = select(0.0, gl(gl3 + x0.gz), x0.live);
        let q3_1 = select(0.0, gl(gl3 + x1.gz), x1.live);
        let q3_2 = select(0.0, gl(gl3 + x2.gz), x2.live);
        let q3_3 = select(0.0, gl(gl3 + x3.gz), x3.live);
        let g24_0 = subgroupBroadcast(q3_0, 0u); let g24_1 = subgroupBroadcast(q3_1, 0u); let g24_2 = subgroupBroadcast(q3_2, 0u); let g24_3 = subgroupBroadcast(q3_3, 0u);
        let g25_0 = subgroupBroadcast(q3_0, 1u); let g25_1 = subgroupBroadcast(q3_1, 1u); let g25_2 = subgroupBroadcast(q3_2, 1u); let g25_3 = subgroupBroadcast(q3_3, 1u);
        let g26_0 = subgroupBroadcast(q3_0, 2u); let g26_1 = subgroupBroadcast(q3_1, 2u); let g26_2 = subgroupBroadcast(q3_2, 2u); let g26_3 = subgroupBroadcast(q3_3, 2u);
        let g27_0 = subgroupBroadcast(q3_0, 3u); let g27_1 = subgroupBroadcast(q3_1, 3u); let g27_2 = subgroupBroadcast(q3_2, 3u); let g27_3 = subgroupBroadcast(q3_3, 3u);
        let g28_0 = subgroupBroadcast(q3_0, 4u); let g28_1 = subgroupBroadcast(q3_1, 4u); let g28_2 = subgroupBroadcast(q3_2, 4u); let g28_3 = subgroupBroadcast(q3_3, 4u);
        let g29_0 = subgroupBroadcast(q3_0, 5u); let g29_1 = subgroupBroadcast(q3_1, 5u); let g29_2 = subgroupBroadcast(q3_2, 5u); let g29_3 = subgroupBroadcast(q3_3, 5u);
        let g30_0 = subgroupBroadcast(q3_0, 6u); let g30_1 = subgroupBroadcast(q3_1, 6u); let g30_2 = subgroupBroadcast(q3_2, 6u); let g30_3 = subgroupBroadcast(q3_3, 6u);
        let g31_0 = subgroupBroadcast(q3_0, 7u); let g31_1 = subgroupBroadcast(q3_1, 7u); let g31_2 = subgroupBroadcast(q3_2, 7u); let g31_3 = subgroupBroadcast(q3_3, 7u);
#else
        let g24_0 = select(0.0, gl(ga3.x + x0.gz), x0.live); let g24_1 = select(0.0, gl(ga3.x + x1.gz), x1.live); let g24_2 = select(0.0, gl(ga3.x + x2.gz), x2.live); let g24_3 = select(0.0, gl(ga3.x + x3.gz), x3.live);
        let g25_0 = select(0.0, gl(ga3.y + x0.gz), x0.live); let g25_1 = select(0.0, gl(ga3.y + x1.gz), x1.live); let g25_2 = select(0.0, gl(ga3.y + x2.gz), x2.live); let g25_3 = select(0.0, gl(ga3.y + x3.gz), x3.live);
        let g26_0 = select(0.0, gl(ga3.z + x0.gz), x0.live); let g26_1 = select(0.0, gl(ga3.z + x1.gz), x1.live); let g26_2 = select(0.0, gl(ga3.z + x2.gz), x2.live); let g26_3 = select(0.0, gl(ga3.z + x3.gz), x3.live);
        let g27_0 = select(0.0, gl(ga3.w + x0.gz), x0.live); let g27_1 = select(0.0, gl(ga3.w + x1.gz), x1.live); let g27_2 = select(0.0, gl(ga3.w + x2.gz), x2.live); let g27_3 = select(0.0, gl(ga3.w + x3.gz), x3.live);
        let g28_0 = select(0.0, gl(gb3.x + x0.gz), x0.live); let g28_1 = select(0.0, gl(gb3.x + x1.gz), x1.live); let g28_2 = select(0.0, gl(gb3.x + x2.gz), x2.live); let g28_3 = select(0.0, gl(gb3.x + x3.gz), x3.live);
        let g29_0 = select(0.0, gl(gb3.y + x0.gz), x0.live); let g29_1 = select(0.0, gl(gb3.y + x1.gz), x1.live); let g29_2 = select(0.0, gl(gb3.y + x2.gz), x2.live); let g29_3 = select(0.0, gl(gb3.y + x3.gz), x3.live);
        let g30_0 = select(0.0, gl(gb3.z + x0.gz), x0.live); let g30_1 = select(0.0, gl(gb3.z + x1.gz), x1.live); let g30_2 = select(0.0, gl(gb3.z + x2.gz), x2.live); let g30_3 = select(0.0, gl(gb3.z + x3.gz), x3.live);
        let g31_0 = select(0.0, gl(gb3.w + x0.gz), x0.live); let g31_1 = select(0.0, gl(gb3.w + x1.gz), x1.live); let g31_2 = select(0.0, gl(gb3.w + x2.gz), x2.live); let g31_3 = select(0.0, gl(gb3.w + x3.gz), x3.live);
#endif
        a24 = fma(vec4<f32>(g24_3), x3.lo, fma(vec4<f32>(g24_2), x2.lo, fma(vec4<f32>(g24_1), x1.lo, fma(vec4<f32>(g24_0), x0.lo, a24))));
        c24 = fma(vec4<f32>(g24_3), x3.hi, fma(vec4<f32>(g24_2), x2.hi, fma(vec4<f32>(g24_1), x1.hi, fma(vec4<f32>(g24_0), x0.hi, c24))));
        a25 = fma(vec4<f32>(g25_3), x3.lo, fma(vec4<f32>(g25_2), x2.lo, fma(vec4<f32>(g25_1), x1.lo, fma(vec4<f32>(g25_0), x0.lo, a25))));
        c25 = fma(vec4<f32>(g25_3), x3.hi, fma(vec4<f32>(g25_2), x2.hi, fma(vec4<f32>(g25_1), x1.hi, fma(vec4<f32>(g25_0), x0.hi, c25))));
        a26 = fma(vec4<f32>(g26_3), x3.lo, fma(vec4<f32>(g26_2), x2.lo, fma(vec4<f32>(g26_1), x1.lo, fma(vec4<f32>(g26_0), x0.lo, a26))));
        c26 = fma(vec4<f32>(g26_3), x3.hi, fma(vec4<f32>(g26_2), x2.hi, fma(vec4<f32>(g26_1), x1.hi, fma(vec4<f32>(g26_0), x0.hi, c26))));
        a27 = fma(vec4<f32>(g27_3), x3.lo, fma(vec4<f32>(g27_2), x2.lo, fma(vec4<f32>(g27_1), x1.lo, fma(vec4<f32>(g27_0), x0.lo, a27))));
        c27 = fma(vec4<f32>(g27_3), x3.hi, fma(vec4<f32>(g27_2), x2.hi, fma(vec4<f32>(g27_1), x1.hi, fma(vec4<f32>(g27_0), x0.hi, c27))));
        a28 = fma(vec4<f32>(g28_3), x3.lo, fma(vec4<f32>(g28_2), x2.lo, fma(vec4<f32>(g28_1), x1.lo, fma(vec4<f32>(g28_0), x0.lo, a28))));
        c28 = fma(vec4<f32>(g28_3), x3.hi, fma(vec4<f32>(g28_2), x2.hi, fma(vec4<f32>(g28_1), x1.hi, fma(vec4<f32>(g28_0), x0.hi, c28))));
        a29 = fma(vec4<f32>(g29_3), x3.lo, fma(vec4<f32>(g29_2), x2.lo, fma(vec4<f32>(g29_1), x1.lo, fma(vec4<f32>(g29_0), x0.lo, a29))));
        c29 = fma(vec4<f32>(g29_3), x3.hi, fma(vec4<f32>(g29_2), x2.hi, fma(vec4<f32>(g29_1), x1.hi, fma(vec4<f32>(g29_0), x0.hi, c29))));
        a30 = fma(vec4<f32>(g30_3), x3.lo, fma(vec4<f32>(g30_2), x2.lo, fma(vec4<f32>(g30_1), x1.lo, fma(vec4<f32>(g30_0), x0.lo, a30))));
        c30 = fma(vec4<f32>(g30_3), x3.hi, fma(vec4<f32>(g30_2), x2.hi, fma(vec4<f32>(g30_1), x1.hi, fma(vec4<f32>(g30_0), x0.hi, c30))));
        a31 = fma(vec4<f32>(g31_3), x3.lo, fma(vec4<f32>(g31_2), x2.lo, fma(vec4<f32>(g31_1), x1.lo, fma(vec4<f32>(g31_0), x0.lo, a31))));
        c31 = fma(vec4<f32>(g31_3), x3.hi, fma(vec4<f32>(g31_2), x2.hi, fma(vec4<f32>(g31_1), x1.hi, fma(vec4<f32>(g31_0), x0.hi, c31))));
#endif
    }
    if (!live) { return; }
    // Partial block of split `split`: rows o, columns n (the (S, O, C*KH*KW) layout).
    put_dw(p, a0, c0, o0 + 0u, split, ncols, n0);
    put_dw(p, a1, c1, o0 + 1u, split, ncols, n0);
    put_dw(p, a2, c2, o0 + 2u, split, ncols, n0);
    put_dw(p, a3, c3, o0 + 3u, split, ncols, n0);
    put_dw(p, a4, c4, o0 + 4u, split, ncols, n0);
    put_dw(p, a5, c5, o0 + 5u, split, ncols, n0);
    put_dw(p, a6, c6, o0 + 6u, split, ncols, n0);
    put_dw(p, a7, c7, o0 + 7u, split, ncols, n0);
#ifdef OBW
    put_dw(p, a8, c8, o0 + 8u, split, ncols, n0);
    put_dw(p, a9, c9, o0 + 9u, split, ncols, n0);
    put_dw(p, a10, c10, o0 + 10u, split, ncols, n0);
    put_dw(p, a11, c11, o0 + 11u, split, ncols, n0);
    put_dw(p, a12, c12, o0 + 12u, split, ncols, n0);
    put_dw(p, a13, c13, o0 + 13u, split, ncols, n0);
    put_dw(p, a14, c14, o0 + 14u, split, ncols, n0);
    put_dw(p, a15, c15, o0 + 15u, split, ncols, n0);
#endif
#ifdef OB32
    put_dw(p, a16, c16, o0 + 16u, split, ncols, n0);
    put_dw(p, a17, c17, o0 + 17u, split, ncols, n0);
    put_dw(p, a18, c18, o0 + 18u, split, ncols, n0);
    put_dw(p, a19, c19, o0 + 19u, split, ncols, n0);
    put_dw(p, a20, c20, o0 + 20u, split, ncols, n0);
    put_dw(p, a21, c21, o0 + 21u, split, ncols, n0);
    put_dw(p, a22, c22, o0 + 22u, split, ncols, n0);
    put_dw(p, a23, c23, o0 + 23u, split, ncols, n0);
    put_dw(p, a24, c24, o0 + 24u, split, ncols, n0);
    put_dw(p, a25, c25, o0 + 25u, split, ncols, n0);
    put_dw(p, a26, c26, o0 + 26u, split, ncols, n0);
    put_dw(p, a27, c27, o0 + 27u, split, ncols, n0);
    put_dw(p, a28, c28, o0 + 28u, split, ncols, n0);
    put_dw(p, a29, c29, o0 + 29u, split, ncols, n0);
    put_dw(p, a30, c30, o0 + 30u, split, ncols, n0);
    put_dw(p, a31, c31, o0 + 31u, split, ncols, n0);
#endif
}

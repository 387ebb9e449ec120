// Direct 2-D convolutions (dilation 1, groups 1) that index the image in place: no column buffers.
// The geometry is always the convolution's: an image (H, W) maps to (OH, OW) through
// iy = oy * SH - PH + ky, ix = ox * SW - PW + kx.
// CONV:    x (B, C, H, W), w (O, C, KH, KW) [, bias (O)] -> y (B, O, OH, OW)   (nn.Conv2d)
// CONVT:   x (B, C, OH, OW), w (C, O, KH, KW) [, bias (O)] -> y (B, O, H, W)   (nn.ConvTranspose2d;
//          also the input gradient of a strided CONV)
// CONV with FLIP: x (B, C, OH', OW'), w (C, O, KH, KW) -> y (B, O, H', W'), the stride-1 transposed
//          convolution as a convolution with the flipped kernel (padding KH-1-PH): the CONV kernel
//          computes the input gradient of every stride-1 nn.Conv2d.
// The weight gradient is conv_dw.wgsl, the 3-wide convolutions with a subgroup conv_rows.wgsl.
// Each thread computes a register block: 8, 16 or 32 output channels x 8 pixels of one output row
// (CONV) or 4 x 4 (CONVT), with vec4 accumulators; out-of-image taps read a clamped index and are
// masked to 0 (every load stays in bounds).
// The register blocks are written out, one group of 8 channels after another, rather than looped
// over arrays: the accumulators must stay registers, and a dynamically indexed array becomes a
// stack array (memory loads) on lavapipe and spills on GPUs.
#include "common/index.wgsl"
#include "common/epilogue.wgsl"

struct Params {
    n: u32,      // threads
    b: u32,
    c: u32,      // input channels of the kernel's x
    o: u32,      // output channels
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
    blocks_x: u32,  // pixel blocks per row (CONVT: per phase)
    r_len: u32,     // CONV: threads per (image, channel block)
}
@group(0) @binding(0) var<storage, read> params: Params;
#ifdef TEX
// TEX: x and wt were copied into r32float array textures in the flat layout of device::TexLayout
// (element e at (e % 64, (e / 64) % 16384, layer e / 2^20); x_off and w_off are then 0): on lavapipe
// a texel fetch is a SIMD gather where a storage load at per-lane addresses loops over the lanes.
@group(0) @binding(1) var tx: texture_2d_array<f32>;
@group(0) @binding(2) var twt: texture_2d_array<f32>;

fn xl(i: i32) -> f32 {
    let e = u32(i);
    return textureLoad(tx, vec2<u32>(e & 63u, (e >> 6u) & 16383u), e >> 20u, 0).x;
}

fn wl(e: u32) -> f32 {
    return textureLoad(twt, vec2<u32>(e & 63u, (e >> 6u) & 16383u), e >> 20u, 0).x;
}

#else
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> wt: array<f32>;

fn xl(i: i32) -> f32 {
    return x[i];
}

fn wl(e: u32) -> f32 {
    return wt[e];
}
#endif
#ifdef BIAS
@group(0) @binding(3) var<storage, read> bias: array<f32>;   // (O)
#endif
// CONV and CONVT apply the epilogue of common/epilogue.wgsl (after the bias) as they store.
@group(0) @binding(C_AT) var<storage, read_write> y: array<f32>;

// Writes the 4 x 4 block: rows are channels o0..o0+3, columns pixels (col0 + j * step) of row base.
fn store(p: Params, block: array<vec4<f32>, 4>, o0: u32, bz: u32, row: u32, rows: u32, cols: u32, col0: u32, step: u32) {
    var acc = block;
    for (var i = 0u; i < 4u; i++) {
        let o = o0 + i;
        if (o >= p.o) { break; }
#ifdef BIAS
        let bo = bias[o];
#else
        let bo = 0.0;
#endif
        let base = ((bz * p.o + o) * rows + row) * cols;
        let a = acc[i];
        for (var j = 0u; j < 4u; j++) {
            let col = col0 + j * step;
            if (col < cols) { y[base + col] = finish(base + col, a[j] + bo); }
        }
    }
}

#ifdef CONV
// 8 output channels x 8 pixels of one output row per thread (16 vec4 accumulators); with OBW 16
// channels, with OB32 32 (64 accumulators: only where registers are memory, on CPU adapters). Per
// tap and input channel 8 image loads feed 8 FMAs per channel. Parameters are hoisted into
// registers and the channel loop steps its indices (storage loads are what lavapipe pays for).
// SGW (subgroups of 8 to 64 lanes): each (image, channel block) owns whole subgroups (r_len threads,
// a multiple of the largest subgroup size), so a subgroup shares its weights: lane s loads rows
// o0 + s % 8, o0 + 8 + s % 8, ... and the others read them by subgroupBroadcast (one weight load
// per 8 channels instead of eight). Without SGW every lane loads its 8 weights.
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32,
#ifdef SGW
        @builtin(subgroup_invocation_id) sid: u32
#endif
        ) {
    let p = params;
    let t = linear_id(wg, nwg, lid, 64u);
    let cin = p.c;
    let nout = p.o;
    let h = p.h;
    let w = i32(p.w);
    let kh = p.kh;
    let kw = p.kw;
    let bx = p.blocks_x;
    let ohh = p.oh;
    let per = p.r_len;            // threads per (image, channel block): bx * OH (SGW: rounded up)
#ifdef OB32
    let ob_size = 32u;
#else
#ifdef OBW
    let ob_size = 16u;
#else
    let ob_size = 8u;
#endif
#endif
    let nob = (nout + ob_size - 1u) / ob_size;
    let blk = min(t / per, p.b * nob - 1u);
    let idx = min(t % per, bx * ohh - 1u);
    let live = t < p.n && t % per < bx * ohh;
#ifndef SGW
    if (!live) { return; }
#endif
    let xb = idx % bx;
    let oy = idx / bx;
    let ob = blk % nob;
    let bz = blk / nob;
    let o0 = ob * ob_size;
    let ox0 = xb * 8u;
    let kk = kh * kw;
    let hw = i32(h * p.w);
#ifdef FLIP
    // w is (C, O, KH, KW) read as the flipped kernel w[c, o, KH-1-ky, KW-1-kx].
    let cstride = kk;
    let cstep = nout * kk;
#else
    let cstride = cin * kk;
    let cstep = kk;
#endif
    // Weight rows of the block's channels (clamped; the extra rows are never stored).
    let wlast = nout - 1u;
#ifdef SGW
    let wl0 = min(o0 + 0u + sid % 8u, wlast) * cstride + p.w_off;
#else
    let wr0a = vec4<u32>(min(o0 + 0u, wlast), min(o0 + 1u, wlast), min(o0 + 2u, wlast), min(o0 + 3u, wlast)) * cstride + p.w_off;
    let wr0b = vec4<u32>(min(o0 + 4u, wlast), min(o0 + 5u, wlast), min(o0 + 6u, wlast), min(o0 + 7u, wlast)) * cstride + p.w_off;
#endif
#ifdef OBW
#ifdef SGW
    let wl1 = min(o0 + 8u + sid % 8u, wlast) * cstride + p.w_off;
#else
    let wr1a = vec4<u32>(min(o0 + 8u, wlast), min(o0 + 9u, wlast), min(o0 + 10u, wlast), min(o0 + 11u, wlast)) * cstride + p.w_off;
    let wr1b = vec4<u32>(min(o0 + 12u, wlast), min(o0 + 13u, wlast), min(o0 + 14u, wlast), min(o0 + 15u, wlast)) * cstride + p.w_off;
#endif
#endif
#ifdef OB32
#ifdef SGW
    let wl2 = min(o0 + 16u + sid % 8u, wlast) * cstride + p.w_off;
#else
    let wr2a = vec4<u32>(min(o0 + 16u, wlast), min(o0 + 17u, wlast), min(o0 + 18u, wlast), min(o0 + 19u, wlast)) * cstride + p.w_off;
    let wr2b = vec4<u32>(min(o0 + 20u, wlast), min(o0 + 21u, wlast), min(o0 + 22u, wlast), min(o0 + 23u, wlast)) * cstride + p.w_off;
#endif
#ifdef SGW
    let wl3 = min(o0 + 24u + sid % 8u, wlast) * cstride + p.w_off;
#else
    let wr3a = vec4<u32>(min(o0 + 24u, wlast), min(o0 + 25u, wlast), min(o0 + 26u, wlast), min(o0 + 27u, wlast)) * cstride + p.w_off;
    let wr3b = vec4<u32>(min(o0 + 28u, wlast), min(o0 + 29u, wlast), min(o0 + 30u, wlast), min(o0 + 31u, wlast)) * cstride + p.w_off;
#endif
#endif
    let sw = i32(p.sw);
    let ix0 = i32(ox0 * p.sw) - i32(p.pw);
    let xbase = i32(p.x_off + bz * cin * h * p.w);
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
    // Every lane runs every tap (the broadcasts need the whole subgroup): rows outside the image
    // are masked, not skipped.
    for (var ky = 0u; ky < kh; ky++) {
        let iy = i32(oy * p.sh + ky) - i32(p.ph);
        let rowok = vec4<bool>(iy >= 0 && iy < i32(h));
        let row = xbase + clamp(iy, 0, i32(h) - 1) * w;
        for (var kx = 0u; kx < kw; kx++) {
            let ixa = vec4<i32>(ix0, ix0 + sw, ix0 + 2 * sw, ix0 + 3 * sw) + i32(kx);
            let ixb = ixa + 4 * sw;
            let oka = (ixa >= vec4<i32>(0)) & (ixa < vec4<i32>(w)) & rowok;
            let okb = (ixb >= vec4<i32>(0)) & (ixb < vec4<i32>(w)) & rowok;
            let pa = row + select(vec4<i32>(0), ixa, oka);
            let pb = row + select(vec4<i32>(0), ixb, okb);
            var xo = 0;
#ifdef FLIP
            var wi = kk - 1u - (ky * kw + kx);
#else
            var wi = ky * kw + kx;
#endif
            for (var c = 0u; c < cin; c++) {
                let xa = select(vec4<f32>(0.0), vec4<f32>(xl(pa.x + xo), xl(pa.y + xo), xl(pa.z + xo), xl(pa.w + xo)), oka);
                let xv = select(vec4<f32>(0.0), vec4<f32>(xl(pb.x + xo), xl(pb.y + xo), xl(pb.z + xo), xl(pb.w + xo)), okb);
#ifdef SGW
                let q0 = wl(wl0 + wi);
                let w0 = subgroupBroadcast(q0, 0u);
                let w1 = subgroupBroadcast(q0, 1u);
                let w2 = subgroupBroadcast(q0, 2u);
                let w3 = subgroupBroadcast(q0, 3u);
                let w4 = subgroupBroadcast(q0, 4u);
                let w5 = subgroupBroadcast(q0, 5u);
                let w6 = subgroupBroadcast(q0, 6u);
                let w7 = subgroupBroadcast(q0, 7u);
#else
                let w0 = wl(wr0a.x + wi);
                let w1 = wl(wr0a.y + wi);
                let w2 = wl(wr0a.z + wi);
                let w3 = wl(wr0a.w + wi);
                let w4 = wl(wr0b.x + wi);
                let w5 = wl(wr0b.y + wi);
                let w6 = wl(wr0b.z + wi);
                let w7 = wl(wr0b.w + wi);
#endif
                a0 = fma(vec4<f32>(w0), xa, a0); c0 = fma(vec4<f32>(w0), xv, c0);
                a1 = fma(vec4<f32>(w1), xa, a1); c1 = fma(vec4<f32>(w1), xv, c1);
                a2 = fma(vec4<f32>(w2), xa, a2); c2 = fma(vec4<f32>(w2), xv, c2);
                a3 = fma(vec4<f32>(w3), xa, a3); c3 = fma(vec4<f32>(w3), xv, c3);
                a4 = fma(vec4<f32>(w4), xa, a4); c4 = fma(vec4<f32>(w4), xv, c4);
                a5 = fma(vec4<f32>(w5), xa, a5); c5 = fma(vec4<f32>(w5), xv, c5);
                a6 = fma(vec4<f32>(w6), xa, a6); c6 = fma(vec4<f32>(w6), xv, c6);
                a7 = fma(vec4<f32>(w7), xa, a7); c7 = fma(vec4<f32>(w7), xv, c7);
#ifdef OBW
#ifdef SGW
                let q1 = wl(wl1 + wi);
                let w8 = subgroupBroadcast(q1, 0u);
                let w9 = subgroupBroadcast(q1, 1u);
                let w10 = subgroupBroadcast(q1, 2u);
                let w11 = subgroupBroadcast(q1, 3u);
                let w12 = subgroupBroadcast(q1, 4u);
                let w13 = subgroupBroadcast(q1, 5u);
                let w14 = subgroupBroadcast(q1, 6u);
                let w15 = subgroupBroadcast(q1, 7u);
#else
                let w8 = wl(wr1a.x + wi);
                let w9 = wl(wr1a.y + wi);
                let w10 = wl(wr1a.z + wi);
                let w11 = wl(wr1a.w + wi);
                let w12 = wl(wr1b.x + wi);
                let w13 = wl(wr1b.y + wi);
                let w14 = wl(wr1b.z + wi);
                let w15 = wl(wr1b.w + wi);
#endif
                a8 = fma(vec4<f32>(w8), xa, a8); c8 = fma(vec4<f32>(w8), xv, c8);
                a9 = fma(vec4<f32>(w9), xa, a9); c9 = fma(vec4<f32>(w9), xv, c9);
                a10 = fma(vec4<f32>(w10), xa, a10); c10 = fma(vec4<f32>(w10), xv, c10);
                a11 = fma(vec4<f32>(w11), xa, a11); c11 = fma(vec4<f32>(w11), xv, c11);
                a12 = fma(vec4<f32>(w12), xa, a12); c12 = fma(vec4<f32>(w12), xv, c12);
                a13 = fma(vec4<f32>(w13), xa, a13); c13 = fma(vec4<f32>(w13), xv, c13);
                a14 = fma(vec4<f32>(w14), xa, a14); c14 = fma(vec4<f32>(w14), xv, c14);
                a15 = fma(vec4<f32>(w15), xa, a15); c15 = fma(vec4<f32>(w15), xv, c15);
#endif
#ifdef OB32
#ifdef SGW
                let q2 = wl(wl2 + wi);
                let w16 = subgroupBroadcast(q2, 0u);
                let w17 = subgroupBroadcast(q2, 1u);
                let w18 = subgroupBroadcast(q2, 2u);
                let w19 = subgroupBroadcast(q2, 3u);
                let w20 = subgroupBroadcast(q2, 4u);
                let w21 = subgroupBroadcast(q2, 5u);
                let w22 = subgroupBroadcast(q2, 6u);
                let w23 = subgroupBroadcast(q2, 7u);
#else
                let w16 = wl(wr2a.x + wi);
                let w17 = wl(wr2a.y + wi);
                let w18 = wl(wr2a.z + wi);
                let w19 = wl(wr2a.w + wi);
                let w20 = wl(wr2b.x + wi);
                let w21 = wl(wr2b.y + wi);
                let w22 = wl(wr2b.z + wi);
                let w23 = wl(wr2b.w + wi);
#endif
                a16 = fma(vec4<f32>(w16), xa, a16); c16 = fma(vec4<f32>(w16), xv, c16);
                a17 = fma(vec4<f32>(w17), xa, a17); c17 = fma(vec4<f32>(w17), xv, c17);
                a18 = fma(vec4<f32>(w18), xa, a18); c18 = fma(vec4<f32>(w18), xv, c18);
                a19 = fma(vec4<f32>(w19), xa, a19); c19 = fma(vec4<f32>(w19), xv, c19);
                a20 = fma(vec4<f32>(w20), xa, a20); c20 = fma(vec4<f32>(w20), xv, c20);
                a21 = fma(vec4<f32>(w21), xa, a21); c21 = fma(vec4<f32>(w21), xv, c21);
                a22 = fma(vec4<f32>(w22), xa, a22); c22 = fma(vec4<f32>(w22), xv, c22);
                a23 = fma(vec4<f32>(w23), xa, a23); c23 = fma(vec4<f32>(w23), xv, c23);
#ifdef SGW
                let q3 = wl(wl3 + wi);
                let w24 = subgroupBroadcast(q3, 0u);
                let w25 = subgroupBroadcast(q3, 1u);
                let w26 = subgroupBroadcast(q3, 2u);
                let w27 = subgroupBroadcast(q3, 3u);
                let w28 = subgroupBroadcast(q3, 4u);
                let w29 = subgroupBroadcast(q3, 5u);
                let w30 = subgroupBroadcast(q3, 6u);
                let w31 = subgroupBroadcast(q3, 7u);
#else
                let w24 = wl(wr3a.x + wi);
                let w25 = wl(wr3a.y + wi);
                let w26 = wl(wr3a.z + wi);
                let w27 = wl(wr3a.w + wi);
                let w28 = wl(wr3b.x + wi);
                let w29 = wl(wr3b.y + wi);
                let w30 = wl(wr3b.z + wi);
                let w31 = wl(wr3b.w + wi);
#endif
                a24 = fma(vec4<f32>(w24), xa, a24); c24 = fma(vec4<f32>(w24), xv, c24);
                a25 = fma(vec4<f32>(w25), xa, a25); c25 = fma(vec4<f32>(w25), xv, c25);
                a26 = fma(vec4<f32>(w26), xa, a26); c26 = fma(vec4<f32>(w26), xv, c26);
                a27 = fma(vec4<f32>(w27), xa, a27); c27 = fma(vec4<f32>(w27), xv, c27);
                a28 = fma(vec4<f32>(w28), xa, a28); c28 = fma(vec4<f32>(w28), xv, c28);
                a29 = fma(vec4<f32>(w29), xa, a29); c29 = fma(vec4<f32>(w29), xv, c29);
                a30 = fma(vec4<f32>(w30), xa, a30); c30 = fma(vec4<f32>(w30), xv, c30);
                a31 = fma(vec4<f32>(w31), xa, a31); c31 = fma(vec4<f32>(w31), xv, c31);
#endif
                xo += hw;
                wi += cstep;
            }
        }
    }
    if (!live) { return; }
    store(p, array<vec4<f32>, 4>(a0, a1, a2, a3), o0 + 0u, bz, oy, ohh, p.ow, ox0, 1u);
    store(p, array<vec4<f32>, 4>(c0, c1, c2, c3), o0 + 0u, bz, oy, ohh, p.ow, ox0 + 4u, 1u);
    store(p, array<vec4<f32>, 4>(a4, a5, a6, a7), o0 + 4u, bz, oy, ohh, p.ow, ox0, 1u);
    store(p, array<vec4<f32>, 4>(c4, c5, c6, c7), o0 + 4u, bz, oy, ohh, p.ow, ox0 + 4u, 1u);
#ifdef OBW
    store(p, array<vec4<f32>, 4>(a8, a9, a10, a11), o0 + 8u, bz, oy, ohh, p.ow, ox0, 1u);
    store(p, array<vec4<f32>, 4>(c8, c9, c10, c11), o0 + 8u, bz, oy, ohh, p.ow, ox0 + 4u, 1u);
    store(p, array<vec4<f32>, 4>(a12, a13, a14, a15), o0 + 12u, bz, oy, ohh, p.ow, ox0, 1u);
    store(p, array<vec4<f32>, 4>(c12, c13, c14, c15), o0 + 12u, bz, oy, ohh, p.ow, ox0 + 4u, 1u);
#endif
#ifdef OB32
    store(p, array<vec4<f32>, 4>(a16, a17, a18, a19), o0 + 16u, bz, oy, ohh, p.ow, ox0, 1u);
    store(p, array<vec4<f32>, 4>(c16, c17, c18, c19), o0 + 16u, bz, oy, ohh, p.ow, ox0 + 4u, 1u);
    store(p, array<vec4<f32>, 4>(a20, a21, a22, a23), o0 + 20u, bz, oy, ohh, p.ow, ox0, 1u);
    store(p, array<vec4<f32>, 4>(c20, c21, c22, c23), o0 + 20u, bz, oy, ohh, p.ow, ox0 + 4u, 1u);
    store(p, array<vec4<f32>, 4>(a24, a25, a26, a27), o0 + 24u, bz, oy, ohh, p.ow, ox0, 1u);
    store(p, array<vec4<f32>, 4>(c24, c25, c26, c27), o0 + 24u, bz, oy, ohh, p.ow, ox0 + 4u, 1u);
    store(p, array<vec4<f32>, 4>(a28, a29, a30, a31), o0 + 28u, bz, oy, ohh, p.ow, ox0, 1u);
    store(p, array<vec4<f32>, 4>(c28, c29, c30, c31), o0 + 28u, bz, oy, ohh, p.ow, ox0 + 4u, 1u);
#endif
}
#endif

#ifdef CONVT
// Output pixels of row iy are grouped by phase r = ix mod SW; a thread takes 4 consecutive q of one
// phase (ix = r + q * SW), so every tap (ky, kx) is valid or not for all 4 at once and reads 4
// consecutive input columns.
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let t = linear_id(wg, nwg, lid, 64u);
    if (t >= p.n) { return; }
    let qb = t % p.blocks_x;
    let r = (t / p.blocks_x) % p.sw;
    let iy = (t / (p.blocks_x * p.sw)) % p.h;
    let ob = (t / (p.blocks_x * p.sw * p.h)) % ((p.o + 3u) / 4u);
    let bz = t / (p.blocks_x * p.sw * p.h * ((p.o + 3u) / 4u));
    let o0 = ob * 4u;
    let q0 = i32(qb * 4u);
    let kk = p.kh * p.kw;
    let sh = i32(p.sh);
    let sw = i32(p.sw);
    // w is (C, O, KH, KW): the 4 output channels are KH*KW apart.
    let wc = vec4<u32>(min(o0, p.o - 1u), min(o0 + 1u, p.o - 1u), min(o0 + 2u, p.o - 1u), min(o0 + 3u, p.o - 1u)) * kk + p.w_off;
    let cin = p.c;
    let kh = p.kh;
    let kw = p.kw;
    let ohh = i32(p.oh);
    let oww = i32(p.ow);
    let plane = ohh * oww;
    let wstep = p.o * kk;
    let xbase = i32(p.x_off + bz * cin * p.oh * p.ow);
    var a0 = vec4<f32>(0.0); var a1 = vec4<f32>(0.0); var a2 = vec4<f32>(0.0); var a3 = vec4<f32>(0.0);
    for (var ky = 0u; ky < kh; ky++) {
        let ty = i32(iy + p.ph) - i32(ky);
        if (ty < 0 || ty % sh != 0 || ty / sh >= ohh) { continue; }
        let row = xbase + (ty / sh) * oww;
        for (var kx = 0u; kx < kw; kx++) {
            let u = i32(r + p.pw) - i32(kx);
            if (((u % sw) + sw) % sw != 0) { continue; }
            let ox = vec4<i32>(q0, q0 + 1, q0 + 2, q0 + 3) + u / sw;
            let ok = (ox >= vec4<i32>(0)) & (ox < vec4<i32>(oww));
            let px = row + select(vec4<i32>(0), ox, ok);
            var xo = 0;
            var wi = ky * kw + kx;
            for (var c = 0u; c < cin; c++) {
                let xv = select(vec4<f32>(0.0), vec4<f32>(xl(px.x + xo), xl(px.y + xo), xl(px.z + xo), xl(px.w + xo)), ok);
                a0 = fma(vec4<f32>(wl(wc.x + wi)), xv, a0);
                a1 = fma(vec4<f32>(wl(wc.y + wi)), xv, a1);
                a2 = fma(vec4<f32>(wl(wc.z + wi)), xv, a2);
                a3 = fma(vec4<f32>(wl(wc.w + wi)), xv, a3);
                xo += plane;
                wi += wstep;
            }
        }
    }
    let acc = array<vec4<f32>, 4>(a0, a1, a2, a3);
    store(p, acc, o0, bz, iy, p.h, p.w, r + qb * 4u * p.sw, p.sw);
}
#endif

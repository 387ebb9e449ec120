// Convolutions with a 3-wide kernel (the DPT's and the head's 3x3 convolutions and their input
// gradients, the reassemble's stride-2 one), as an implicit product shaped like matmul.wgsl's VEC
// kernel: a lane computes 32 (OB32, CPU adapters) or 16 output channels x 8 consecutive pixels of
// one output row. Per (input channel, kernel row) it loads the image columns its 8 pixels' three
// taps cover, from which the taps' pixel vectors are swizzles, and each output channel's three
// weights of that row come from one lane of the subgroup (subgroupBroadcast of a vec3).
// Without SCALAR (stride 1, padding 1, rows of a multiple of 4): the four aligned vec4s of columns
// ox0 - 4 .. ox0 + 11. SCALAR (any row width and column padding; S2: stride 2): single values of
// columns ox0 * s - PW .. ox0 * s - PW + 7 s + 2, masked outside the row. Each accumulator then takes the three taps as a chain of
// fused multiply-adds: on lavapipe the 64 vec4 accumulators live in memory, and a chain is one
// load and one store per three FMAs where the general kernel (conv.wgsl) pays both per FMA.
// Geometry as conv.wgsl's CONV: x (B, C, H, W), w (O, C, KH, 3) [, bias (O)] -> y (B, O, OH, OW),
// iy = oy s - PH + ky, ix = ox s - PW + kx; FLIP (stride 1): w is (C, O, KH, 3) read flipped (the
// input gradient of a stride-1 convolution). Requires subgroups of 8 to 64 lanes: the threads of one (image,
// channel block) are whole subgroups (r_len, rounded up on the host).
#include "common/index.wgsl"
#include "common/epilogue.wgsl"

struct Params {
    n: u32,      // threads
    b: u32,
    c: u32,      // input channels
    o: u32,      // output channels
    h: u32,
    w: u32,      // without SCALAR a multiple of 4
    oh: u32,
    ow: u32,     // without SCALAR w
    kh: u32,
    ph: u32,
    pw: u32,     // without SCALAR 1
    x_off: u32,  // without SCALAR a multiple of 4; 0 with TEX
    w_off: u32,
    blocks_x: u32,  // 8-pixel blocks per row
    r_len: u32,     // threads per (image, channel block): blocks_x * OH rounded up to whole subgroups
}
@group(0) @binding(0) var<storage, read> params: Params;
#ifdef TEX
// TEX: x in the Flat4 layout of device::TexLayout (vec4 q at (q % 16, (q / 16) % 16384, layer
// q / 2^18); SCALAR: Flat), w in the Flat layout (element e at (e % 64, (e / 64) % 16384, layer
// e / 2^20)).
@group(0) @binding(1) var tx: texture_2d_array<f32>;
@group(0) @binding(2) var twt: texture_2d_array<f32>;

#ifdef SCALAR
fn x1(i: i32) -> f32 {
    let e = u32(i);
    return textureLoad(tx, vec2<u32>(e & 63u, (e >> 6u) & 16383u), e >> 20u, 0).x;
}
#else
fn x4(q: i32) -> vec4<f32> {
    let e = u32(q);
    return textureLoad(tx, vec2<u32>(e & 15u, (e >> 4u) & 16383u), e >> 18u, 0);
}
#endif

fn wl(e: u32) -> f32 {
    return textureLoad(twt, vec2<u32>(e & 63u, (e >> 6u) & 16383u), e >> 20u, 0).x;
}
#else
#ifdef SCALAR
@group(0) @binding(1) var<storage, read> x: array<f32>;

fn x1(i: i32) -> f32 {
    return x[i];
}
#else
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;

fn x4(q: i32) -> vec4<f32> {
    return x[q];
}
#endif
@group(0) @binding(2) var<storage, read> wt: array<f32>;

fn wl(e: u32) -> f32 {
    return wt[e];
}
#endif
#ifdef BIAS
@group(0) @binding(3) var<storage, read> bias: array<f32>;   // (O)
#endif
@group(0) @binding(C_AT) var<storage, read_write> y: array<f32>;

// The three taps kx = 0, 1, 2 of one kernel row starting at element e (FLIP: reversed).
fn taps(e: u32) -> vec3<f32> {
#ifdef FLIP
    return vec3<f32>(wl(e + 2u), wl(e + 1u), wl(e));
#else
    return vec3<f32>(wl(e), wl(e + 1u), wl(e + 2u));
#endif
}

// acc + w.x * t0 + w.y * t1 + w.z * t2 as one chain of fused multiply-adds.
fn mac3(acc: vec4<f32>, w: vec3<f32>, t0: vec4<f32>, t1: vec4<f32>, t2: vec4<f32>) -> vec4<f32> {
    return fma(vec4<f32>(w.z), t2, fma(vec4<f32>(w.y), t1, fma(vec4<f32>(w.x), t0, acc)));
}

// Stores pixels ox0 .. ox0 + 7 of output row oy, channel o, those inside the row.
fn put8(p: Params, o: u32, bz: u32, oy: u32, ox0: u32, lo: vec4<f32>, hi: vec4<f32>) {
    if (o >= p.o) { return; }
#ifdef BIAS
    let bo = bias[o];
#else
    let bo = 0.0;
#endif
    let base = ((bz * p.o + o) * p.oh + oy) * p.ow + ox0;
    for (var j = 0u; j < 4u; j++) {
        if (ox0 + j < p.ow) { y[base + j] = finish(base + j, lo[j] + bo); }
        if (ox0 + 4u + j < p.ow) { y[base + 4u + j] = finish(base + 4u + j, hi[j] + bo); }
    }
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32,
        @builtin(subgroup_invocation_id) sid: u32) {
    let p = params;
    let t = linear_id(wg, nwg, lid, 64u);
    let cin = p.c;
    let nout = p.o;
    let h = i32(p.h);
    let kh = p.kh;
    let bx = p.blocks_x;
    let per = p.r_len;
#ifdef OB32
    let ob_size = 32u;
#else
    let ob_size = 16u;
#endif
    let nob = (nout + ob_size - 1u) / ob_size;
    let blk = min(t / per, p.b * nob - 1u);
    let idx = min(t % per, bx * p.oh - 1u);
    let live = t < p.n && t % per < bx * p.oh;
    let xb = idx % bx;
    let oy = idx / bx;
    let ob = blk % nob;
    let bz = blk / nob;
    let o0 = ob * ob_size;
    let ox0 = xb * 8u;
#ifdef SCALAR
#ifdef S2
    let st = 2u;
#else
    let st = 1u;
#endif
    // The columns of the 8 pixels' taps in groups of four (S2: 17 of them, else 10), clamped into
    // the row (the outside ones are masked to 0).
    let wd = i32(p.w);
    let plane = i32(p.h) * wd;
    let ix0 = i32(ox0 * st) - i32(p.pw);
    let m0 = vec4<i32>(0, 1, 2, 3) + ix0;
    let m1 = m0 + 4;
    let m2 = m0 + 8;
    let in0 = (m0 >= vec4<i32>(0)) & (m0 < vec4<i32>(wd));
    let in1 = (m1 >= vec4<i32>(0)) & (m1 < vec4<i32>(wd));
    let in2 = (m2 >= vec4<i32>(0)) & (m2 < vec4<i32>(wd));
    let c0 = clamp(m0, vec4<i32>(0), vec4<i32>(wd - 1));
    let c1 = clamp(m1, vec4<i32>(0), vec4<i32>(wd - 1));
    let c2 = clamp(m2, vec4<i32>(0), vec4<i32>(wd - 1));
#ifdef S2
    let m3 = m0 + 12;
    let in3 = (m3 >= vec4<i32>(0)) & (m3 < vec4<i32>(wd));
    let c3 = clamp(m3, vec4<i32>(0), vec4<i32>(wd - 1));
    let in4 = ix0 + 16 >= 0 && ix0 + 16 < wd;
    let c4 = clamp(ix0 + 16, 0, wd - 1);
#endif
    let xbase = i32(p.x_off + bz * cin * p.h * p.w);
#else
    let st = 1u;
    // vec4s per row and per channel plane; the four of columns ox0 - 4 .. ox0 + 11, clamped into
    // the row (the outside ones are masked to 0).
    let w4 = i32(p.w / 4u);
    let plane4 = i32(p.h) * w4;
    let q = vec4<i32>(-1, 0, 1, 2) + i32(xb * 2u);
    let qin = (q >= vec4<i32>(0)) & (q < vec4<i32>(w4));
    let qc = clamp(q, vec4<i32>(0), vec4<i32>(w4 - 1));
    let xbase = i32(p.x_off / 4u + bz * cin) * plane4;
#endif
    // Weight rows of the lane's channels (clamped; the extra rows are never stored).
#ifdef FLIP
    let ostride = kh * 3u;
    let cstep = nout * kh * 3u;
#else
    let ostride = cin * kh * 3u;
    let cstep = kh * 3u;
#endif
    let wlast = nout - 1u;
    let wr0 = min(o0 + 0u + sid % 8u, wlast) * ostride + p.w_off;
    let wr1 = min(o0 + 8u + sid % 8u, wlast) * ostride + p.w_off;
#ifdef OB32
    let wr2 = min(o0 + 16u + sid % 8u, wlast) * ostride + p.w_off;
    let wr3 = min(o0 + 24u + sid % 8u, wlast) * ostride + p.w_off;
#endif
    var a0 = vec4<f32>(0.0); var b0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0); var b1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0); var b2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0); var b3 = vec4<f32>(0.0);
    var a4 = vec4<f32>(0.0); var b4 = vec4<f32>(0.0);
    var a5 = vec4<f32>(0.0); var b5 = vec4<f32>(0.0);
    var a6 = vec4<f32>(0.0); var b6 = vec4<f32>(0.0);
    var a7 = vec4<f32>(0.0); var b7 = vec4<f32>(0.0);
    var a8 = vec4<f32>(0.0); var b8 = vec4<f32>(0.0);
    var a9 = vec4<f32>(0.0); var b9 = vec4<f32>(0.0);
    var a10 = vec4<f32>(0.0); var b10 = vec4<f32>(0.0);
    var a11 = vec4<f32>(0.0); var b11 = vec4<f32>(0.0);
    var a12 = vec4<f32>(0.0); var b12 = vec4<f32>(0.0);
    var a13 = vec4<f32>(0.0); var b13 = vec4<f32>(0.0);
    var a14 = vec4<f32>(0.0); var b14 = vec4<f32>(0.0);
    var a15 = vec4<f32>(0.0); var b15 = vec4<f32>(0.0);
#ifdef OB32
    var a16 = vec4<f32>(0.0); var b16 = vec4<f32>(0.0);
    var a17 = vec4<f32>(0.0); var b17 = vec4<f32>(0.0);
    var a18 = vec4<f32>(0.0); var b18 = vec4<f32>(0.0);
    var a19 = vec4<f32>(0.0); var b19 = vec4<f32>(0.0);
    var a20 = vec4<f32>(0.0); var b20 = vec4<f32>(0.0);
    var a21 = vec4<f32>(0.0); var b21 = vec4<f32>(0.0);
    var a22 = vec4<f32>(0.0); var b22 = vec4<f32>(0.0);
    var a23 = vec4<f32>(0.0); var b23 = vec4<f32>(0.0);
    var a24 = vec4<f32>(0.0); var b24 = vec4<f32>(0.0);
    var a25 = vec4<f32>(0.0); var b25 = vec4<f32>(0.0);
    var a26 = vec4<f32>(0.0); var b26 = vec4<f32>(0.0);
    var a27 = vec4<f32>(0.0); var b27 = vec4<f32>(0.0);
    var a28 = vec4<f32>(0.0); var b28 = vec4<f32>(0.0);
    var a29 = vec4<f32>(0.0); var b29 = vec4<f32>(0.0);
    var a30 = vec4<f32>(0.0); var b30 = vec4<f32>(0.0);
    var a31 = vec4<f32>(0.0); var b31 = vec4<f32>(0.0);
#endif
    // Every lane runs every row (the broadcasts need the whole subgroup): rows outside the image
    // are masked, not skipped.
    for (var ky = 0u; ky < kh; ky++) {
        let iy = i32(oy * st + ky) - i32(p.ph);
        let rok = vec4<bool>(iy >= 0 && iy < h);
#ifdef SCALAR
        let ok0 = in0 & rok;
        let ok1 = in1 & rok;
        let ok2 = in2 & rok;
#ifdef S2
        let ok3 = in3 & rok;
        let ok4 = in4 && rok.x;
#endif
        let row = xbase + clamp(iy, 0, h - 1) * wd;
#else
        let ok = qin & rok;
        let row = xbase + clamp(iy, 0, h - 1) * w4;
#endif
        var xo = row;
#ifdef FLIP
        var wi = (kh - 1u - ky) * 3u;
#else
        var wi = ky * 3u;
#endif
        for (var c = 0u; c < cin; c++) {
#ifdef SCALAR
            let v0 = select(vec4<f32>(0.0), vec4<f32>(x1(xo + c0.x), x1(xo + c0.y), x1(xo + c0.z), x1(xo + c0.w)), ok0);
            let v1 = select(vec4<f32>(0.0), vec4<f32>(x1(xo + c1.x), x1(xo + c1.y), x1(xo + c1.z), x1(xo + c1.w)), ok1);
#ifdef S2
            let v2 = select(vec4<f32>(0.0), vec4<f32>(x1(xo + c2.x), x1(xo + c2.y), x1(xo + c2.z), x1(xo + c2.w)), ok2);
            let v3 = select(vec4<f32>(0.0), vec4<f32>(x1(xo + c3.x), x1(xo + c3.y), x1(xo + c3.z), x1(xo + c3.w)), ok3);
            let v4 = select(0.0, x1(xo + c4), ok4);
            // Pixel j under tap kx reads column 2 j + kx of the 17.
            let p0a = vec4<f32>(v0.xz, v1.xz); let p0b = vec4<f32>(v2.xz, v3.xz);
            let p1a = vec4<f32>(v0.yw, v1.yw); let p1b = vec4<f32>(v2.yw, v3.yw);
            let p2a = vec4<f32>(v0.z, v1.xz, v2.x); let p2b = vec4<f32>(v2.z, v3.xz, v4);
#else
            let v2 = select(vec2<f32>(0.0), vec2<f32>(x1(xo + c2.x), x1(xo + c2.y)), ok2.xy);
            // Pixel j under tap kx reads column j + kx of the 10.
            let p0a = v0; let p0b = v1;
            let p1a = vec4<f32>(v0.yzw, v1.x); let p1b = vec4<f32>(v1.yzw, v2.x);
            let p2a = vec4<f32>(v0.zw, v1.xy); let p2b = vec4<f32>(v1.zw, v2);
#endif
#else
            let t0 = select(vec4<f32>(0.0), x4(xo + qc.x), ok.x);
            let t1 = select(vec4<f32>(0.0), x4(xo + qc.y), ok.y);
            let t2 = select(vec4<f32>(0.0), x4(xo + qc.z), ok.z);
            let t3 = select(vec4<f32>(0.0), x4(xo + qc.w), ok.w);
            // Pixels ox0 .. ox0 + 3 (a) and ox0 + 4 .. ox0 + 7 (b) under taps 0, 1, 2: columns
            // ox0 - 1 + kx .. ox0 + 2 + kx and ox0 + 3 + kx .. ox0 + 6 + kx.
            let p0a = vec4<f32>(t0.w, t1.xyz); let p0b = vec4<f32>(t1.w, t2.xyz);
            let p1a = t1; let p1b = t2;
            let p2a = vec4<f32>(t1.yzw, t2.x); let p2b = vec4<f32>(t2.yzw, t3.x);
#endif
            let q0 = taps(wr0 + wi);
            let w0 = subgroupBroadcast(q0, 0u); a0 = mac3(a0, w0, p0a, p1a, p2a); b0 = mac3(b0, w0, p0b, p1b, p2b);
            let w1 = subgroupBroadcast(q0, 1u); a1 = mac3(a1, w1, p0a, p1a, p2a); b1 = mac3(b1, w1, p0b, p1b, p2b);
            let w2 = subgroupBroadcast(q0, 2u); a2 = mac3(a2, w2, p0a, p1a, p2a); b2 = mac3(b2, w2, p0b, p1b, p2b);
            let w3 = subgroupBroadcast(q0, 3u); a3 = mac3(a3, w3, p0a, p1a, p2a); b3 = mac3(b3, w3, p0b, p1b, p2b);
            let w4 = subgroupBroadcast(q0, 4u); a4 = mac3(a4, w4, p0a, p1a, p2a); b4 = mac3(b4, w4, p0b, p1b, p2b);
            let w5 = subgroupBroadcast(q0, 5u); a5 = mac3(a5, w5, p0a, p1a, p2a); b5 = mac3(b5, w5, p0b, p1b, p2b);
            let w6 = subgroupBroadcast(q0, 6u); a6 = mac3(a6, w6, p0a, p1a, p2a); b6 = mac3(b6, w6, p0b, p1b, p2b);
            let w7 = subgroupBroadcast(q0, 7u); a7 = mac3(a7, w7, p0a, p1a, p2a); b7 = mac3(b7, w7, p0b, p1b, p2b);
            let q1 = taps(wr1 + wi);
            let w8 = subgroupBroadcast(q1, 0u); a8 = mac3(a8, w8, p0a, p1a, p2a); b8 = mac3(b8, w8, p0b, p1b, p2b);
            let w9 = subgroupBroadcast(q1, 1u); a9 = mac3(a9, w9, p0a, p1a, p2a); b9 = mac3(b9, w9, p0b, p1b, p2b);
            let w10 = subgroupBroadcast(q1, 2u); a10 = mac3(a10, w10, p0a, p1a, p2a); b10 = mac3(b10, w10, p0b, p1b, p2b);
            let w11 = subgroupBroadcast(q1, 3u); a11 = mac3(a11, w11, p0a, p1a, p2a); b11 = mac3(b11, w11, p0b, p1b, p2b);
            let w12 = subgroupBroadcast(q1, 4u); a12 = mac3(a12, w12, p0a, p1a, p2a); b12 = mac3(b12, w12, p0b, p1b, p2b);
            let w13 = subgroupBroadcast(q1, 5u); a13 = mac3(a13, w13, p0a, p1a, p2a); b13 = mac3(b13, w13, p0b, p1b, p2b);
            let w14 = subgroupBroadcast(q1, 6u); a14 = mac3(a14, w14, p0a, p1a, p2a); b14 = mac3(b14, w14, p0b, p1b, p2b);
            let w15 = subgroupBroadcast(q1, 7u); a15 = mac3(a15, w15, p0a, p1a, p2a); b15 = mac3(b15, w15, p0b, p1b, p2b);
#ifdef OB32
            let q2 = taps(wr2 + wi);
            let w16 = subgroupBroadcast(q2, 0u); a16 = mac3(a16, w16, p0a, p1a, p2a); b16 = mac3(b16, w16, p0b, p1b, p2b);
            let w17 = subgroupBroadcast(q2, 1u); a17 = mac3(a17, w17, p0a, p1a, p2a); b17 = mac3(b17, w17, p0b, p1b, p2b);
            let w18 = subgroupBroadcast(q2, 2u); a18 = mac3(a18, w18, p0a, p1a, p2a); b18 = mac3(b18, w18, p0b, p1b, p2b);
            let w19 = subgroupBroadcast(q2, 3u); a19 = mac3(a19, w19, p0a, p1a, p2a); b19 = mac3(b19, w19, p0b, p1b, p2b);
            let w20 = subgroupBroadcast(q2, 4u); a20 = mac3(a20, w20, p0a, p1a, p2a); b20 = mac3(b20, w20, p0b, p1b, p2b);
            let w21 = subgroupBroadcast(q2, 5u); a21 = mac3(a21, w21, p0a, p1a, p2a); b21 = mac3(b21, w21, p0b, p1b, p2b);
            let w22 = subgroupBroadcast(q2, 6u); a22 = mac3(a22, w22, p0a, p1a, p2a); b22 = mac3(b22, w22, p0b, p1b, p2b);
            let w23 = subgroupBroadcast(q2, 7u); a23 = mac3(a23, w23, p0a, p1a, p2a); b23 = mac3(b23, w23, p0b, p1b, p2b);
            let q3 = taps(wr3 + wi);
            let w24 = subgroupBroadcast(q3, 0u); a24 = mac3(a24, w24, p0a, p1a, p2a); b24 = mac3(b24, w24, p0b, p1b, p2b);
            let w25 = subgroupBroadcast(q3, 1u); a25 = mac3(a25, w25, p0a, p1a, p2a); b25 = mac3(b25, w25, p0b, p1b, p2b);
            let w26 = subgroupBroadcast(q3, 2u); a26 = mac3(a26, w26, p0a, p1a, p2a); b26 = mac3(b26, w26, p0b, p1b, p2b);
            let w27 = subgroupBroadcast(q3, 3u); a27 = mac3(a27, w27, p0a, p1a, p2a); b27 = mac3(b27, w27, p0b, p1b, p2b);
            let w28 = subgroupBroadcast(q3, 4u); a28 = mac3(a28, w28, p0a, p1a, p2a); b28 = mac3(b28, w28, p0b, p1b, p2b);
            let w29 = subgroupBroadcast(q3, 5u); a29 = mac3(a29, w29, p0a, p1a, p2a); b29 = mac3(b29, w29, p0b, p1b, p2b);
            let w30 = subgroupBroadcast(q3, 6u); a30 = mac3(a30, w30, p0a, p1a, p2a); b30 = mac3(b30, w30, p0b, p1b, p2b);
            let w31 = subgroupBroadcast(q3, 7u); a31 = mac3(a31, w31, p0a, p1a, p2a); b31 = mac3(b31, w31, p0b, p1b, p2b);
#endif
#ifdef SCALAR
            xo += plane;
#else
            xo += plane4;
#endif
            wi += cstep;
        }
    }
    if (!live) { return; }
    put8(p, o0 + 0u, bz, oy, ox0, a0, b0);
    put8(p, o0 + 1u, bz, oy, ox0, a1, b1);
    put8(p, o0 + 2u, bz, oy, ox0, a2, b2);
    put8(p, o0 + 3u, bz, oy, ox0, a3, b3);
    put8(p, o0 + 4u, bz, oy, ox0, a4, b4);
    put8(p, o0 + 5u, bz, oy, ox0, a5, b5);
    put8(p, o0 + 6u, bz, oy, ox0, a6, b6);
    put8(p, o0 + 7u, bz, oy, ox0, a7, b7);
    put8(p, o0 + 8u, bz, oy, ox0, a8, b8);
    put8(p, o0 + 9u, bz, oy, ox0, a9, b9);
    put8(p, o0 + 10u, bz, oy, ox0, a10, b10);
    put8(p, o0 + 11u, bz, oy, ox0, a11, b11);
    put8(p, o0 + 12u, bz, oy, ox0, a12, b12);
    put8(p, o0 + 13u, bz, oy, ox0, a13, b13);
    put8(p, o0 + 14u, bz, oy, ox0, a14, b14);
    put8(p, o0 + 15u, bz, oy, ox0, a15, b15);
#ifdef OB32
    put8(p, o0 + 16u, bz, oy, ox0, a16, b16);
    put8(p, o0 + 17u, bz, oy, ox0, a17, b17);
    put8(p, o0 + 18u, bz, oy, ox0, a18, b18);
    put8(p, o0 + 19u, bz, oy, ox0, a19, b19);
    put8(p, o0 + 20u, bz, oy, ox0, a20, b20);
    put8(p, o0 + 21u, bz, oy, ox0, a21, b21);
    put8(p, o0 + 22u, bz, oy, ox0, a22, b22);
    put8(p, o0 + 23u, bz, oy, ox0, a23, b23);
    put8(p, o0 + 24u, bz, oy, ox0, a24, b24);
    put8(p, o0 + 25u, bz, oy, ox0, a25, b25);
    put8(p, o0 + 26u, bz, oy, ox0, a26, b26);
    put8(p, o0 + 27u, bz, oy, ox0, a27, b27);
    put8(p, o0 + 28u, bz, oy, ox0, a28, b28);
    put8(p, o0 + 29u, bz, oy, ox0, a29, b29);
    put8(p, o0 + 30u, bz, oy, ox0, a30, b30);
    put8(p, o0 + 31u, bz, oy, ox0, a31, b31);
#endif
}

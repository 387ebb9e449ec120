// Direct 2-D convolutions (dilation 1, groups 1) that index the image in place: no column buffers.
// The geometry is always the convolution's: an image (H, W) maps to (OH, OW) through
// iy = oy * SH - PH + ky, ix = ox * SW - PW + kx.
// CONV:    x (B, C, H, W), w (O, C, KH, KW) [, bias (O)] -> y (B, O, OH, OW)   (nn.Conv2d)
// CONVT:   x (B, C, OH, OW), w (C, O, KH, KW) [, bias (O)] -> y (B, O, H, W)   (nn.ConvTranspose2d;
//          also the input gradient of CONV)
// CONV_DW: img (B, C, H, W), gy (B, O, OH, OW) -> partial weight gradients (S, O, C*KH*KW), split
//          over S chunks of the B*OH*OW reduction (summed by the caller); the weight gradient of
//          CONV (img = x) and of CONVT (img = dy, gy = x).
// Each thread computes a register block: 8 output channels x 8 pixels of one output row (CONV),
// 4 x 4 (CONVT) or 4 output channels x 4 consecutive (c, ky, kx) (CONV_DW), with vec4 accumulators;
// out-of-image taps read a clamped index and are masked to 0 (every load stays in bounds).
#include "common/index.wgsl"

struct Params {
    n: u32,      // threads
    b: u32,
    c: u32,      // input channels of the kernel's x (CONV_DW: img channels)
    o: u32,      // output channels (CONV_DW: gy channels)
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
    r_len: u32,     // CONV_DW: reduction elements per split
}
@group(0) @binding(0) var<storage, read> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> wt: array<f32>;
#ifdef BIAS
@group(0) @binding(3) var<storage, read> bias: array<f32>;   // (O)
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
#else
@group(0) @binding(3) var<storage, read_write> y: array<f32>;
#endif

// Writes the 4 x 4 block: rows are channels o0..o0+3, columns pixels (col0 + j * step) of row base.
fn store(block: array<vec4<f32>, 4>, o0: u32, bz: u32, row: u32, rows: u32, cols: u32, col0: u32, step: u32) {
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
            if (col < cols) { y[base + col] = a[j] + bo; }
        }
    }
}

#ifdef CONV
// 8 output channels x 8 pixels of one output row per thread (16 vec4 accumulators): per tap and
// input channel 8 image loads and 8 weight loads feed 64 FMAs. Parameters are hoisted into
// registers and the channel loop steps its indices (storage loads are what lavapipe pays for).
// SGW (subgroups of 8 to 64 lanes): each (image, channel block) owns whole subgroups (r_len threads,
// a multiple of the largest subgroup size), so a subgroup shares its 8 weight rows: lane s loads row o0 + s % 8
// and the others read it by subgroupBroadcast (one weight load instead of eight per step).
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32,
#ifdef SGW
        @builtin(subgroup_invocation_id) sid: u32
#endif
        ) {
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
    let nob = (nout + 7u) / 8u;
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
    let o0 = ob * 8u;
    let ox0 = xb * 8u;
    let kk = kh * kw;
    let hw = i32(h * p.w);
    let cstride = cin * kk;
    // Weight rows of the 8 channels (clamped; the extra rows are never stored).
    let wlast = nout - 1u;
    let wa = vec4<u32>(min(o0, wlast), min(o0 + 1u, wlast), min(o0 + 2u, wlast), min(o0 + 3u, wlast)) * cstride + p.w_off;
    let wb = vec4<u32>(min(o0 + 4u, wlast), min(o0 + 5u, wlast), min(o0 + 6u, wlast), min(o0 + 7u, wlast)) * cstride + p.w_off;
#ifdef SGW
    let wlane = min(o0 + sid % 8u, wlast) * cstride + p.w_off;
#endif
    let sw = i32(p.sw);
    let ix0 = i32(ox0 * p.sw) - i32(p.pw);
    let xbase = i32(p.x_off + bz * cin * h * p.w);
    var a0 = vec4<f32>(0.0); var a1 = vec4<f32>(0.0); var a2 = vec4<f32>(0.0); var a3 = vec4<f32>(0.0);
    var a4 = vec4<f32>(0.0); var a5 = vec4<f32>(0.0); var a6 = vec4<f32>(0.0); var a7 = vec4<f32>(0.0);
    var c0 = vec4<f32>(0.0); var c1 = vec4<f32>(0.0); var c2 = vec4<f32>(0.0); var c3 = vec4<f32>(0.0);
    var c4 = vec4<f32>(0.0); var c5 = vec4<f32>(0.0); var c6 = vec4<f32>(0.0); var c7 = vec4<f32>(0.0);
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
            var wi = ky * kw + kx;
            for (var c = 0u; c < cin; c++) {
                let xa = select(vec4<f32>(0.0), vec4<f32>(x[pa.x + xo], x[pa.y + xo], x[pa.z + xo], x[pa.w + xo]), oka);
                let xv = select(vec4<f32>(0.0), vec4<f32>(x[pb.x + xo], x[pb.y + xo], x[pb.z + xo], x[pb.w + xo]), okb);
#ifdef SGW
                let wl = wt[wlane + wi];
                let w0 = subgroupBroadcast(wl, 0u); let w1 = subgroupBroadcast(wl, 1u); let w2 = subgroupBroadcast(wl, 2u); let w3 = subgroupBroadcast(wl, 3u);
                let w4 = subgroupBroadcast(wl, 4u); let w5 = subgroupBroadcast(wl, 5u); let w6 = subgroupBroadcast(wl, 6u); let w7 = subgroupBroadcast(wl, 7u);
#else
                let w0 = wt[wa.x + wi]; let w1 = wt[wa.y + wi]; let w2 = wt[wa.z + wi]; let w3 = wt[wa.w + wi];
                let w4 = wt[wb.x + wi]; let w5 = wt[wb.y + wi]; let w6 = wt[wb.z + wi]; let w7 = wt[wb.w + wi];
#endif
                a0 = fma(vec4<f32>(w0), xa, a0); c0 = fma(vec4<f32>(w0), xv, c0);
                a1 = fma(vec4<f32>(w1), xa, a1); c1 = fma(vec4<f32>(w1), xv, c1);
                a2 = fma(vec4<f32>(w2), xa, a2); c2 = fma(vec4<f32>(w2), xv, c2);
                a3 = fma(vec4<f32>(w3), xa, a3); c3 = fma(vec4<f32>(w3), xv, c3);
                a4 = fma(vec4<f32>(w4), xa, a4); c4 = fma(vec4<f32>(w4), xv, c4);
                a5 = fma(vec4<f32>(w5), xa, a5); c5 = fma(vec4<f32>(w5), xv, c5);
                a6 = fma(vec4<f32>(w6), xa, a6); c6 = fma(vec4<f32>(w6), xv, c6);
                a7 = fma(vec4<f32>(w7), xa, a7); c7 = fma(vec4<f32>(w7), xv, c7);
                xo += hw;
                wi += kk;
            }
        }
    }
    if (!live) { return; }
    store(array<vec4<f32>, 4>(a0, a1, a2, a3), o0, bz, oy, ohh, p.ow, ox0, 1u);
    store(array<vec4<f32>, 4>(c0, c1, c2, c3), o0, bz, oy, ohh, p.ow, ox0 + 4u, 1u);
    store(array<vec4<f32>, 4>(a4, a5, a6, a7), o0 + 4u, bz, oy, ohh, p.ow, ox0, 1u);
    store(array<vec4<f32>, 4>(c4, c5, c6, c7), o0 + 4u, bz, oy, ohh, p.ow, ox0 + 4u, 1u);
}
#endif

#ifdef CONVT
// Output pixels of row iy are grouped by phase r = ix mod SW; a thread takes 4 consecutive q of one
// phase (ix = r + q * SW), so every tap (ky, kx) is valid or not for all 4 at once and reads 4
// consecutive input columns.
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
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
                let xv = select(vec4<f32>(0.0), vec4<f32>(x[px.x + xo], x[px.y + xo], x[px.z + xo], x[px.w + xo]), ok);
                a0 = fma(vec4<f32>(wt[wc.x + wi]), xv, a0);
                a1 = fma(vec4<f32>(wt[wc.y + wi]), xv, a1);
                a2 = fma(vec4<f32>(wt[wc.z + wi]), xv, a2);
                a3 = fma(vec4<f32>(wt[wc.w + wi]), xv, a3);
                xo += plane;
                wi += wstep;
            }
        }
    }
    let acc = array<vec4<f32>, 4>(a0, a1, a2, a3);
    store(acc, o0, bz, iy, p.h, p.w, r + qb * 4u * p.sw, p.sw);
}
#endif

#ifdef CONV_DW
// Here x is the image (B, C, H, W) and wt the output gradient gy (B, O, OH, OW) at w_off.
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = linear_id(wg, nwg, lid, 64u);
    if (t >= p.n) { return; }
    let kk = p.kh * p.kw;
    let ncols = p.c * kk;
    let nb = (ncols + 3u) / 4u;
    let ob_count = (p.o + 3u) / 4u;
    let nblk = t % nb;
    let ob = (t / nb) % ob_count;
    let split = t / (nb * ob_count);
    let o0 = ob * 4u;
    let n0 = nblk * 4u;
    // The 4 columns' (c, ky, kx), clamped to the last column (never stored).
    var cc = vec4<u32>(0u);
    var dy = vec4<i32>(0);
    var dx = vec4<i32>(0);
    for (var j = 0u; j < 4u; j++) {
        let col = min(n0 + j, ncols - 1u);
        cc[j] = col / kk;
        dy[j] = i32((col % kk) / p.kw) - i32(p.ph);
        dx[j] = i32(col % p.kw) - i32(p.pw);
    }
    let og = vec4<u32>(min(o0, p.o - 1u), min(o0 + 1u, p.o - 1u), min(o0 + 2u, p.o - 1u), min(o0 + 3u, p.o - 1u));
    let plane = p.oh * p.ow;
    let total = p.b * plane;
    let r_start = split * p.r_len;
    let r_end = min(r_start + p.r_len, total);
    let ow = p.ow;
    let sh = p.sh;
    let sw = p.sw;
    let hh = i32(p.h);
    let ww = i32(p.w);
    let cimg = p.c;
    let cout = p.o;
    let xoff = i32(p.x_off);
    let goff = p.w_off;
    var a0 = vec4<f32>(0.0); var a1 = vec4<f32>(0.0); var a2 = vec4<f32>(0.0); var a3 = vec4<f32>(0.0);
    for (var rr = r_start; rr < r_end; rr++) {
        let bz = rr / plane;
        let pix = rr % plane;
        let oy = pix / ow;
        let ox = pix % ow;
        let iy = vec4<i32>(i32(oy * sh)) + dy;
        let ix = vec4<i32>(i32(ox * sw)) + dx;
        let ok = (iy >= vec4<i32>(0)) & (iy < vec4<i32>(hh)) & (ix >= vec4<i32>(0)) & (ix < vec4<i32>(ww));
        let at = (vec4<i32>((vec4<u32>(bz * cimg) + cc)) * hh + iy) * ww + ix + vec4<i32>(xoff);
        let pa = select(vec4<i32>(0), at, ok);
        let iv = select(vec4<f32>(0.0), vec4<f32>(x[pa.x], x[pa.y], x[pa.z], x[pa.w]), ok);
        let gb = (vec4<u32>(bz * cout) + og) * plane + pix + goff;
        a0 = fma(vec4<f32>(wt[gb.x]), iv, a0);
        a1 = fma(vec4<f32>(wt[gb.y]), iv, a1);
        a2 = fma(vec4<f32>(wt[gb.z]), iv, a2);
        a3 = fma(vec4<f32>(wt[gb.w]), iv, a3);
    }
    let acc = array<vec4<f32>, 4>(a0, a1, a2, a3);
    // Partial block of split `split`: rows o, columns n (the (S, O, C*KH*KW) layout).
    for (var i = 0u; i < 4u; i++) {
        let o = o0 + i;
        if (o >= p.o) { break; }
        let base = (split * p.o + o) * ncols;
        var a = acc[0];
        if (i == 1u) { a = acc[1]; } else if (i == 2u) { a = acc[2]; } else if (i == 3u) { a = acc[3]; }
        for (var j = 0u; j < 4u; j++) {
            if (n0 + j < ncols) { y[base + n0 + j] = a[j]; }
        }
    }
}
#endif

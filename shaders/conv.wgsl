// Direct 2-D convolutions (dilation 1, groups 1) that index the image in place: no column buffers.
// The geometry is always the convolution's: an image (H, W) maps to (OH, OW) through
// iy = oy * SH - PH + ky, ix = ox * SW - PW + kx.
// CONV:    x (B, C, H, W), w (O, C, KH, KW) [, bias (O)] -> y (B, O, OH, OW)   (nn.Conv2d)
// CONVT:   x (B, C, OH, OW), w (C, O, KH, KW) [, bias (O)] -> y (B, O, H, W)   (nn.ConvTranspose2d;
//          also the input gradient of CONV)
// CONV_DW: img (B, C, H, W), gy (B, O, OH, OW) -> partial weight gradients (S, O, C*KH*KW), split
//          over S chunks of the B*OH*OW reduction (summed by the caller); the weight gradient of
//          CONV (img = x) and of CONVT (img = dy, gy = x).
// Each thread computes a 4 x 4 register block: 4 output channels x 4 pixels of one output row
// (CONV, CONVT) or 4 output channels x 4 consecutive (c, ky, kx) (CONV_DW), with vec4 accumulators;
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

// x[i] where ok, else 0, never reading out of bounds.
fn tap(i: i32, ok: bool) -> f32 {
    return select(0.0, x[u32(max(i, 0))], ok);
}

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
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = linear_id(wg, nwg, lid, 64u);
    if (t >= p.n) { return; }
    let xb = t % p.blocks_x;
    let oy = (t / p.blocks_x) % p.oh;
    let ob = (t / (p.blocks_x * p.oh)) % ((p.o + 3u) / 4u);
    let bz = t / (p.blocks_x * p.oh * ((p.o + 3u) / 4u));
    let o0 = ob * 4u;
    let ox0 = xb * 4u;
    let kk = p.kh * p.kw;
    // Weight rows of the 4 channels (clamped; the extra rows are never stored).
    let wr = vec4<u32>(min(o0, p.o - 1u), min(o0 + 1u, p.o - 1u), min(o0 + 2u, p.o - 1u), min(o0 + 3u, p.o - 1u)) * (p.c * kk) + p.w_off;
    let ix0 = i32(ox0 * p.sw) - i32(p.pw);
    let sw = i32(p.sw);
    var acc = array<vec4<f32>, 4>(vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0));
    for (var ky = 0u; ky < p.kh; ky++) {
        let iy = i32(oy * p.sh + ky) - i32(p.ph);
        if (iy < 0 || iy >= i32(p.h)) { continue; }
        for (var kx = 0u; kx < p.kw; kx++) {
            let ix = vec4<i32>(ix0, ix0 + sw, ix0 + 2 * sw, ix0 + 3 * sw) + i32(kx);
            let ok = (ix >= vec4<i32>(0)) & (ix < vec4<i32>(i32(p.w)));
            let wk = ky * p.kw + kx;
            for (var c = 0u; c < p.c; c++) {
                let row = i32(p.x_off + ((bz * p.c + c) * p.h + u32(iy)) * p.w);
                let xv = vec4<f32>(tap(row + ix.x, ok.x), tap(row + ix.y, ok.y), tap(row + ix.z, ok.z), tap(row + ix.w, ok.w));
                let wi = c * kk + wk;
                acc[0] += wt[wr.x + wi] * xv;
                acc[1] += wt[wr.y + wi] * xv;
                acc[2] += wt[wr.z + wi] * xv;
                acc[3] += wt[wr.w + wi] * xv;
            }
        }
    }
    store(acc, o0, bz, oy, p.oh, p.ow, ox0, 1u);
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
    var acc = array<vec4<f32>, 4>(vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0));
    for (var ky = 0u; ky < p.kh; ky++) {
        let ty = i32(iy + p.ph) - i32(ky);
        if (ty < 0 || ty % sh != 0 || ty / sh >= i32(p.oh)) { continue; }
        let oy = u32(ty / sh);
        for (var kx = 0u; kx < p.kw; kx++) {
            let u = i32(r + p.pw) - i32(kx);
            if (((u % sw) + sw) % sw != 0) { continue; }
            let ox = vec4<i32>(q0, q0 + 1, q0 + 2, q0 + 3) + u / sw;
            let ok = (ox >= vec4<i32>(0)) & (ox < vec4<i32>(i32(p.ow)));
            let wk = ky * p.kw + kx;
            for (var c = 0u; c < p.c; c++) {
                let row = i32(p.x_off + ((bz * p.c + c) * p.oh + oy) * p.ow);
                let xv = vec4<f32>(tap(row + ox.x, ok.x), tap(row + ox.y, ok.y), tap(row + ox.z, ok.z), tap(row + ox.w, ok.w));
                let wi = c * p.o * kk + wk;
                acc[0] += wt[wc.x + wi] * xv;
                acc[1] += wt[wc.y + wi] * xv;
                acc[2] += wt[wc.z + wi] * xv;
                acc[3] += wt[wc.w + wi] * xv;
            }
        }
    }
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
    var acc = array<vec4<f32>, 4>(vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0));
    for (var rr = r_start; rr < r_end; rr++) {
        let bz = rr / plane;
        let pix = rr % plane;
        let oy = pix / p.ow;
        let ox = pix % p.ow;
        let iy = vec4<i32>(i32(oy * p.sh)) + dy;
        let ix = vec4<i32>(i32(ox * p.sw)) + dx;
        let ok = (iy >= vec4<i32>(0)) & (iy < vec4<i32>(i32(p.h))) & (ix >= vec4<i32>(0)) & (ix < vec4<i32>(i32(p.w)));
        let ch = (vec4<u32>(bz * p.c) + cc) * p.h;
        let at = vec4<i32>(ch) * i32(p.w) + iy * i32(p.w) + ix + vec4<i32>(i32(p.x_off));
        let iv = vec4<f32>(tap(at.x, ok.x), tap(at.y, ok.y), tap(at.z, ok.z), tap(at.w, ok.w));
        let gb = (vec4<u32>(bz * p.o) + og) * plane + pix + p.w_off;
        acc[0] += wt[gb.x] * iv;
        acc[1] += wt[gb.y] * iv;
        acc[2] += wt[gb.z] * iv;
        acc[3] += wt[gb.w] * iv;
    }
    // Partial block of split `split`: rows o, columns n (the (S, O, C*KH*KW) layout).
    for (var i = 0u; i < 4u; i++) {
        let o = o0 + i;
        if (o >= p.o) { break; }
        let base = (split * p.o + o) * ncols;
        let a = acc[i];
        for (var j = 0u; j < 4u; j++) {
            if (n0 + j < ncols) { y[base + n0 + j] = a[j]; }
        }
    }
}
#endif

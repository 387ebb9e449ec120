// im2col and its adjoint col2im for 2-D convolution (dilation 1). One thread writes one output row
// (all OW columns of one (b, kernel row, oy), or all W pixels of one (b, c, y)), so the index
// decoding is done once per row and the row is written contiguously.
// IM2COL: x (B, C, H, W) -> cols (B, C*KH*KW, OH*OW), zero outside the padded image.
// COL2IM: cols (B, C*KH*KW, OH*OW) -> x (B, C, H, W), summing every column entry that reads x.
#include "common/index.wgsl"

struct Params {
    n: u32,         // output rows (threads)
    c: u32,
    h: u32,
    w: u32,
    kh: u32,
    kw: u32,
    sh: u32,
    sw: u32,
    ph: u32,
    pw: u32,
    oh: u32,
    ow: u32,
    in_off: u32,
}
@group(0) @binding(0) var<storage, read> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

#ifdef IM2COL
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = linear_id(wg, nwg, lid, 64u);
    if (t >= p.n) { return; }
    let oy = t % p.oh;
    let row = (t / p.oh) % (p.c * p.kh * p.kw);
    let bz = t / (p.oh * p.c * p.kh * p.kw);
    let kx = row % p.kw;
    let ky = (row / p.kw) % p.kh;
    let ch = row / (p.kw * p.kh);
    let iy = i32(oy * p.sh + ky) - i32(p.ph);
    let out_base = t * p.ow;
    if (iy < 0 || iy >= i32(p.h)) {
        for (var ox = 0u; ox < p.ow; ox++) { dst[out_base + ox] = 0.0; }
        return;
    }
    let in_base = p.in_off + ((bz * p.c + ch) * p.h + u32(iy)) * p.w;
    for (var ox = 0u; ox < p.ow; ox++) {
        let ix = i32(ox * p.sw + kx) - i32(p.pw);
        var v = 0.0;
        if (ix >= 0 && ix < i32(p.w)) { v = src[in_base + u32(ix)]; }
        dst[out_base + ox] = v;
    }
}
#endif

#ifdef COL2IM
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = linear_id(wg, nwg, lid, 64u);
    if (t >= p.n) { return; }
    let y = t % p.h;
    let ch = (t / p.h) % p.c;
    let bz = t / (p.h * p.c);
    let l = p.oh * p.ow;
    let rows = p.c * p.kh * p.kw;
    let out_base = t * p.w;
    for (var x = 0u; x < p.w; x++) { dst[out_base + x] = 0.0; }
    for (var ky = 0u; ky < p.kh; ky++) {
        let ty = i32(y + p.ph) - i32(ky);
        if (ty < 0 || (u32(ty) % p.sh) != 0u) { continue; }
        let oy = u32(ty) / p.sh;
        if (oy >= p.oh) { continue; }
        for (var kx = 0u; kx < p.kw; kx++) {
            let col_base = p.in_off + (bz * rows + (ch * p.kh + ky) * p.kw + kx) * l + oy * p.ow;
            for (var x = 0u; x < p.w; x++) {
                let tx = i32(x + p.pw) - i32(kx);
                if (tx < 0 || (u32(tx) % p.sw) != 0u) { continue; }
                let ox = u32(tx) / p.sw;
                if (ox < p.ow) { dst[out_base + x] += src[col_base + ox]; }
            }
        }
    }
}
#endif

// im2col and its adjoint col2im for 2-D convolution (dilation 1), one thread per output element.
// IM2COL: x (B, C, H, W) -> cols (B, C*KH*KW, OH*OW), zero outside the padded image.
// COL2IM: cols (B, C*KH*KW, OH*OW) -> x (B, C, H, W), summing every column entry that reads x.
#include "common/index.wgsl"

struct Params {
    n: u32,         // output elements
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
    let i = linear_id(wg, nwg, lid, 64u);
    if (i >= p.n) { return; }
    let l = p.oh * p.ow;
    let ox = i % p.ow;
    let oy = (i / p.ow) % p.oh;
    let row = (i / l) % (p.c * p.kh * p.kw);
    let bz = i / (l * p.c * p.kh * p.kw);
    let kx = row % p.kw;
    let ky = (row / p.kw) % p.kh;
    let ch = row / (p.kw * p.kh);
    let iy = i32(oy * p.sh + ky) - i32(p.ph);
    let ix = i32(ox * p.sw + kx) - i32(p.pw);
    var v = 0.0;
    if (iy >= 0 && iy < i32(p.h) && ix >= 0 && ix < i32(p.w)) {
        v = src[p.in_off + ((bz * p.c + ch) * p.h + u32(iy)) * p.w + u32(ix)];
    }
    dst[i] = v;
}
#endif

#ifdef COL2IM
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wg, nwg, lid, 64u);
    if (i >= p.n) { return; }
    let x = i % p.w;
    let y = (i / p.w) % p.h;
    let ch = (i / (p.w * p.h)) % p.c;
    let bz = i / (p.w * p.h * p.c);
    let l = p.oh * p.ow;
    let rows = p.c * p.kh * p.kw;
    var acc = 0.0;
    for (var ky = 0u; ky < p.kh; ky++) {
        let ty = i32(y + p.ph) - i32(ky);
        if (ty < 0 || (u32(ty) % p.sh) != 0u) { continue; }
        let oy = u32(ty) / p.sh;
        if (oy >= p.oh) { continue; }
        for (var kx = 0u; kx < p.kw; kx++) {
            let tx = i32(x + p.pw) - i32(kx);
            if (tx < 0 || (u32(tx) % p.sw) != 0u) { continue; }
            let ox = u32(tx) / p.sw;
            if (ox >= p.ow) { continue; }
            let row = (ch * p.kh + ky) * p.kw + kx;
            acc += src[p.in_off + (bz * rows + row) * l + oy * p.ow + ox];
        }
    }
    dst[i] = acc;
}
#endif

// Batched matmul C[z] = A[z] (M x K) @ B[z] (K x N) (+ bias[N] with BIAS), all row-major.
// Batch strides may be 0 (a broadcast operand). One thread computes a register block of C.
// VEC: K % 4 == 0, N % 4 == 0 and vec4-aligned offsets; each thread computes 4 rows x 8 columns,
// reading A as vec4 along K and B as two vec4 along N (lavapipe runs 8 lanes in SIMD, so register
// blocking and vec4 loads pay; workgroup-memory tiling does not). Otherwise a scalar 4 x 4 block.
#include "common/index.wgsl"

struct Params {
    m: u32,
    n: u32,
    k: u32,
    batch: u32,
    a_off: u32,
    b_off: u32,
    a_bs: u32,      // batch stride of A in elements (0 = broadcast)
    b_bs: u32,
    tiles_m: u32,
    tiles_n: u32,
}
@group(0) @binding(0) var<storage, read> p: Params;

#ifdef VEC
@group(0) @binding(1) var<storage, read> a: array<vec4<f32>>;     // (batch?, M, K/4)
@group(0) @binding(2) var<storage, read> b: array<vec4<f32>>;     // (batch?, K, N/4)
#ifdef BIAS
@group(0) @binding(3) var<storage, read> bias: array<vec4<f32>>;  // (N/4)
@group(0) @binding(4) var<storage, read_write> c: array<vec4<f32>>; // (batch, M, N/4)
#else
@group(0) @binding(3) var<storage, read_write> c: array<vec4<f32>>;
#endif

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = linear_id(wg, nwg, lid, 64u);
    let tn = t % p.tiles_n;
    let tm = (t / p.tiles_n) % p.tiles_m;
    let z = t / (p.tiles_n * p.tiles_m);
    if (z >= p.batch) { return; }
    let k4 = p.k / 4u;
    let n4 = p.n / 4u;
    let r0 = tm * 4u;
    let c0 = tn * 2u;
    let c1 = min(c0 + 1u, n4 - 1u);
    let abase = (p.a_off + z * p.a_bs) / 4u;
    let bbase = (p.b_off + z * p.b_bs) / 4u;
    let ar0 = abase + min(r0, p.m - 1u) * k4;
    let ar1 = abase + min(r0 + 1u, p.m - 1u) * k4;
    let ar2 = abase + min(r0 + 2u, p.m - 1u) * k4;
    let ar3 = abase + min(r0 + 3u, p.m - 1u) * k4;
    var acc00 = vec4<f32>(0.0); var acc01 = vec4<f32>(0.0);
    var acc10 = vec4<f32>(0.0); var acc11 = vec4<f32>(0.0);
    var acc20 = vec4<f32>(0.0); var acc21 = vec4<f32>(0.0);
    var acc30 = vec4<f32>(0.0); var acc31 = vec4<f32>(0.0);
    for (var kk = 0u; kk < k4; kk++) {
        let a0 = a[ar0 + kk];
        let a1 = a[ar1 + kk];
        let a2 = a[ar2 + kk];
        let a3 = a[ar3 + kk];
        let brow = bbase + kk * 4u * n4;
        let b00 = b[brow + c0];
        let b01 = b[brow + c1];
        let b10 = b[brow + n4 + c0];
        let b11 = b[brow + n4 + c1];
        let b20 = b[brow + 2u * n4 + c0];
        let b21 = b[brow + 2u * n4 + c1];
        let b30 = b[brow + 3u * n4 + c0];
        let b31 = b[brow + 3u * n4 + c1];
        acc00 += a0.x * b00 + a0.y * b10 + a0.z * b20 + a0.w * b30;
        acc01 += a0.x * b01 + a0.y * b11 + a0.z * b21 + a0.w * b31;
        acc10 += a1.x * b00 + a1.y * b10 + a1.z * b20 + a1.w * b30;
        acc11 += a1.x * b01 + a1.y * b11 + a1.z * b21 + a1.w * b31;
        acc20 += a2.x * b00 + a2.y * b10 + a2.z * b20 + a2.w * b30;
        acc21 += a2.x * b01 + a2.y * b11 + a2.z * b21 + a2.w * b31;
        acc30 += a3.x * b00 + a3.y * b10 + a3.z * b20 + a3.w * b30;
        acc31 += a3.x * b01 + a3.y * b11 + a3.z * b21 + a3.w * b31;
    }
#ifdef BIAS
    let bias0 = bias[c0];
    let bias1 = bias[c1];
    acc00 += bias0; acc10 += bias0; acc20 += bias0; acc30 += bias0;
    acc01 += bias1; acc11 += bias1; acc21 += bias1; acc31 += bias1;
#endif
    let cbase = z * p.m * n4;
    let w1 = c0 + 1u < n4;
    if (r0 < p.m) { c[cbase + r0 * n4 + c0] = acc00; if (w1) { c[cbase + r0 * n4 + c1] = acc01; } }
    if (r0 + 1u < p.m) { c[cbase + (r0 + 1u) * n4 + c0] = acc10; if (w1) { c[cbase + (r0 + 1u) * n4 + c1] = acc11; } }
    if (r0 + 2u < p.m) { c[cbase + (r0 + 2u) * n4 + c0] = acc20; if (w1) { c[cbase + (r0 + 2u) * n4 + c1] = acc21; } }
    if (r0 + 3u < p.m) { c[cbase + (r0 + 3u) * n4 + c0] = acc30; if (w1) { c[cbase + (r0 + 3u) * n4 + c1] = acc31; } }
}
#else
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
#ifdef BIAS
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<f32>;
#else
@group(0) @binding(3) var<storage, read_write> c: array<f32>;
#endif

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = linear_id(wg, nwg, lid, 64u);
    let tn = t % p.tiles_n;
    let tm = (t / p.tiles_n) % p.tiles_m;
    let z = t / (p.tiles_n * p.tiles_m);
    if (z >= p.batch) { return; }
    let r0 = tm * 4u;
    let c0 = tn * 4u;
    let abase = p.a_off + z * p.a_bs;
    let bbase = p.b_off + z * p.b_bs;
    var ar = vec4<u32>(min(r0, p.m - 1u), min(r0 + 1u, p.m - 1u), min(r0 + 2u, p.m - 1u), min(r0 + 3u, p.m - 1u)) * p.k + abase;
    let bc = vec4<u32>(min(c0, p.n - 1u), min(c0 + 1u, p.n - 1u), min(c0 + 2u, p.n - 1u), min(c0 + 3u, p.n - 1u)) + bbase;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    for (var kk = 0u; kk < p.k; kk++) {
        let boff = kk * p.n;
        let bv = vec4<f32>(b[bc.x + boff], b[bc.y + boff], b[bc.z + boff], b[bc.w + boff]);
        acc0 += a[ar.x + kk] * bv;
        acc1 += a[ar.y + kk] * bv;
        acc2 += a[ar.z + kk] * bv;
        acc3 += a[ar.w + kk] * bv;
    }
#ifdef BIAS
    let bb = vec4<f32>(bias[min(c0, p.n - 1u)], bias[min(c0 + 1u, p.n - 1u)], bias[min(c0 + 2u, p.n - 1u)], bias[min(c0 + 3u, p.n - 1u)]);
    acc0 += bb; acc1 += bb; acc2 += bb; acc3 += bb;
#endif
    let cbase = z * p.m * p.n;
    var accs = array<vec4<f32>, 4>(acc0, acc1, acc2, acc3);
    for (var i = 0u; i < 4u; i++) {
        let r = r0 + i;
        if (r >= p.m) { break; }
        for (var j = 0u; j < 4u; j++) {
            if (c0 + j < p.n) { c[cbase + r * p.n + c0 + j] = accs[i][j]; }
        }
    }
}
#endif

// Batched matmul C[z] = A[z] (M x K) @ B[z] (K x N) (+ bias[N] with BIAS), all row-major.
// Batch strides may be 0 (a broadcast operand).
// The epilogue of common/epilogue.wgsl (activation, residual) is applied before C is stored. The
// bindings after A and B are, in order: bias (BIAS), the residual (RES_AT), C (C_AT).
// VEC: K % 4 == 0, N % 4 == 0, vec4-aligned offsets and subgroups of at least 8 lanes. A workgroup of
// 64 computes a 32-row x 512-column tile (narrow N: 64 / CL such tiles of CL x 8 columns), each
// thread 32 rows x 8 columns (R16, on GPUs: 16 rows, half the tile); A rows are loaded once per
// subgroup and shared by subgroupBroadcast. On lavapipe every load a lane issues costs a loop over the
// 8 SIMD lanes while a broadcast is one shuffle, so the kernel is shaped to minimise loads per FMA
// (workgroup-memory tiling does not pay there). Otherwise one thread computes a scalar 4 x 4 block.
// ASTRIDE (with VEC): A is any strided view, element (m, k) at a_off + z a_bs + m a_rs + k a_ks, read
// as scalars (a transposed operand such as x^T in a weight gradient, read in place), and K may be any
// length: the last step of 4 masks the missing k (B rows clamped, A read as 0).
// BT (with VEC): B is stored transposed, (batch?, N, K) row-major with K % 4 == 0 (C = A @ B^T, the
// input gradient g @ W of a linear layer): a lane loads one vec4 along K per column and the four
// k rows of its 8 columns are those loads' components (a register transpose, no extra loads).
// TRANS_B: B is stored transposed, (batch?, N, K) row-major, and C = A @ B^T (the weight gradient
// g @ cols^T of a convolution, attention's q k^T): one thread computes a 4 x 4 block of dot products
// along K, with vec4 loads of both operands when K and the offsets are multiples of 4 (KVEC).
#include "common/index.wgsl"
#include "common/epilogue.wgsl"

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
    a_rs: u32,      // ASTRIDE: element strides of A's rows and along K
    a_ks: u32,
}
@group(0) @binding(0) var<storage, read> params: Params;

#ifdef TRANS_B
#ifdef KVEC
#define ELT vec4<f32>
#else
#define ELT f32
#endif
@group(0) @binding(1) var<storage, read> a: array<ELT>;     // (batch?, M, K)
@group(0) @binding(2) var<storage, read> b: array<ELT>;     // (batch?, N, K)
#ifdef BIAS
@group(0) @binding(3) var<storage, read> bias: array<f32>;  // (N)
#endif
@group(0) @binding(C_AT) var<storage, read_write> c: array<f32>; // (batch, M, N)

fn dot4(x: ELT, y0: ELT, y1: ELT, y2: ELT, y3: ELT) -> vec4<f32> {
#ifdef KVEC
    return vec4<f32>(dot(x, y0), dot(x, y1), dot(x, y2), dot(x, y3));
#else
    return x * vec4<f32>(y0, y1, y2, y3);
#endif
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let t = linear_id(wg, nwg, lid, 64u);
    let tn = t % p.tiles_n;
    let tm = (t / p.tiles_n) % p.tiles_m;
    let z = t / (p.tiles_n * p.tiles_m);
    if (z >= p.batch) { return; }
#ifdef KVEC
    let kl = p.k / 4u;
    let abase = (p.a_off + z * p.a_bs) / 4u;
    let bbase = (p.b_off + z * p.b_bs) / 4u;
#else
    let kl = p.k;
    let abase = p.a_off + z * p.a_bs;
    let bbase = p.b_off + z * p.b_bs;
#endif
    let r0 = tm * 4u;
    let c0 = tn * 4u;
    let ar = vec4<u32>(min(r0, p.m - 1u), min(r0 + 1u, p.m - 1u), min(r0 + 2u, p.m - 1u), min(r0 + 3u, p.m - 1u)) * kl + abase;
    let br = vec4<u32>(min(c0, p.n - 1u), min(c0 + 1u, p.n - 1u), min(c0 + 2u, p.n - 1u), min(c0 + 3u, p.n - 1u)) * kl + bbase;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    for (var kk = 0u; kk < kl; kk++) {
        let b0 = b[br.x + kk];
        let b1 = b[br.y + kk];
        let b2 = b[br.z + kk];
        let b3 = b[br.w + kk];
        acc0 += dot4(a[ar.x + kk], b0, b1, b2, b3);
        acc1 += dot4(a[ar.y + kk], b0, b1, b2, b3);
        acc2 += dot4(a[ar.z + kk], b0, b1, b2, b3);
        acc3 += dot4(a[ar.w + kk], b0, b1, b2, b3);
    }
#ifdef BIAS
    let bb = vec4<f32>(bias[min(c0, p.n - 1u)], bias[min(c0 + 1u, p.n - 1u)], bias[min(c0 + 2u, p.n - 1u)], bias[min(c0 + 3u, p.n - 1u)]);
    acc0 += bb; acc1 += bb; acc2 += bb; acc3 += bb;
#endif
    let cbase = z * p.m * p.n;
    let accs = array<vec4<f32>, 4>(acc0, acc1, acc2, acc3);
    for (var i = 0u; i < 4u; i++) {
        let r = r0 + i;
        if (r >= p.m) { break; }
        for (var j = 0u; j < 4u; j++) {
            let ci = cbase + r * p.n + c0 + j;
            if (c0 + j < p.n) { c[ci] = finish(ci, accs[i][j]); }
        }
    }
}
#else
#ifdef VEC
#ifdef TEX
#ifdef TEX
#ifdef ASTRIDE
// TEX_AT: A^T is stored and fetched by texel columns (see the K loop).
#define TEX_AT 1
#endif
#endif
// TEX: A and B were copied into rgba32float array textures, one layer per batch (one layer for a
// broadcast operand; device::TexOperand): a texel fetch is a SIMD gather on lavapipe, a storage
// load at per-lane addresses a scalar loop. The layers read: `la`, `lb` of main.
@group(0) @binding(1) var ta: texture_2d_array<f32>;              // (batch?, M, K/4 texels)
@group(0) @binding(2) var tb: texture_2d_array<f32>;              // (batch?, K, N/4); BT: (batch?, N, K/4)
#else
#ifdef ASTRIDE
@group(0) @binding(1) var<storage, read> a: array<f32>;           // strided (batch?, M, K)
#else
@group(0) @binding(1) var<storage, read> a: array<vec4<f32>>;     // (batch?, M, K/4)
#endif
@group(0) @binding(2) var<storage, read> b: array<vec4<f32>>;     // (batch?, K, N/4); BT: (batch?, N, K/4)
#endif

// B's vec4 `col` of row `row`: `row` is the row's first vec4 (storage) or its index (TEX).
fn bload(row: u32, col: u32, lb: u32) -> vec4<f32> {
#ifdef TEX
    return textureLoad(tb, vec2<u32>(col, row), lb, 0);
#else
    return b[row + col];
#endif
}
#ifdef BIAS
@group(0) @binding(3) var<storage, read> bias: array<vec4<f32>>;  // (N/4)
#endif
@group(0) @binding(C_AT) var<storage, read_write> c: array<vec4<f32>>; // (batch, M, N/4)

// acc + a.x * b0 + a.y * b1 + a.z * b2 + a.w * b3 as four fused multiply-adds.
fn mac(acc: vec4<f32>, a: vec4<f32>, b0: vec4<f32>, b1: vec4<f32>, b2: vec4<f32>, b3: vec4<f32>) -> vec4<f32> {
    return fma(vec4<f32>(a.w), b3, fma(vec4<f32>(a.z), b2, fma(vec4<f32>(a.y), b1, fma(vec4<f32>(a.x), b0, acc))));
}

// Writes row r, column vec4s c0 and c0 + 1 of C, clipped to M and N/4.
// Accumulator block `i` holds row r0 + i, or with TEX and ASTRIDE row r0 + 4 (i % 8) + i / 8 (lane
// s broadcasts the 4 rows of its texel column, see the loop).
fn put(p: Params, cb: u32, r0: u32, i: u32, c0: u32, n4: u32, v0: vec4<f32>, v1: vec4<f32>) {
#ifdef TEX_AT
    let r = r0 + 4u * (i % 8u) + i / 8u;
#else
    let r = r0 + i;
#endif
    if (r >= p.m) { return; }
    let ci = cb + r * n4 + c0;
    c[ci] = finish4(ci, v0);
    if (c0 + 1u < n4) { c[ci + 1u] = finish4(ci + 1u, v1); }
}

// A[row, 4 kk .. 4 kk + 3]: `row` is the row's first element (ASTRIDE) or vec4 (otherwise), or
// with TEX the row's index (TEX with ASTRIDE fetches A in the loop, see there).
#ifdef ASTRIDE
#ifndef TEX
fn aload(p: Params, row: u32, kk: u32, la: u32) -> vec4<f32> {
    let k0 = kk * 4u;
    let kc = min(vec4<u32>(k0, k0 + 1u, k0 + 2u, k0 + 3u), vec4<u32>(p.k - 1u));
    let v = vec4<f32>(a[row + kc.x * p.a_ks], a[row + kc.y * p.a_ks], a[row + kc.z * p.a_ks], a[row + kc.w * p.a_ks]);
    return select(vec4<f32>(0.0), v, vec4<u32>(k0, k0 + 1u, k0 + 2u, k0 + 3u) < vec4<u32>(p.k));
}
#endif
#else
fn aload(p: Params, row: u32, kk: u32, la: u32) -> vec4<f32> {
#ifdef TEX
    return textureLoad(ta, vec2<u32>(kk, row), la, 0);
#else
    return a[row + kk];
#endif
}
#endif

// RB rows per lane: 32, or 16 with R16 (GPUs: 128 accumulators stay within a 255-register file;
// the 32-row block is for CPU adapters, where registers are memory anyway).
#ifdef R16
#define RB 16u
#else
#define RB 32u
#endif
// A workgroup computes 64 / CL row blocks of RB rows x (CL lanes x 8 columns): CL (a define, 64 unless
// N is narrow, at least the largest subgroup size) column lanes share a row block, so a subgroup
// never spans two. Every lane of a subgroup needs the same 32 A rows: lane s loads rows s, 8 + s, 16 + s, 24 + s (one vec4 along K each) and the others read them
// with subgroupBroadcast, so per 4 k steps a lane issues 4 A loads and 8 B loads for 1024 FMAs.
// Every lane stays alive through the loop (the broadcasts need the whole subgroup).
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32,
        @builtin(subgroup_invocation_id) sid: u32) {
    let p = params;
    let g = linear_group(wg, nwg);
    let tn = g % p.tiles_n;
    let tm = (g / p.tiles_n) % p.tiles_m;
    let z = min(g / (p.tiles_n * p.tiles_m), p.batch - 1u);
    let n4 = p.n / 4u;
    let r0 = (tm * (64u / CL) + lid / CL) * RB;
    let c0 = (tn * CL + lid % CL) * 2u;
    let cl0 = min(c0, n4 - 1u);
    let cl1 = min(c0 + 1u, n4 - 1u);
    let bbase = (p.b_off + z * p.b_bs) / 4u;
#ifdef ASTRIDE
    let k4 = (p.k + 3u) / 4u;
#ifdef TEX
    let abase = 0u;     // rows are texel columns x 4 + component
    let rs = 1u;
#else
    let abase = p.a_off + z * p.a_bs;
    let rs = p.a_rs;
#endif
#else
    let k4 = p.k / 4u;
#ifdef TEX
    let abase = 0u;     // rows are texture rows
    let rs = 1u;
#else
    let abase = (p.a_off + z * p.a_bs) / 4u;
    let rs = k4;
#endif
#endif
    let arow0 = abase + min(r0 + 0u + sid % 8u, p.m - 1u) * rs;
    let arow1 = abase + min(r0 + 8u + sid % 8u, p.m - 1u) * rs;
#ifndef R16
    let arow2 = abase + min(r0 + 16u + sid % 8u, p.m - 1u) * rs;
    let arow3 = abase + min(r0 + 24u + sid % 8u, p.m - 1u) * rs;
#endif
    let klast = p.k - 1u;
    // TEX: the texture layers of this batch (layer 0 of a broadcast operand).
    let la = select(0u, z, p.a_bs != 0u);
    let lb = select(0u, z, p.b_bs != 0u);
#ifdef TEX_AT
    let acol = min(r0 / 4u + sid % 8u, p.m / 4u - 1u);
#endif
#ifdef BT
    // Rows of the stored B^T for the lane's 8 columns (clamped to the last column, never stored).
#ifdef TEX
    let bts = 1u;
    let btb = 0u;
#else
    let bts = k4;
    let btb = bbase;
#endif
    let bt0 = btb + (cl0 * 4u + 0u) * bts; let bt1 = btb + (cl0 * 4u + 1u) * bts;
    let bt2 = btb + (cl0 * 4u + 2u) * bts; let bt3 = btb + (cl0 * 4u + 3u) * bts;
    let bt4 = btb + (cl1 * 4u + 0u) * bts; let bt5 = btb + (cl1 * 4u + 1u) * bts;
    let bt6 = btb + (cl1 * 4u + 2u) * bts; let bt7 = btb + (cl1 * 4u + 3u) * bts;
#endif
    var acc0_0 = vec4<f32>(0.0); var acc0_1 = vec4<f32>(0.0); var acc1_0 = vec4<f32>(0.0); var acc1_1 = vec4<f32>(0.0); var acc2_0 = vec4<f32>(0.0); var acc2_1 = vec4<f32>(0.0); var acc3_0 = vec4<f32>(0.0); var acc3_1 = vec4<f32>(0.0);
    var acc4_0 = vec4<f32>(0.0); var acc4_1 = vec4<f32>(0.0); var acc5_0 = vec4<f32>(0.0); var acc5_1 = vec4<f32>(0.0); var acc6_0 = vec4<f32>(0.0); var acc6_1 = vec4<f32>(0.0); var acc7_0 = vec4<f32>(0.0); var acc7_1 = vec4<f32>(0.0);
    var acc8_0 = vec4<f32>(0.0); var acc8_1 = vec4<f32>(0.0); var acc9_0 = vec4<f32>(0.0); var acc9_1 = vec4<f32>(0.0); var acc10_0 = vec4<f32>(0.0); var acc10_1 = vec4<f32>(0.0); var acc11_0 = vec4<f32>(0.0); var acc11_1 = vec4<f32>(0.0);
    var acc12_0 = vec4<f32>(0.0); var acc12_1 = vec4<f32>(0.0); var acc13_0 = vec4<f32>(0.0); var acc13_1 = vec4<f32>(0.0); var acc14_0 = vec4<f32>(0.0); var acc14_1 = vec4<f32>(0.0); var acc15_0 = vec4<f32>(0.0); var acc15_1 = vec4<f32>(0.0);
#ifndef R16
    var acc16_0 = vec4<f32>(0.0); var acc16_1 = vec4<f32>(0.0); var acc17_0 = vec4<f32>(0.0); var acc17_1 = vec4<f32>(0.0); var acc18_0 = vec4<f32>(0.0); var acc18_1 = vec4<f32>(0.0); var acc19_0 = vec4<f32>(0.0); var acc19_1 = vec4<f32>(0.0);
    var acc20_0 = vec4<f32>(0.0); var acc20_1 = vec4<f32>(0.0); var acc21_0 = vec4<f32>(0.0); var acc21_1 = vec4<f32>(0.0); var acc22_0 = vec4<f32>(0.0); var acc22_1 = vec4<f32>(0.0); var acc23_0 = vec4<f32>(0.0); var acc23_1 = vec4<f32>(0.0);
    var acc24_0 = vec4<f32>(0.0); var acc24_1 = vec4<f32>(0.0); var acc25_0 = vec4<f32>(0.0); var acc25_1 = vec4<f32>(0.0); var acc26_0 = vec4<f32>(0.0); var acc26_1 = vec4<f32>(0.0); var acc27_0 = vec4<f32>(0.0); var acc27_1 = vec4<f32>(0.0);
    var acc28_0 = vec4<f32>(0.0); var acc28_1 = vec4<f32>(0.0); var acc29_0 = vec4<f32>(0.0); var acc29_1 = vec4<f32>(0.0); var acc30_0 = vec4<f32>(0.0); var acc30_1 = vec4<f32>(0.0); var acc31_0 = vec4<f32>(0.0); var acc31_1 = vec4<f32>(0.0);
#endif
    for (var kk = 0u; kk < k4; kk++) {
#ifdef BT
#ifdef TEX
        let t0 = bload(bt0, kk, lb); let t1 = bload(bt1, kk, lb); let t2 = bload(bt2, kk, lb); let t3 = bload(bt3, kk, lb);
        let t4 = bload(bt4, kk, lb); let t5 = bload(bt5, kk, lb); let t6 = bload(bt6, kk, lb); let t7 = bload(bt7, kk, lb);
#else
        let t0 = b[bt0 + kk]; let t1 = b[bt1 + kk]; let t2 = b[bt2 + kk]; let t3 = b[bt3 + kk];
        let t4 = b[bt4 + kk]; let t5 = b[bt5 + kk]; let t6 = b[bt6 + kk]; let t7 = b[bt7 + kk];
#endif
        let b0_0 = vec4<f32>(t0.x, t1.x, t2.x, t3.x); let b0_1 = vec4<f32>(t4.x, t5.x, t6.x, t7.x);
        let b1_0 = vec4<f32>(t0.y, t1.y, t2.y, t3.y); let b1_1 = vec4<f32>(t4.y, t5.y, t6.y, t7.y);
        let b2_0 = vec4<f32>(t0.z, t1.z, t2.z, t3.z); let b2_1 = vec4<f32>(t4.z, t5.z, t6.z, t7.z);
        let b3_0 = vec4<f32>(t0.w, t1.w, t2.w, t3.w); let b3_1 = vec4<f32>(t4.w, t5.w, t6.w, t7.w);
#else
        // B rows 4 kk .. 4 kk + 3 (clamped to the last row in a K tail, where A reads 0).
#ifdef TEX
        let bk = min(vec4<u32>(kk * 4u, kk * 4u + 1u, kk * 4u + 2u, kk * 4u + 3u), vec4<u32>(klast));
#else
        let bk = min(vec4<u32>(kk * 4u, kk * 4u + 1u, kk * 4u + 2u, kk * 4u + 3u), vec4<u32>(klast)) * n4 + bbase;
#endif
        let b0_0 = bload(bk.x, cl0, lb); let b0_1 = bload(bk.x, cl1, lb);
        let b1_0 = bload(bk.y, cl0, lb); let b1_1 = bload(bk.y, cl1, lb);
        let b2_0 = bload(bk.z, cl0, lb); let b2_1 = bload(bk.z, cl1, lb);
        let b3_0 = bload(bk.w, cl0, lb); let b3_1 = bload(bk.w, cl1, lb);
#endif
#ifdef TEX_AT
        // A^T is stored, (K, M) row-major, in a (K, M/4 texels) texture: lane s fetches texel column
        // r0 / 4 + s (rows r0 + 4 s .. r0 + 4 s + 3) at k = 4 kk .. 4 kk + 3, and av_j is row
        // r0 + 4 s + j along those k (K tail: clamped rows, masked to 0).
        let k0 = kk * 4u;
        let kv = vec4<u32>(k0, k0 + 1u, k0 + 2u, k0 + 3u);
        let kc = min(kv, vec4<u32>(klast));
        let tk0 = textureLoad(ta, vec2<u32>(acol, kc.x), la, 0);
        let tk1 = textureLoad(ta, vec2<u32>(acol, kc.y), la, 0);
        let tk2 = textureLoad(ta, vec2<u32>(acol, kc.z), la, 0);
        let tk3 = textureLoad(ta, vec2<u32>(acol, kc.w), la, 0);
        let kin = kv < vec4<u32>(p.k);
        let av0 = select(vec4<f32>(0.0), vec4<f32>(tk0.x, tk1.x, tk2.x, tk3.x), kin);
        let av1 = select(vec4<f32>(0.0), vec4<f32>(tk0.y, tk1.y, tk2.y, tk3.y), kin);
        let av2 = select(vec4<f32>(0.0), vec4<f32>(tk0.z, tk1.z, tk2.z, tk3.z), kin);
        let av3 = select(vec4<f32>(0.0), vec4<f32>(tk0.w, tk1.w, tk2.w, tk3.w), kin);
#else
        let av0 = aload(p, arow0, kk, la);
        let av1 = aload(p, arow1, kk, la);
#ifndef R16
        let av2 = aload(p, arow2, kk, la);
        let av3 = aload(p, arow3, kk, la);
#endif
#endif
        let a0 = subgroupBroadcast(av0, 0u); acc0_0 = mac(acc0_0, a0, b0_0, b1_0, b2_0, b3_0); acc0_1 = mac(acc0_1, a0, b0_1, b1_1, b2_1, b3_1);
        let a1 = subgroupBroadcast(av0, 1u); acc1_0 = mac(acc1_0, a1, b0_0, b1_0, b2_0, b3_0); acc1_1 = mac(acc1_1, a1, b0_1, b1_1, b2_1, b3_1);
        let a2 = subgroupBroadcast(av0, 2u); acc2_0 = mac(acc2_0, a2, b0_0, b1_0, b2_0, b3_0); acc2_1 = mac(acc2_1, a2, b0_1, b1_1, b2_1, b3_1);
        let a3 = subgroupBroadcast(av0, 3u); acc3_0 = mac(acc3_0, a3, b0_0, b1_0, b2_0, b3_0); acc3_1 = mac(acc3_1, a3, b0_1, b1_1, b2_1, b3_1);
        let a4 = subgroupBroadcast(av0, 4u); acc4_0 = mac(acc4_0, a4, b0_0, b1_0, b2_0, b3_0); acc4_1 = mac(acc4_1, a4, b0_1, b1_1, b2_1, b3_1);
        let a5 = subgroupBroadcast(av0, 5u); acc5_0 = mac(acc5_0, a5, b0_0, b1_0, b2_0, b3_0); acc5_1 = mac(acc5_1, a5, b0_1, b1_1, b2_1, b3_1);
        let a6 = subgroupBroadcast(av0, 6u); acc6_0 = mac(acc6_0, a6, b0_0, b1_0, b2_0, b3_0); acc6_1 = mac(acc6_1, a6, b0_1, b1_1, b2_1, b3_1);
        let a7 = subgroupBroadcast(av0, 7u); acc7_0 = mac(acc7_0, a7, b0_0, b1_0, b2_0, b3_0); acc7_1 = mac(acc7_1, a7, b0_1, b1_1, b2_1, b3_1);
        let a8 = subgroupBroadcast(av1, 0u); acc8_0 = mac(acc8_0, a8, b0_0, b1_0, b2_0, b3_0); acc8_1 = mac(acc8_1, a8, b0_1, b1_1, b2_1, b3_1);
        let a9 = subgroupBroadcast(av1, 1u); acc9_0 = mac(acc9_0, a9, b0_0, b1_0, b2_0, b3_0); acc9_1 = mac(acc9_1, a9, b0_1, b1_1, b2_1, b3_1);
        let a10 = subgroupBroadcast(av1, 2u); acc10_0 = mac(acc10_0, a10, b0_0, b1_0, b2_0, b3_0); acc10_1 = mac(acc10_1, a10, b0_1, b1_1, b2_1, b3_1);
        let a11 = subgroupBroadcast(av1, 3u); acc11_0 = mac(acc11_0, a11, b0_0, b1_0, b2_0, b3_0); acc11_1 = mac(acc11_1, a11, b0_1, b1_1, b2_1, b3_1);
        let a12 = subgroupBroadcast(av1, 4u); acc12_0 = mac(acc12_0, a12, b0_0, b1_0, b2_0, b3_0); acc12_1 = mac(acc12_1, a12, b0_1, b1_1, b2_1, b3_1);
        let a13 = subgroupBroadcast(av1, 5u); acc13_0 = mac(acc13_0, a13, b0_0, b1_0, b2_0, b3_0); acc13_1 = mac(acc13_1, a13, b0_1, b1_1, b2_1, b3_1);
        let a14 = subgroupBroadcast(av1, 6u); acc14_0 = mac(acc14_0, a14, b0_0, b1_0, b2_0, b3_0); acc14_1 = mac(acc14_1, a14, b0_1, b1_1, b2_1, b3_1);
        let a15 = subgroupBroadcast(av1, 7u); acc15_0 = mac(acc15_0, a15, b0_0, b1_0, b2_0, b3_0); acc15_1 = mac(acc15_1, a15, b0_1, b1_1, b2_1, b3_1);
#ifndef R16
        let a16 = subgroupBroadcast(av2, 0u); acc16_0 = mac(acc16_0, a16, b0_0, b1_0, b2_0, b3_0); acc16_1 = mac(acc16_1, a16, b0_1, b1_1, b2_1, b3_1);
        let a17 = subgroupBroadcast(av2, 1u); acc17_0 = mac(acc17_0, a17, b0_0, b1_0, b2_0, b3_0); acc17_1 = mac(acc17_1, a17, b0_1, b1_1, b2_1, b3_1);
        let a18 = subgroupBroadcast(av2, 2u); acc18_0 = mac(acc18_0, a18, b0_0, b1_0, b2_0, b3_0); acc18_1 = mac(acc18_1, a18, b0_1, b1_1, b2_1, b3_1);
        let a19 = subgroupBroadcast(av2, 3u); acc19_0 = mac(acc19_0, a19, b0_0, b1_0, b2_0, b3_0); acc19_1 = mac(acc19_1, a19, b0_1, b1_1, b2_1, b3_1);
        let a20 = subgroupBroadcast(av2, 4u); acc20_0 = mac(acc20_0, a20, b0_0, b1_0, b2_0, b3_0); acc20_1 = mac(acc20_1, a20, b0_1, b1_1, b2_1, b3_1);
        let a21 = subgroupBroadcast(av2, 5u); acc21_0 = mac(acc21_0, a21, b0_0, b1_0, b2_0, b3_0); acc21_1 = mac(acc21_1, a21, b0_1, b1_1, b2_1, b3_1);
        let a22 = subgroupBroadcast(av2, 6u); acc22_0 = mac(acc22_0, a22, b0_0, b1_0, b2_0, b3_0); acc22_1 = mac(acc22_1, a22, b0_1, b1_1, b2_1, b3_1);
        let a23 = subgroupBroadcast(av2, 7u); acc23_0 = mac(acc23_0, a23, b0_0, b1_0, b2_0, b3_0); acc23_1 = mac(acc23_1, a23, b0_1, b1_1, b2_1, b3_1);
        let a24 = subgroupBroadcast(av3, 0u); acc24_0 = mac(acc24_0, a24, b0_0, b1_0, b2_0, b3_0); acc24_1 = mac(acc24_1, a24, b0_1, b1_1, b2_1, b3_1);
        let a25 = subgroupBroadcast(av3, 1u); acc25_0 = mac(acc25_0, a25, b0_0, b1_0, b2_0, b3_0); acc25_1 = mac(acc25_1, a25, b0_1, b1_1, b2_1, b3_1);
        let a26 = subgroupBroadcast(av3, 2u); acc26_0 = mac(acc26_0, a26, b0_0, b1_0, b2_0, b3_0); acc26_1 = mac(acc26_1, a26, b0_1, b1_1, b2_1, b3_1);
        let a27 = subgroupBroadcast(av3, 3u); acc27_0 = mac(acc27_0, a27, b0_0, b1_0, b2_0, b3_0); acc27_1 = mac(acc27_1, a27, b0_1, b1_1, b2_1, b3_1);
        let a28 = subgroupBroadcast(av3, 4u); acc28_0 = mac(acc28_0, a28, b0_0, b1_0, b2_0, b3_0); acc28_1 = mac(acc28_1, a28, b0_1, b1_1, b2_1, b3_1);
        let a29 = subgroupBroadcast(av3, 5u); acc29_0 = mac(acc29_0, a29, b0_0, b1_0, b2_0, b3_0); acc29_1 = mac(acc29_1, a29, b0_1, b1_1, b2_1, b3_1);
        let a30 = subgroupBroadcast(av3, 6u); acc30_0 = mac(acc30_0, a30, b0_0, b1_0, b2_0, b3_0); acc30_1 = mac(acc30_1, a30, b0_1, b1_1, b2_1, b3_1);
        let a31 = subgroupBroadcast(av3, 7u); acc31_0 = mac(acc31_0, a31, b0_0, b1_0, b2_0, b3_0); acc31_1 = mac(acc31_1, a31, b0_1, b1_1, b2_1, b3_1);
#endif
    }
#ifdef BIAS
    let bias0 = bias[cl0];
    let bias1 = bias[cl1];
    acc0_0 += bias0; acc0_1 += bias1; acc1_0 += bias0; acc1_1 += bias1; acc2_0 += bias0; acc2_1 += bias1; acc3_0 += bias0; acc3_1 += bias1;
    acc4_0 += bias0; acc4_1 += bias1; acc5_0 += bias0; acc5_1 += bias1; acc6_0 += bias0; acc6_1 += bias1; acc7_0 += bias0; acc7_1 += bias1;
    acc8_0 += bias0; acc8_1 += bias1; acc9_0 += bias0; acc9_1 += bias1; acc10_0 += bias0; acc10_1 += bias1; acc11_0 += bias0; acc11_1 += bias1;
    acc12_0 += bias0; acc12_1 += bias1; acc13_0 += bias0; acc13_1 += bias1; acc14_0 += bias0; acc14_1 += bias1; acc15_0 += bias0; acc15_1 += bias1;
#ifndef R16
    acc16_0 += bias0; acc16_1 += bias1; acc17_0 += bias0; acc17_1 += bias1; acc18_0 += bias0; acc18_1 += bias1; acc19_0 += bias0; acc19_1 += bias1;
    acc20_0 += bias0; acc20_1 += bias1; acc21_0 += bias0; acc21_1 += bias1; acc22_0 += bias0; acc22_1 += bias1; acc23_0 += bias0; acc23_1 += bias1;
    acc24_0 += bias0; acc24_1 += bias1; acc25_0 += bias0; acc25_1 += bias1; acc26_0 += bias0; acc26_1 += bias1; acc27_0 += bias0; acc27_1 += bias1;
    acc28_0 += bias0; acc28_1 += bias1; acc29_0 += bias0; acc29_1 += bias1; acc30_0 += bias0; acc30_1 += bias1; acc31_0 += bias0; acc31_1 += bias1;
#endif
#endif
    if (c0 >= n4 || g >= p.batch * p.tiles_m * p.tiles_n) { return; }
    let cb = z * p.m * n4;
    put(p, cb, r0, 0u, c0, n4, acc0_0, acc0_1); put(p, cb, r0, 1u, c0, n4, acc1_0, acc1_1);
    put(p, cb, r0, 2u, c0, n4, acc2_0, acc2_1); put(p, cb, r0, 3u, c0, n4, acc3_0, acc3_1);
    put(p, cb, r0, 4u, c0, n4, acc4_0, acc4_1); put(p, cb, r0, 5u, c0, n4, acc5_0, acc5_1);
    put(p, cb, r0, 6u, c0, n4, acc6_0, acc6_1); put(p, cb, r0, 7u, c0, n4, acc7_0, acc7_1);
    put(p, cb, r0, 8u, c0, n4, acc8_0, acc8_1); put(p, cb, r0, 9u, c0, n4, acc9_0, acc9_1);
    put(p, cb, r0, 10u, c0, n4, acc10_0, acc10_1); put(p, cb, r0, 11u, c0, n4, acc11_0, acc11_1);
    put(p, cb, r0, 12u, c0, n4, acc12_0, acc12_1); put(p, cb, r0, 13u, c0, n4, acc13_0, acc13_1);
    put(p, cb, r0, 14u, c0, n4, acc14_0, acc14_1); put(p, cb, r0, 15u, c0, n4, acc15_0, acc15_1);
#ifndef R16
    put(p, cb, r0, 16u, c0, n4, acc16_0, acc16_1); put(p, cb, r0, 17u, c0, n4, acc17_0, acc17_1);
    put(p, cb, r0, 18u, c0, n4, acc18_0, acc18_1); put(p, cb, r0, 19u, c0, n4, acc19_0, acc19_1);
    put(p, cb, r0, 20u, c0, n4, acc20_0, acc20_1); put(p, cb, r0, 21u, c0, n4, acc21_0, acc21_1);
    put(p, cb, r0, 22u, c0, n4, acc22_0, acc22_1); put(p, cb, r0, 23u, c0, n4, acc23_0, acc23_1);
    put(p, cb, r0, 24u, c0, n4, acc24_0, acc24_1); put(p, cb, r0, 25u, c0, n4, acc25_0, acc25_1);
    put(p, cb, r0, 26u, c0, n4, acc26_0, acc26_1); put(p, cb, r0, 27u, c0, n4, acc27_0, acc27_1);
    put(p, cb, r0, 28u, c0, n4, acc28_0, acc28_1); put(p, cb, r0, 29u, c0, n4, acc29_0, acc29_1);
    put(p, cb, r0, 30u, c0, n4, acc30_0, acc30_1); put(p, cb, r0, 31u, c0, n4, acc31_0, acc31_1);
#endif
}
#else
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
#ifdef BIAS
@group(0) @binding(3) var<storage, read> bias: array<f32>;
#endif
@group(0) @binding(C_AT) var<storage, read_write> c: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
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
            let ci = cbase + r * p.n + c0 + j;
            if (c0 + j < p.n) { c[ci] = finish(ci, accs[i][j]); }
        }
    }
}
#endif
#endif

// Elementwise kernels over strided inputs, writing a contiguous output of n elements.
// Variants (one per define): UNARY (x -> y), UNARY_GRAD ((x, g) -> g * f'(x)), BINARY ((a, b) -> c),
// WHERE ((mask, a, b) -> c). OP / DOP is the WGSL expression (see ops::UnaryOp::wgsl,
// BinaryOp::wgsl); P0 and P1 are the op's scalar parameters.
// FLAT4: n is a multiple of 4 and each input is one of two broadcast patterns of the output index i,
// described by s_j = (kind, inner, block): kind 1 reads the vec4 at (i / 4) mod (block / 4) (the input
// repeats every `block` elements: contiguous when block = n, a row vector otherwise); kind 0 reads
// the single value at (i / inner) mod block broadcast to the vec4 (a per-channel bias: inner is a
// multiple of 4). Each invocation handles ELEMS_PER_THREAD vec4s with no coordinate decoding.
// Otherwise the strided path decodes an invocation's first coordinates and steps to the next ones
// with `advance` (no divisions); the parameter block is read once per invocation
// (storage loads are the expensive part on lavapipe, see GPU-NOTES.md).
#include "common/index.wgsl"
#include "common/math.wgsl"

// NDIM: the (collapsed) rank, a define so the index loops unroll; the parameter block's ndim otherwise.
#ifndef NDIM
#define NDIM p.ndim
#endif

struct Params {
    n: u32,
    ndim: u32,
    p0: f32,
    p1: f32,
    shape: array<u32, 6>,   // output shape (collapsed)
    s0: array<i32, 6>,      // strides of input 0 (FLAT4: kind, inner, block)
    s1: array<i32, 6>,      // strides of input 1
    s2: array<i32, 6>,      // strides of input 2
    o0: u32,
    o1: u32,
    o2: u32,
    step: array<u32, 6>,    // strided path: the digits of 64 in `shape` (see `advance`)
}
@group(0) @binding(0) var<storage, read> params: Params;

#ifdef FLAT4
#define ELEM vec4<f32>
#else
#define ELEM f32
#endif

#ifdef UNARY
#define NIN 1
fn op(x: f32, P0: f32, P1: f32) -> f32 { return OP; }
#endif
#ifdef UNARY_GRAD
#define NIN 2
fn op(x: f32, g: f32, P0: f32, P1: f32) -> f32 { return g * (DOP); }
#endif
#ifdef BINARY
#define NIN 2
fn op(a: f32, b: f32, P0: f32, P1: f32) -> f32 { return OP; }
#endif
#ifdef WHERE
#define NIN 3
fn op(m: f32, a: f32, b: f32, P0: f32, P1: f32) -> f32 { return select(b, a, m != 0.0); }
#endif

@group(0) @binding(1) var<storage, read> in0: array<ELEM>;
#ifdef UNARY
@group(0) @binding(2) var<storage, read_write> out: array<ELEM>;  // (n)
#else
@group(0) @binding(2) var<storage, read> in1: array<ELEM>;
#ifdef WHERE
@group(0) @binding(3) var<storage, read> in2: array<ELEM>;
@group(0) @binding(4) var<storage, read_write> out: array<ELEM>;
#else
@group(0) @binding(3) var<storage, read_write> out: array<ELEM>;
#endif
#endif

#ifdef FLAT4
// An input's position as digits (c, j) of the vec4 index q in the radix (B, I): j = q mod I and
// c = (q / I) mod B. Kind 1 reads vec4 c (I = 1, B = block / 4), kind 0 the single value c
// (I = inner / 4, B = block) broadcast to the vec4. An invocation divides only for its first
// element and then steps 64 vec4s at a time by digit addition: integer division has no SIMD
// instruction, so on lavapipe it is a scalar loop over the lanes.
struct Pat {
    kind: u32,
    i: u32,
    b: u32,
    dj: u32,   // the digits of 64
    dc: u32,
}

fn pat(s: array<i32, 6>) -> Pat {
    let kind = u32(s[0]);
    let i = select(1u, u32(s[1]) / 4u, kind == 0u);
    let b = select(u32(s[2]) / 4u, u32(s[2]), kind == 0u);
    return Pat(kind, i, b, 64u % i, (64u / i) % b);
}

fn digits(q: u32, t: Pat) -> vec2<u32> {
    return vec2<u32>((q / t.i) % t.b, q % t.i);
}

// The digits of q + 64 (each digit and step is below its radix, so one carry each).
fn next(d: vec2<u32>, t: Pat) -> vec2<u32> {
    let j = d.y + t.dj;
    let carry = select(0u, 1u, j >= t.i);
    let c = d.x + t.dc + carry;
    return vec2<u32>(select(c, c - t.b, c >= t.b), j - carry * t.i);
}

fn ld0(d: vec2<u32>, o: u32, t: Pat) -> vec4<f32> {
    if (t.kind == 0u) {
        let e = o + d.x;
        return vec4<f32>(in0[e / 4u][e % 4u]);
    }
    return in0[o / 4u + d.x];
}
#ifndef UNARY
fn ld1(d: vec2<u32>, o: u32, t: Pat) -> vec4<f32> {
    if (t.kind == 0u) {
        let e = o + d.x;
        return vec4<f32>(in1[e / 4u][e % 4u]);
    }
    return in1[o / 4u + d.x];
}
#endif
#ifdef WHERE
fn ld2(d: vec2<u32>, o: u32, t: Pat) -> vec4<f32> {
    if (t.kind == 0u) {
        let e = o + d.x;
        return vec4<f32>(in2[e / 4u][e % 4u]);
    }
    return in2[o / 4u + d.x];
}
#endif

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let n4 = p.n / 4u;
    let p0 = p.p0;
    let p1 = p.p1;
    let q0 = chunk_id(wg, nwg, lid, 0u);
    let o0 = p.o0;
    let t0 = pat(p.s0);
    var d0 = digits(q0, t0);
#ifndef UNARY
    let o1 = p.o1;
    let t1 = pat(p.s1);
    var d1 = digits(q0, t1);
#endif
#ifdef WHERE
    let o2 = p.o2;
    let t2 = pat(p.s2);
    var d2 = digits(q0, t2);
#endif
    for (var k = 0u; k < ELEMS_PER_THREAD; k++) {
        let q = chunk_id(wg, nwg, lid, k);
        if (q >= n4) { return; }
        let x0 = ld0(d0, o0, t0);
        d0 = next(d0, t0);
#ifdef UNARY
        out[q] = vec4<f32>(op(x0.x, p0, p1), op(x0.y, p0, p1), op(x0.z, p0, p1), op(x0.w, p0, p1));
#endif
#ifdef WHERE
        let x1 = ld1(d1, o1, t1);
        let x2 = ld2(d2, o2, t2);
        d1 = next(d1, t1);
        d2 = next(d2, t2);
        out[q] = vec4<f32>(op(x0.x, x1.x, x2.x, p0, p1), op(x0.y, x1.y, x2.y, p0, p1), op(x0.z, x1.z, x2.z, p0, p1), op(x0.w, x1.w, x2.w, p0, p1));
#else
#ifndef UNARY
        let x1 = ld1(d1, o1, t1);
        d1 = next(d1, t1);
        out[q] = vec4<f32>(op(x0.x, x1.x, p0, p1), op(x0.y, x1.y, p0, p1), op(x0.z, x1.z, p0, p1), op(x0.w, x1.w, p0, p1));
#endif
#endif
    }
}
#else
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let n = p.n;
    let p0 = p.p0;
    let p1 = p.p1;
    let shape = p.shape;
    let s0 = p.s0;
    let o0 = p.o0;
#ifndef UNARY
    let s1 = p.s1;
    let o1 = p.o1;
#endif
#ifdef WHERE
    let s2 = p.s2;
    let o2 = p.o2;
#endif
    let step = p.step;
    var co = coords(chunk_id(wg, nwg, lid, 0u), NDIM, shape);
    for (var k = 0u; k < ELEMS_PER_THREAD; k++) {
        let i = chunk_id(wg, nwg, lid, k);
        if (i >= n) { return; }
        let c = co;
        co = advance(co, step, NDIM, shape);
        let x0 = in0[at(c, NDIM, s0, o0)];
#ifdef UNARY
        out[i] = op(x0, p0, p1);
#endif
#ifdef WHERE
        out[i] = op(x0, in1[at(c, NDIM, s1, o1)], in2[at(c, NDIM, s2, o2)], p0, p1);
#else
#ifndef UNARY
        out[i] = op(x0, in1[at(c, NDIM, s1, o1)], p0, p1);
#endif
#endif
    }
}
#endif

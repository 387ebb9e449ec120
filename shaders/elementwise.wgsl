// Elementwise kernels over strided inputs, writing a contiguous output of n elements.
// Variants (one per define): UNARY (x -> y), UNARY_GRAD ((x, g) -> g * f'(x)), BINARY ((a, b) -> c),
// WHERE ((mask, a, b) -> c). OP is the WGSL expression (see ops::UnaryOp::wgsl, BinaryOp::wgsl);
// P0 and P1 are the op's scalar parameters.
#include "common/index.wgsl"
#include "common/math.wgsl"

struct Params {
    n: u32,
    ndim: u32,
    p0: f32,
    p1: f32,
    shape: array<u32, 6>,   // output shape (collapsed)
    s0: array<i32, 6>,      // strides of input 0
    s1: array<i32, 6>,      // strides of input 1
    s2: array<i32, 6>,      // strides of input 2
    o0: u32,
    o1: u32,
    o2: u32,
}
@group(0) @binding(0) var<storage, read> p: Params;

#define P0 p.p0
#define P1 p.p1

#ifdef UNARY
@group(0) @binding(1) var<storage, read> in0: array<f32>;   // x (strided)
@group(0) @binding(2) var<storage, read_write> out: array<f32>; // (n)
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wg, nwg, lid, 64u);
    if (i >= p.n) { return; }
    let c = coords(i, p.ndim, p.shape);
    let x = in0[at(c, p.ndim, p.s0, p.o0)];
    out[i] = OP;
}
#endif

#ifdef UNARY_GRAD
@group(0) @binding(1) var<storage, read> in0: array<f32>;   // x
@group(0) @binding(2) var<storage, read> in1: array<f32>;   // g
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wg, nwg, lid, 64u);
    if (i >= p.n) { return; }
    let c = coords(i, p.ndim, p.shape);
    let x = in0[at(c, p.ndim, p.s0, p.o0)];
    let g = in1[at(c, p.ndim, p.s1, p.o1)];
    out[i] = g * (DOP);
}
#endif

#ifdef BINARY
@group(0) @binding(1) var<storage, read> in0: array<f32>;   // a
@group(0) @binding(2) var<storage, read> in1: array<f32>;   // b
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wg, nwg, lid, 64u);
    if (i >= p.n) { return; }
    let c = coords(i, p.ndim, p.shape);
    let a = in0[at(c, p.ndim, p.s0, p.o0)];
    let b = in1[at(c, p.ndim, p.s1, p.o1)];
    out[i] = OP;
}
#endif

#ifdef WHERE
@group(0) @binding(1) var<storage, read> in0: array<f32>;   // mask
@group(0) @binding(2) var<storage, read> in1: array<f32>;   // a
@group(0) @binding(3) var<storage, read> in2: array<f32>;   // b
@group(0) @binding(4) var<storage, read_write> out: array<f32>;
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wg, nwg, lid, 64u);
    if (i >= p.n) { return; }
    let c = coords(i, p.ndim, p.shape);
    let m = in0[at(c, p.ndim, p.s0, p.o0)];
    let a = in1[at(c, p.ndim, p.s1, p.o1)];
    let b = in2[at(c, p.ndim, p.s2, p.o2)];
    out[i] = select(b, a, m != 0.0);
}
#endif

// Stores that need no input tensor, or that update one buffer in place.
// FILL: dst (n) <- value (constants are graph nodes, not uploads).
// ACCUMULATE: dst (n) += src[src_off ..] (a leaf's gradient buffer summing one more contribution).
// PACK_F16 / UNPACK_F16: f32 <-> IEEE half pairs in u32 words (saved activations stored at half size).
#include "common/index.wgsl"

struct Params {
    n: u32,
    value: f32,
    src_off: u32,
}
@group(0) @binding(0) var<storage, read> params: Params;

#ifdef FILL
@group(0) @binding(1) var<storage, read_write> dst: array<f32>;   // (n)

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    for (var k = 0u; k < ELEMS_PER_THREAD; k++) {
        let i = chunk_id(wg, nwg, lid, k);
        if (i >= p.n) { return; }
        dst[i] = p.value;
    }
}
#endif

#ifdef ACCUMULATE
@group(0) @binding(1) var<storage, read> src: array<f32>;          // (n), from src_off
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;    // (n)

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    for (var k = 0u; k < ELEMS_PER_THREAD; k++) {
        let i = chunk_id(wg, nwg, lid, k);
        if (i >= p.n) { return; }
        dst[i] = dst[i] + src[p.src_off + i];
    }
}
#endif

#ifdef PACK_F16
// dst (ceil(n / 2)) <- src (n) as IEEE half pairs (WGSL pack2x16float: element 2i in the low half).
@group(0) @binding(1) var<storage, read> src: array<f32>;          // (n), from src_off
@group(0) @binding(2) var<storage, read_write> dst: array<u32>;    // (ceil(n / 2))

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    let pairs = (p.n + 1u) / 2u;
    for (var k = 0u; k < ELEMS_PER_THREAD; k++) {
        let i = chunk_id(wg, nwg, lid, k);
        if (i >= pairs) { return; }
        let hi = select(0.0, src[p.src_off + min(2u * i + 1u, p.n - 1u)], 2u * i + 1u < p.n);
        dst[i] = pack2x16float(vec2<f32>(src[p.src_off + 2u * i], hi));
    }
}
#endif

#ifdef UNPACK_F16
// dst (n) <- the halves of src (ceil(n / 2)).
@group(0) @binding(1) var<storage, read> src: array<u32>;          // (ceil(n / 2))
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;    // (n)

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    for (var k = 0u; k < ELEMS_PER_THREAD; k++) {
        let i = chunk_id(wg, nwg, lid, k);
        if (i >= p.n) { return; }
        dst[i] = unpack2x16float(src[p.src_off + i / 2u])[i % 2u];
    }
}
#endif

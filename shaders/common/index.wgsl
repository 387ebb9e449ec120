// Strided indexing shared by the elementwise, reduce and shape kernels.
// A view is (shape, strides, offset) with up to 6 dimensions; strides are signed (flip).
//
// Every kernel binds its parameter block as `params` and copies it once, as the first statement of
// its entry point (`let p = params;`); helpers take `p` as an argument. Lavapipe loads a storage
// buffer at a lane-uniform address once only outside all control flow: inside a loop or branch each
// of the 8 SIMD lanes loads it on its own, and a parameter read in a kernel's inner loop cost more
// than the arithmetic (tests/shaders_validate.rs checks the rule on every variant).

// Row-major coordinates of linear index `i` in `shape` (the first `ndim` entries are used).
fn coords(i: u32, ndim: u32, shape: array<u32, 6>) -> array<u32, 6> {
    var c = array<u32, 6>(0u, 0u, 0u, 0u, 0u, 0u);
    var rem = i;
    for (var d = i32(ndim) - 1; d >= 0; d--) {
        let n = shape[d];
        c[d] = rem % n;
        rem = rem / n;
    }
    return c;
}

// Coordinates `c` moved forward by a linear distance whose row-major digits in `shape` are `step`:
// a digit-wise addition with carries, no divisions (each digit is below its dimension, so one
// subtraction per digit suffices). Invocations step through their elements 64 apart with it.
fn advance(c: array<u32, 6>, step: array<u32, 6>, ndim: u32, shape: array<u32, 6>) -> array<u32, 6> {
    var r = c;
    var carry = 0u;
    for (var d = i32(ndim) - 1; d >= 0; d--) {
        let v = r[d] + step[d] + carry;
        carry = select(0u, 1u, v >= shape[d]);
        r[d] = v - carry * shape[d];
    }
    return r;
}

// Element offset of coordinates `c` in a view with `strides` and `offset`.
fn at(c: array<u32, 6>, ndim: u32, strides: array<i32, 6>, offset: u32) -> u32 {
    var o = i32(offset);
    for (var d = 0u; d < ndim; d++) {
        o += i32(c[d]) * strides[d];
    }
    return u32(o);
}

// vec4 i of a device::TexLayout::Flat4 texture: texel (i % 16, (i / 16) % 16384) of layer i / 2^18.
fn flat4(t: texture_2d_array<f32>, i: u32) -> vec4<f32> {
    return textureLoad(t, vec2<u32>(i & 15u, (i >> 4u) & 16383u), i >> 18u, 0);
}

// Linear invocation index on the 2-D dispatch grid (see device::grid).
fn linear_id(wg: vec3<u32>, nwg: vec3<u32>, lid: u32, size: u32) -> u32 {
    return (wg.x + wg.y * nwg.x) * size + lid;
}

fn linear_group(wg: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wg.x + wg.y * nwg.x;
}

// Elementwise kernels give each invocation this many elements, 64 apart (lavapipe pays a few
// microseconds per workgroup; on GPUs neighbouring lanes still touch neighbouring elements).
const ELEMS_PER_THREAD: u32 = 8u;

// The k-th element of this invocation on the 2-D grid (see device::grid and exec::groups_elem).
fn chunk_id(wg: vec3<u32>, nwg: vec3<u32>, lid: u32, k: u32) -> u32 {
    return (linear_group(wg, nwg) * ELEMS_PER_THREAD + k) * 64u + lid;
}

// Counter-based random numbers: element i gets a PCG hash of (seed, i), so values do not depend on
// the dispatch shape. UNIFORM: a + (b - a) u; NORMAL: a + b z by Box-Muller over two hashes.
#include "common/index.wgsl"

struct Params {
    n: u32,
    seed_lo: u32,
    seed_hi: u32,
    a: f32,
    b: f32,
}
@group(0) @binding(0) var<storage, read> params: Params;
@group(0) @binding(1) var<storage, read_write> out: array<f32>;

fn pcg(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// Uniform in (0, 1): 24 random bits, centred in their bucket so log() never sees 0.
fn unit(h: u32) -> f32 {
    return (f32(h >> 8u) + 0.5) * (1.0 / 16777216.0);
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = params;
    for (var k = 0u; k < ELEMS_PER_THREAD; k++) {
        let i = chunk_id(wg, nwg, lid, k);
        if (i >= p.n) { return; }
        let h1 = pcg(pcg(i ^ pcg(p.seed_lo)) + p.seed_hi);
    #ifdef NORMAL
        let h2 = pcg(h1 ^ 0x9e3779b9u);
        let z = sqrt(-2.0 * log(unit(h1))) * cos(6.283185307179586 * unit(h2));
        out[i] = p.a + p.b * z;
    #else
        out[i] = p.a + (p.b - p.a) * unit(h1);
    #endif
    }
}

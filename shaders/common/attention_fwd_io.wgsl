// The attention forward's parameters, bindings and row addressing (attention.wgsl and the
// FWD part of attention_tiles.wgsl).
struct Params {
    b: u32,
    nq: u32,
    nk: u32,
    scale: f32,
    heads: u32,
    // Per operand, in vec4s: offset, batch stride, head stride, row stride.
    q_off: u32, q_bs: u32, q_hs: u32, q_rs: u32,
    k_off: u32, k_bs: u32, k_hs: u32, k_rs: u32,
    v_off: u32, v_bs: u32, v_hs: u32, v_rs: u32,
    o_bs: u32, o_hs: u32, o_rs: u32,
    // LSE: where the log-sum-exp of each query goes, in vec4s of the output buffer: the region's
    // start and the vec4s per batch entry (queries padded to a multiple of 16).
    lse_off: u32, lse_rs: u32,
}
@group(0) @binding(0) var<storage, read> params: Params;
#ifdef TEX
// TEX: q, k and v (from their buffers' start, so the offsets hold) were copied into rgba32float
// array textures in the flat layout of device::TexLayout::Flat4 (vec4 i at (i % 16,
// (i / 16) % 16384, layer i / 2^18)): on lavapipe a texel fetch is a SIMD gather where a storage
// load at per-lane addresses loops over the lanes.
@group(0) @binding(1) var tq: texture_2d_array<f32>;
@group(0) @binding(2) var tk: texture_2d_array<f32>;
@group(0) @binding(3) var tv: texture_2d_array<f32>;

fn ql(i: u32) -> vec4<f32> { return flat4(tq, i); }
fn kl(i: u32) -> vec4<f32> { return flat4(tk, i); }
fn vl(i: u32) -> vec4<f32> { return flat4(tv, i); }
#else
@group(0) @binding(1) var<storage, read> q: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> k: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> v: array<vec4<f32>>;

fn ql(i: u32) -> vec4<f32> { return q[i]; }
fn kl(i: u32) -> vec4<f32> { return k[i]; }
fn vl(i: u32) -> vec4<f32> { return v[i]; }
#endif

const NEG: f32 = -3.0e38;

@group(0) @binding(4) var<storage, read_write> o: array<vec4<f32>>;   // (B, Nq, d)

#include "common/attention_rows.wgsl"

fn o_base(p: Params, z: u32) -> u32 { return (z / p.heads) * p.o_bs + (z % p.heads) * p.o_hs; }

// The attention backward's parameters, bindings and row addressing (attention_bwd.wgsl and the
// LSE, GRAD_Q and GRAD_KV parts of attention_tiles.wgsl).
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
    g_off: u32,
    // lse: its offset and row stride in floats (the forward's padded region, or compact).
    lse_off: u32, lse_rs: u32,
}
@group(0) @binding(0) var<storage, read> params: Params;
// LSE binds q and k (1, 2) and its output (3); GRAD_Q and GRAD_KV bind q, k, v, g (1 - 4), lse (5),
// delta (6) and their output (7).
#ifdef TEX
// TEX: the row operands (from their buffers' start, so the offsets hold) copied into rgba32float
// array textures in the flat layout of device::TexLayout::Flat4, as attention.wgsl reads them.
@group(0) @binding(1) var tq: texture_2d_array<f32>;
@group(0) @binding(2) var tk: texture_2d_array<f32>;
fn ql(i: u32) -> vec4<f32> { return flat4(tq, i); }
fn kl(i: u32) -> vec4<f32> { return flat4(tk, i); }
#ifndef LSE
@group(0) @binding(3) var tv: texture_2d_array<f32>;
@group(0) @binding(4) var tg: texture_2d_array<f32>;
fn vl(i: u32) -> vec4<f32> { return flat4(tv, i); }
fn gl(i: u32) -> vec4<f32> { return flat4(tg, i); }
#endif
#else
@group(0) @binding(1) var<storage, read> q: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> k: array<vec4<f32>>;
fn ql(i: u32) -> vec4<f32> { return q[i]; }
fn kl(i: u32) -> vec4<f32> { return k[i]; }
#ifndef LSE
@group(0) @binding(3) var<storage, read> v: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> g: array<vec4<f32>>;
fn vl(i: u32) -> vec4<f32> { return v[i]; }
fn gl(i: u32) -> vec4<f32> { return g[i]; }
#endif
#endif
#ifdef LSE
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
#else
@group(0) @binding(5) var<storage, read> lse: array<f32>;
@group(0) @binding(6) var<storage, read> delta: array<f32>;
@group(0) @binding(7) var<storage, read_write> out: array<vec4<f32>>;
#endif

const NEG: f32 = -3.0e38;

#include "common/attention_rows.wgsl"
fn g_base(p: Params, z: u32) -> u32 { return p.g_off + z * p.nq * D4; }

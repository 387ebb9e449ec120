// Where batch entry z = (zb, zh) of the q, k and v views starts, in vec4s: zb = z / heads and
// zh = z % heads (heads of a fused qkv projection read in place). Needs the Params of
// attention_fwd_io.wgsl or attention_bwd_io.wgsl, which both name these fields.
fn q_base(p: Params, z: u32) -> u32 { return p.q_off + (z / p.heads) * p.q_bs + (z % p.heads) * p.q_hs; }
fn k_base(p: Params, z: u32) -> u32 { return p.k_off + (z / p.heads) * p.k_bs + (z % p.heads) * p.k_hs; }
fn v_base(p: Params, z: u32) -> u32 { return p.v_off + (z / p.heads) * p.v_bs + (z % p.heads) * p.v_hs; }

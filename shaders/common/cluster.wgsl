// Reductions over a cluster of 8 lanes of a subgroup (attention.wgsl's SG path and
// attention_bwd.wgsl): three xor-shuffles, lanes 1, 2 and 4 apart, which stay inside the cluster.
// Included only where subgroups are enabled.
fn cmax(x: f32) -> f32 {
    var y = max(x, subgroupShuffleXor(x, 1u));
    y = max(y, subgroupShuffleXor(y, 2u));
    return max(y, subgroupShuffleXor(y, 4u));
}
fn csum(x: f32) -> f32 {
    var y = x + subgroupShuffleXor(x, 1u);
    y = y + subgroupShuffleXor(y, 2u);
    return y + subgroupShuffleXor(y, 4u);
}

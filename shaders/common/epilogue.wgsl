// The epilogue a product applies to a finished output element (bias already added) before it
// stores it, in this order: an activation (ACT_RELU or ACT_GELU, exact with erf), then RES: the
// element of a residual R of the output's shape (contiguous from element 0) is added. R is bound at
// RES_AT; the host numbers the bindings (ops::epilogue_defines).
#ifdef ACT_GELU
#include "common/math.wgsl"
#endif
#ifdef RES
@group(0) @binding(RES_AT) var<storage, read> res: array<f32>;
#endif

fn finish(i: u32, v: f32) -> f32 {
    var y = v;
#ifdef ACT_RELU
    y = max(y, 0.0);
#endif
#ifdef ACT_GELU
    y = y * phi_cdf(y);
#endif
#ifdef RES
    y += res[i];
#endif
    return y;
}

// `finish` of the vec4 of elements 4 i4 .. 4 i4 + 3.
fn finish4(i4: u32, v: vec4<f32>) -> vec4<f32> {
    let i = 4u * i4;
    return vec4<f32>(finish(i, v.x), finish(i + 1u, v.y), finish(i + 2u, v.z), finish(i + 3u, v.w));
}

// Scalar helpers shared by the elementwise kernels.

// erf by Abramowitz & Stegun 7.1.26 refined: max abs error 1.5e-7 (below f32 resolution near 1).
fn erf_approx(x: f32) -> f32 {
    let s = sign(x);
    let a = abs(x);
    let t = 1.0 / (1.0 + 0.3275911 * a);
    let y = 1.0 - (((((1.061405429 * t - 1.453152027) * t) + 1.421413741) * t - 0.284496736) * t + 0.254829592) * t * exp(-a * a);
    return s * y;
}

// Standard normal CDF and density (exact GELU uses both).
fn phi_cdf(x: f32) -> f32 {
    return 0.5 * (1.0 + erf_approx(x * 0.70710678118654752));
}

fn phi_pdf(x: f32) -> f32 {
    return 0.39894228040143268 * exp(-0.5 * x * x);
}

fn sigmoid(x: f32) -> f32 {
    // Split by sign so exp never overflows.
    if (x >= 0.0) {
        return 1.0 / (1.0 + exp(-x));
    }
    let e = exp(x);
    return e / (1.0 + e);
}

fn tanh_safe(x: f32) -> f32 {
    let e = exp(-2.0 * abs(x));
    return sign(x) * (1.0 - e) / (1.0 + e);
}

// x^p with PyTorch's conventions for negative bases: defined for integer p, NaN otherwise.
fn spow(x: f32, p: f32) -> f32 {
    if (x > 0.0) {
        return exp2(p * log2(x));
    }
    if (x == 0.0) {
        if (p == 0.0) { return 1.0; }
        return select(0.0, bitcast<f32>(0x7f800000u), p < 0.0);
    }
    if (p != floor(p)) {
        return bitcast<f32>(0x7fc00000u);
    }
    let m = exp2(p * log2(-x));
    let odd = abs(p - 2.0 * floor(p * 0.5)) == 1.0;
    return select(m, -m, odd);
}

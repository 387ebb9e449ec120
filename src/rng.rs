//! A small seeded random number generator for data augmentation, sampling and shuffling.
//!
//! xoshiro256** 1.0 (Blackman & Vigna, <https://prng.di.unimi.it/xoshiro256starstar.c>) seeded through
//! SplitMix64 (<https://prng.di.unimi.it/splitmix64.c>), as the authors recommend. The whole state is the four
//! words returned by [`Rng::state`]; no hidden caches (the normal sampler draws fresh uniforms every call), so a
//! training checkpoint that stores the state resumes the exact same stream.
//!
//! Distributions: uniform on [0, 1) with 53 random bits, unbiased integers below `n` (Lemire's multiply-shift
//! with rejection), standard normal (Box-Muller), gamma (Marsaglia & Tsang 2000, with the `U^(1/a)` boost for
//! shape < 1), and Beta / Dirichlet built from gammas.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// SplitMix64's increment (the golden ratio in 64-bit fixed point), from splitmix64.c.
pub(crate) const SPLITMIX_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// 2^-53: maps the top 53 bits of a word onto [0, 1) exactly (xoshiro's recommended double conversion).
const INV_2_POW_53: f64 = 1.0 / (1u64 << 53) as f64;

#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rng {
    s: [u64; 4],
}

/// One step of SplitMix64 (splitmix64.c): advances `x` by the golden-ratio increment and returns
/// the mixed word. The crate's one SplitMix64: it seeds [`Rng`], fresh weights and the synthetic
/// scenes' hashes.
pub(crate) fn splitmix64(x: &mut u64) -> u64 {
    *x = x.wrapping_add(SPLITMIX_GAMMA);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    /// A generator whose stream is fixed by `seed`.
    pub fn new(seed: u64) -> Self {
        let mut x = seed;
        let s = [
            splitmix64(&mut x),
            splitmix64(&mut x),
            splitmix64(&mut x),
            splitmix64(&mut x),
        ];
        Rng { s }
    }

    /// Restores a generator from [`Rng::state`] (e.g. read back from a checkpoint).
    pub fn from_state(state: [u64; 4]) -> Result<Self> {
        if state == [0; 4] {
            return Err(Error::Config(
                "RNG state is all zeros, which xoshiro256** can never reach; the checkpoint's rng field is corrupt"
                    .into(),
            ));
        }
        Ok(Rng { s: state })
    }

    /// The complete state: store it to resume the stream with [`Rng::from_state`].
    pub fn state(&self) -> [u64; 4] {
        self.s
    }

    /// An independent generator for a sub-task (a data worker, one view), seeded from this stream.
    pub fn fork(&mut self) -> Self {
        Rng::new(self.next_u64())
    }

    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform on [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * INV_2_POW_53
    }

    /// `lo + (hi - lo) * U`, numpy's `uniform(low, high)` formula (so `hi < lo` is allowed, as there).
    pub fn uniform_range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform integer in [0, n), unbiased (Lemire 2019, "Fast random integer generation in an interval").
    pub fn below(&mut self, n: u64) -> u64 {
        assert!(n > 0, "Rng::below(0): empty range");
        loop {
            let m = (self.next_u64() as u128) * (n as u128);
            let low = m as u64;
            if low >= n || low >= n.wrapping_neg() % n {
                return (m >> 64) as u64;
            }
        }
    }

    /// Uniform integer in [lo, hi), like numpy's `randint(lo, hi)`.
    pub fn int_range(&mut self, lo: i64, hi: i64) -> i64 {
        assert!(lo < hi, "Rng::int_range({lo}, {hi}): empty range");
        lo + self.below((hi - lo) as u64) as i64
    }

    /// One element, uniformly.
    pub fn choice<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        assert!(!items.is_empty(), "Rng::choice on an empty slice");
        &items[self.below(items.len() as u64) as usize]
    }

    /// Fisher-Yates shuffle in place.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i as u64 + 1) as usize;
            items.swap(i, j);
        }
    }

    /// Standard normal (Box-Muller; the second variate is discarded so that no state hides outside `s`).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // (0, 1]: ln stays finite
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Gamma(shape, 1) by Marsaglia & Tsang (2000), "A simple method for generating gamma variables".
    pub fn gamma(&mut self, shape: f64) -> f64 {
        assert!(
            shape > 0.0 && shape.is_finite(),
            "Rng::gamma: shape {shape} must be positive and finite"
        );
        if shape < 1.0 {
            // Gamma(a) = Gamma(a + 1) * U^(1/a) (Marsaglia & Tsang, section 6).
            let u = 1.0 - self.uniform();
            return self.gamma(shape + 1.0) * u.powf(1.0 / shape);
        }
        let d = shape - 1.0 / 3.0;
        let c = 1.0 / (9.0 * d).sqrt();
        loop {
            let x = self.normal();
            let v = 1.0 + c * x;
            if v <= 0.0 {
                continue;
            }
            let v = v * v * v;
            let u = 1.0 - self.uniform();
            let x2 = x * x;
            if u < 1.0 - 0.0331 * x2 * x2 || u.ln() < 0.5 * x2 + d * (1.0 - v + v.ln()) {
                return d * v;
            }
        }
    }

    /// Beta(a, b) as X / (X + Y) with X ~ Gamma(a), Y ~ Gamma(b).
    pub fn beta(&mut self, a: f64, b: f64) -> f64 {
        let x = self.gamma(a);
        let y = self.gamma(b);
        x / (x + y)
    }

    /// Dirichlet(alpha): normalised independent Gamma(alpha_i) draws; the result sums to 1.
    pub fn dirichlet(&mut self, alpha: &[f64]) -> Vec<f64> {
        assert!(
            !alpha.is_empty(),
            "Rng::dirichlet: no concentration parameters"
        );
        let g: Vec<f64> = alpha.iter().map(|&a| self.gamma(a)).collect();
        let sum: f64 = g.iter().sum();
        assert!(
            sum > 0.0,
            "Rng::dirichlet: all gamma draws underflowed to 0 (alpha {alpha:?} is too small)"
        );
        g.iter().map(|x| x / sum).collect()
    }
}

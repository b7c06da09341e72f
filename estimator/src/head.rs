//! Monte Carlo dropout on the head's hidden layer (the head-only placement).
//!
//! The trunk and `fc1` + ReLU run once in ADF and give a Gaussian hidden layer (μᵢ, σᵢ²),
//! i = 1..H (H = 8192 by default). A sample draws a keep mask zᵢ ∈ {0, 1} and evaluates `fc2`:
//! output k has mean `b_k + s·Σ zᵢ w_kᵢ μᵢ` and variance `s²·Σ zᵢ w_kᵢ² σᵢ²`, with
//! s = 1/(1 − p). The per-unit products `w_kᵢ μᵢ` and `w_kᵢ² σᵢ²` do not depend on the mask,
//! so [`HeadTerms`] computes them once per image and a sample is four masked sums.
//!
//! Randomness: each sample has its own ChaCha8 stream, seeded by one `u64` drawn from the
//! caller's RNG, and turns its 16-bit uniforms uᵢ into the mask zᵢ = [uᵢ ≥ ⌊p·65536⌉]. So the
//! samples can run on the rayon pool and still give the same bytes on any number of threads,
//! and a p sweep from one seed uses the same uniforms for every p (common random numbers).

use crate::adf::{combine_mc, flush_subnormal};
use crate::net::KeepRule;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// The second (output) layer of the head, kept as plain arrays for the per-sample loop.
#[derive(Debug, Clone)]
pub(crate) struct Fc2Host {
    /// `[2][hidden]` row-major.
    pub w: Vec<f32>,
    pub b: [f32; 2],
    pub hidden: usize,
}

impl Fc2Host {
    /// The two weight rows, each `hidden` long.
    pub(crate) fn rows(&self) -> [&[f32]; 2] {
        let (w0, w1) = self.w[..2 * self.hidden].split_at(self.hidden);
        [w0, w1]
    }
}

/// The mask-independent terms of `fc2` on one image's hidden Gaussian.
#[derive(Debug, Clone)]
pub struct HeadTerms {
    /// `w_kᵢ μᵢ` for k = 0, 1.
    a: [Vec<f32>; 2],
    /// `w_kᵢ² σᵢ²` for k = 0, 1.
    c: [Vec<f32>; 2],
    bias: [f32; 2],
    floor: f64,
}

impl HeadTerms {
    /// `hm`, `hv`: the hidden means and variances (length `fc2.hidden`); `floor` is the
    /// variance floor applied to each sample's output variance.
    pub(crate) fn new(fc2: &Fc2Host, hm: &[f32], hv: &[f32], floor: f64) -> Self {
        let h = fc2.hidden;
        debug_assert!(hm.len() == h && hv.len() == h);
        let [w0, w1] = fc2.rows();
        let [mut a0, mut a1, mut c0, mut c1] = std::array::from_fn(|_| vec![0f32; h]);
        kernels::simd::arch().dispatch(Products {
            w: [w0, w1],
            hm,
            hv: Some(hv),
            out: [&mut a0, &mut a1, &mut c0, &mut c1],
        });
        Self::from_products([a0, a1, c0, c1], fc2, floor)
    }

    /// From the products `[w₀μ, w₁μ, w₀²σ², w₁²σ²]` (as [`Products`] makes them).
    pub(crate) fn from_products(p: [Vec<f32>; 4], fc2: &Fc2Host, floor: f64) -> Self {
        let [a0, a1, c0, c1] = p;
        HeadTerms {
            a: [a0, a1],
            c: [c0, c1],
            bias: fc2.b,
            floor,
        }
    }

    pub fn hidden(&self) -> usize {
        self.a[0].len()
    }

    /// (mean, variance) from the masked sums `[Σ zᵢa₀ᵢ, Σ zᵢa₁ᵢ, Σ zᵢc₀ᵢ, Σ zᵢc₁ᵢ]` (as
    /// [`masked_sums`] of [`Self::slices`]) and the keep scale.
    pub(crate) fn output(&self, sums: [f32; 4], scale: f32) -> ([f64; 2], [f64; 2]) {
        let (s, s2) = (scale as f64, (scale as f64) * (scale as f64));
        (
            [
                self.bias[0] as f64 + s * sums[0] as f64,
                self.bias[1] as f64 + s * sums[1] as f64,
            ],
            [
                (s2 * sums[2] as f64).max(self.floor),
                (s2 * sums[3] as f64).max(self.floor),
            ],
        )
    }

    /// The head without dropout: normalised (mean, variance) of the two outputs.
    pub fn full(&self) -> ([f64; 2], [f64; 2]) {
        let sum = |x: &[f32]| -> f32 {
            let mut acc = [0f32; 8];
            let mut it = x.chunks_exact(8);
            for ch in &mut it {
                for l in 0..8 {
                    acc[l] += ch[l];
                }
            }
            acc.iter().sum::<f32>() + it.remainder().iter().sum::<f32>()
        };
        let sums = [
            sum(&self.a[0]),
            sum(&self.a[1]),
            sum(&self.c[0]),
            sum(&self.c[1]),
        ];
        self.output(sums, 1.0)
    }

    /// One sample with the mask drawn from the uniforms `bits` (length [`Self::hidden`]).
    pub fn sample(&self, bits: &[u16], rule: KeepRule) -> ([f64; 2], [f64; 2]) {
        let sums = masked_sums(self.slices(), bits, rule);
        self.output(sums, rule.scale)
    }

    /// The four product vectors `[a₀, a₁, c₀, c₁]`, for [`masked_sums`].
    pub(crate) fn slices(&self) -> [&[f32]; 4] {
        [&self.a[0], &self.a[1], &self.c[0], &self.c[1]]
    }

    /// One sample with the mask drawn from the stream seeded by `seed` (`bits`: scratch of
    /// length [`Self::hidden`]).
    pub fn sample_seeded(
        &self,
        seed: u64,
        rule: KeepRule,
        bits: &mut [u16],
    ) -> ([f64; 2], [f64; 2]) {
        sample_uniforms(seed, bits);
        self.sample(bits, rule)
    }

    /// `n` samples at rate `p` (each from a stream seeded by one draw of `rng`, run on the
    /// rayon pool) combined as in [`combine_mc`]: mean of the sample means and total
    /// variance = mean data variance + variance of the means.
    pub fn mc(&self, rng: &mut ChaCha8Rng, p: f64, n: usize) -> ([f64; 2], [f64; 2]) {
        let rule = KeepRule::new(p);
        let seeds: Vec<u64> = (0..n).map(|_| rng.next_u64()).collect();
        let h = self.hidden();
        let (means, vars): (Vec<[f64; 2]>, Vec<[f64; 2]>) = seeds
            .par_iter()
            .map_init(
                || vec![0u16; h],
                |bits, &seed| self.sample_seeded(seed, rule, bits),
            )
            .unzip();
        combine_mc(&means, &vars)
    }
}

/// The per-unit products of two output rows `w` with one image's hidden Gaussian, in one
/// elementwise pass (vectorised on the best instruction set; the same bits on any): with
/// `hv`, `out` = `[w₀μ, w₁μ, w₀²σ², w₁²σ²]`, each with subnormals flushed (a trained `fc2`
/// has weights whose square is subnormal, and each would cost an assist in every masked
/// sum; they are below 1.2e-38 of any sum here); without, `out[..2]` = `[w₀μ, w₁μ]` as
/// they are.
pub(crate) struct Products<'a, const N: usize> {
    pub w: [&'a [f32]; 2],
    pub hm: &'a [f32],
    pub hv: Option<&'a [f32]>,
    pub out: [&'a mut [f32]; N],
}

impl<const N: usize> pulp::WithSimd for Products<'_, N> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        let h = self.hm.len();
        let [w0, w1] = self.w.map(|w| &w[..h]);
        let hm = self.hm;
        let mut out = self.out;
        match (self.hv, &mut out[..]) {
            (Some(hv), [a0, a1, c0, c1]) => {
                let (hv, a0, a1, c0, c1) = (
                    &hv[..h],
                    &mut a0[..h],
                    &mut a1[..h],
                    &mut c0[..h],
                    &mut c1[..h],
                );
                for i in 0..h {
                    let (w0, w1, m, v) = (w0[i], w1[i], hm[i], hv[i]);
                    a0[i] = flush_subnormal(w0 * m);
                    a1[i] = flush_subnormal(w1 * m);
                    c0[i] = flush_subnormal(w0 * w0 * v);
                    c1[i] = flush_subnormal(w1 * w1 * v);
                }
            }
            (None, [a0, a1, ..]) => {
                let (a0, a1) = (&mut a0[..h], &mut a1[..h]);
                for i in 0..h {
                    a0[i] = w0[i] * hm[i];
                    a1[i] = w1[i] * hm[i];
                }
            }
            _ => unreachable!("Products: four outputs with the variances, two without"),
        }
    }
}

/// Fill `bits` with the 16-bit uniforms of the stream seeded by `seed`.
pub fn sample_uniforms(seed: u64, bits: &mut [u16]) {
    ChaCha8Rng::seed_from_u64(seed).fill(bits);
}

/// `Σᵢ zᵢ xₖᵢ` for each of the `K` vectors `xs[k]`, where zᵢ = 1 if the uniform `bits[i]`
/// keeps unit i under `rule` and 0 otherwise ([`kernels::masked::masked_sums`]; the scale is
/// not applied).
pub(crate) fn masked_sums<const K: usize>(
    xs: [&[f32]; K],
    bits: &[u16],
    rule: KeepRule,
) -> [f32; K] {
    kernels::masked::masked_sums(xs, bits, rule.threshold)
}

#[cfg(test)]
mod tests {
    use crate::net::KeepRule;
    use crate::test_util::{randn, R};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn head_samples_give_the_same_bytes_on_one_and_two_threads() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(24);
        let h = 1000;
        let fc2 = crate::head::Fc2Host {
            w: randn(&mut rng, 2 * h, 0.1),
            b: [0.1, -0.2],
            hidden: h,
        };
        let hm = randn(&mut rng, h, 1.0);
        let hv: Vec<f32> = randn(&mut rng, h, 0.1).iter().map(|z| z * z).collect();
        let terms = crate::head::HeadTerms::new(&fc2, &hm, &hv, 1e-6);
        let run = |threads: usize| -> std::result::Result<_, Box<dyn std::error::Error>> {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()?;
            Ok(pool.install(|| terms.mc(&mut ChaCha8Rng::seed_from_u64(5), 0.3, 13)))
        };
        let (a, b) = (run(1)?, run(2)?);
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        // No dropout: the full head equals the plain dot product.
        let (m, v) = terms.full();
        let want: f64 = 0.1 + (0..h).map(|i| fc2.w[i] as f64 * hm[i] as f64).sum::<f64>();
        let want_v: f64 = (0..h)
            .map(|i| (fc2.w[h + i] as f64).powi(2) * hv[i] as f64)
            .sum();
        assert!((m[0] - want).abs() < 1e-4 && (v[1] - want_v).abs() < 1e-4 * want_v);
        // p = 0 keeps every unit: one sample equals the full head.
        let mut bits = vec![0u16; h];
        crate::head::sample_uniforms(9, &mut bits);
        assert_eq!(terms.sample(&bits, KeepRule::new(0.0)), terms.full());
        Ok(())
    }
}

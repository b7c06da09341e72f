//! Masked sums: the sums over the units a dropout mask keeps, for the Monte Carlo head.

/// `Σᵢ zᵢ xₖᵢ` for each of the `K` vectors `xs[k]`, where zᵢ = 1 if the uniform `bits[i]`
/// is at least `threshold` (the unit is kept) and 0 otherwise (one pass over the mask for all `K` sums; the
/// scale is not applied). Eight partial sums per vector, in a fixed order of additions, so
/// the loop vectorises and the result does not depend on the instruction set: with AVX2
/// (and on an AVX-512 CPU, whose AVX2 this uses: a vector of 16 would change the order),
/// each vector's eight sums are one register and the `K` registers advance together, `K`
/// independent chains of additions; the scalar loop adds in the same order.
pub fn masked_sums<const K: usize>(xs: [&[f32]; K], bits: &[u16], threshold: u32) -> [f32; K] {
    match crate::simd::avx2(crate::simd::arch()) {
        #[cfg(target_arch = "x86_64")]
        Some(v3) => v3.vectorize(|| masked_sums_v3(v3, xs, bits, threshold)),
        _ => masked_sums_impl(xs, bits, threshold),
    }
}

/// [`masked_sums_impl`] on AVX2 with each vector's eight partial sums in one register: the
/// same additions in the same order, the `K` vectors' chains interleaved, and the mask made
/// in registers from eight uniforms at a time. `z·x` is exact (z is 0 or 1), so the fused
/// multiply-add rounds as the addition alone.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn masked_sums_v3<const K: usize>(
    simd: pulp::x86::V3,
    xs: [&[f32]; K],
    bits: &[u16],
    thr: u32,
) -> [f32; K] {
    use core::arch::x86_64::{__m128i, __m256};
    use pulp::{f32x8, Simd};
    let n = xs.iter().map(|x| x.len()).fold(bits.len(), usize::min);
    let xs = xs.map(|x| &x[..n]);
    let mut out = [0f32; K];
    let mut acc = [simd.splat_f32s(0.0); K];
    let whole = n / 8 * 8;
    let one: __m256 = pulp::cast(simd.splat_f32s(1.0));
    // Kept where u ≥ thr, i.e. u > thr − 1 (u < 2¹⁶ and thr ≤ 2¹⁶: no overflow).
    let below = simd.avx._mm256_set1_epi32(thr as i32 - 1);
    for at in (0..whole).step_by(8) {
        let b: [u16; 8] = bits[at..at + 8].try_into().expect("8 uniforms");
        let b32 = simd.avx2._mm256_cvtepu16_epi32(pulp::cast::<_, __m128i>(b));
        let keep = simd.avx2._mm256_cmpgt_epi32(b32, below);
        let zz: f32x8 = pulp::cast(
            simd.avx
                ._mm256_and_ps(simd.avx._mm256_castsi256_ps(keep), one),
        );
        for (acc, x) in acc.iter_mut().zip(&xs) {
            let xx: f32x8 = pulp::cast::<[f32; 8], _>(x[at..at + 8].try_into().expect("8 values"));
            *acc = simd.mul_add_f32s(zz, xx, *acc);
        }
    }
    for i in whole..n {
        let z = if bits[i] as u32 >= thr { 1.0 } else { 0.0 };
        for (o, x) in out.iter_mut().zip(&xs) {
            *o += z * x[i];
        }
    }
    for (o, acc) in out.iter_mut().zip(&acc) {
        *o += pulp::cast::<_, [f32; 8]>(*acc).iter().sum::<f32>();
    }
    out
}

#[inline(always)]
fn masked_sums_impl<const K: usize>(xs: [&[f32]; K], bits: &[u16], thr: u32) -> [f32; K] {
    let n = xs.iter().map(|x| x.len()).fold(bits.len(), usize::min);
    let mut out = [0f32; K];
    // Blocks of 256 units: the 0/1 mask of a block in a small buffer (one simple loop that
    // vectorises), then eight partial sums per vector over the block.
    let mut z = [0f32; 256];
    let mut acc = [[0f32; 8]; K];
    for start in (0..n).step_by(256) {
        let end = (start + 256).min(n);
        let len = end - start;
        for (z, &b) in z[..len].iter_mut().zip(&bits[start..end]) {
            *z = if b as u32 >= thr { 1.0 } else { 0.0 };
        }
        for (k, x) in xs.iter().enumerate() {
            let x = &x[start..end];
            let acc = &mut acc[k];
            let mut zc = z[..len].chunks_exact(8);
            let mut xc = x.chunks_exact(8);
            for (zz, xx) in (&mut zc).zip(&mut xc) {
                for l in 0..8 {
                    acc[l] += zz[l] * xx[l];
                }
            }
            for (zz, xx) in zc.remainder().iter().zip(xc.remainder()) {
                out[k] += zz * xx;
            }
        }
    }
    for k in 0..K {
        out[k] += acc[k].iter().sum::<f32>();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::randn;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The AVX2 masked sums (interleaved chains, the mask made in registers) give the bits
    /// of the scalar loop, for lengths that leave every tail and rates from none to nearly
    /// all dropped.
    #[test]
    fn masked_sums_give_the_same_bits_on_every_instruction_set() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        for h in [1usize, 7, 8, 255, 257, 1001, 8192] {
            let xs: Vec<Vec<f32>> = (0..6).map(|_| randn(&mut rng, h, 1.0)).collect();
            let mut bits = vec![0u16; h];
            ChaCha8Rng::seed_from_u64(h as u64).fill(&mut bits[..]);
            for p in [0.0, 0.11, 0.5, 0.9999] {
                let rule = (p * 65536.0_f64).round() as u32;
                let x6: [&[f32]; 6] = std::array::from_fn(|k| &xs[k][..]);
                let want = masked_sums_impl(x6, &bits, rule).map(f32::to_bits);
                let got = masked_sums(x6, &bits, rule).map(f32::to_bits);
                assert_eq!(got, want, "{h} units, p {p}");
                let x4: [&[f32]; 4] = std::array::from_fn(|k| &xs[k][..]);
                let want4 = masked_sums_impl(x4, &bits, rule).map(f32::to_bits);
                #[cfg(target_arch = "x86_64")]
                if let Some(v3) = pulp::x86::V3::try_new() {
                    let got = v3.vectorize(|| masked_sums_v3(v3, x4, &bits, rule));
                    assert_eq!(got.map(f32::to_bits), want4, "AVX2, {h} units, p {p}");
                }
                // They are the masked sums.
                let exact: f64 = (0..h)
                    .filter(|&i| bits[i] as u32 >= rule)
                    .map(|i| xs[0][i] as f64)
                    .sum();
                let s = f32::from_bits(want[0]) as f64;
                assert!(
                    (s - exact).abs() < 1e-4 * (1.0 + h as f64).sqrt(),
                    "{s} vs {exact}"
                );
            }
        }
    }
}

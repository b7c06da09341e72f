//! Assumed density filtering (Loquercio et al. 2020): every activation is an independent
//! Gaussian per element, carried as a mean tensor and a variance tensor of the same shape.
//!
//! Rules (W weights, b bias, μ mean, σ² variance, ⊙ element-wise product, ∗ convolution):
//! - linear / conv: mean `W∗μ + b`, variance `(W⊙W)∗σ²` (inputs assumed independent);
//! - batch-norm (eval): the affine map `s·x + t` → mean `s·μ + t`, variance `s²·σ²`
//!   (we fold it into the preceding convolution, so it is exact);
//! - ReLU: Gaussian moment matching, α = μ/σ:
//!   `E = μΦ(α) + σφ(α)`, `E[x²] = (μ²+σ²)Φ(α) + μσφ(α)`, variance `E[x²] − E²`;
//! - 2×2 max-pool: Clark's moment matching of the max of two Gaussians, applied pairwise;
//! - average pool over k elements: mean of means, variance `Σσ²/k²`;
//! - residual add: means add, variances add;
//! - dropout with keep mask m (0 or 1/(1−p)): mean `m·μ`, variance `m²·σ²`;
//! - after every nonlinearity the variance is floored at `var_floor`.

use crate::error::Result;
use candle_core::Tensor;

/// `v`, or 0 where it is subnormal (|v| < 1.18e-38). For the inference kernels' variance
/// weights and head products: x86 CPUs take a microcode assist on every vector
/// multiply-add with a subnormal operand, and a trained network has them (the committed
/// model: 10 521 squares of `fc1` weights, 6 134 `fc2_logvar` weights). Measured: the ADF
/// `fc1` pass 0.36 → 0.16 ms at batch 1 and 3.9 → 0.55 ms at batch 13. Next to the sums they
/// enter (variances ≥ the 1e-6 floor, log-variances of order 1) they are far below an ulp.
/// Branch-free (0 < |v| < `f32::MIN_POSITIVE` is subnormal: two compares and a select), so
/// a loop over it vectorises.
#[inline(always)]
pub fn flush_subnormal(v: f32) -> f32 {
    if v.abs() < f32::MIN_POSITIVE && v != 0.0 {
        0.0
    } else {
        v
    }
}

/// A tensor of independent Gaussians.
#[derive(Debug, Clone)]
pub struct Gaussian {
    pub mean: Tensor,
    pub var: Tensor,
}

const INV_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

/// Standard normal density φ(x).
pub fn std_normal_pdf(x: f64) -> f64 {
    INV_SQRT_2PI * (-0.5 * x * x).exp()
}

/// Standard normal CDF Φ(x), via erfc (W. J. Cody's rational approximation as in
/// Numerical Recipes' `erfcc`: fractional error < 1.2e-7 everywhere).
pub fn std_normal_cdf(x: f64) -> f64 {
    0.5 * erfc(-x / std::f64::consts::SQRT_2)
}

fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let r = t
        * (-z * z - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98
                                    + t * (1.488_515_87
                                        + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
            .exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// Mean and variance of ReLU(X) for X ~ N(m, v) (exact moments), variance floored.
pub fn relu_moments(m: f64, v: f64, floor: f64) -> (f64, f64) {
    let v = v.max(0.0);
    let s = v.sqrt();
    if s <= 1e-12 * (1.0 + m.abs()) {
        let (mm, vv) = if m > 0.0 { (m, v) } else { (0.0, 0.0) };
        return (mm, vv.max(floor));
    }
    let a = m / s;
    let cdf = std_normal_cdf(a);
    let pdf = std_normal_pdf(a);
    let e1 = m * cdf + s * pdf;
    let e2 = (m * m + v) * cdf + m * s * pdf;
    (e1.max(0.0), (e2 - e1 * e1).max(floor))
}

/// e^x for x ≤ 0 (clamped below at −80), branch-free so loops over it vectorise:
/// 2^n · 2^f with n = round(x·log2 e), |f| ≤ ½ and a degree-6 Taylor polynomial for 2^f
/// (relative error < 2e-7).
#[inline(always)]
fn exp_neg_f32(x: f32) -> f32 {
    let y = (x * std::f32::consts::LOG2_E).clamp(-115.0, 0.0);
    // Round to nearest with the 1.5·2²³ trick instead of `roundf` (a libm call on baseline
    // x86-64) or an `as i32` cast (saturating, scalarised): both would stop vectorisation.
    const MAGIC: f32 = 12_582_912.0;
    let t = y + MAGIC;
    let f = y - (t - MAGIC);
    let ni = t.to_bits().wrapping_sub(MAGIC.to_bits()) as i32;
    const C: [f32; 6] = [
        std::f32::consts::LN_2,
        0.240_226_5,
        0.055_504_11,
        0.009_618_129,
        0.001_333_355_8,
        0.000_154_035_3,
    ];
    let p = f.mul_add(C[5], C[4]);
    let p = f.mul_add(p, C[3]);
    let p = f.mul_add(p, C[2]);
    let p = f.mul_add(p, C[1]);
    let p = f.mul_add(p, C[0]);
    let p = f.mul_add(p, 1.0);
    let scale = f32::from_bits(((ni + 127) as u32) << 23);
    p * scale
}

/// Whether N(m, v) lies more than 5σ from zero (μ² > 25σ², v ≥ 0). There the moments of
/// ReLU are the limits (identity above, zero below) to within f32 precision: at |μ/σ| = 5
/// the exact mean differs from the limit by 5.3e-8·σ and the variance by 5.5e-7 of σ² (and
/// both errors fall like φ(μ/σ) beyond). False for NaN.
#[inline(always)]
fn saturated(m: f32, v: f32) -> bool {
    m * m > 25.0 * v
}

/// Fast f32 version of [`relu_moments`] for the network's hot loop. Branch-free (selects
/// only, so the loop vectorises): one exponential per element, Φ by Zelen & Severo's
/// polynomial in φ (Abramowitz & Stegun 26.2.17, |error| < 7.5e-8), polynomials by fused
/// multiply-add, and the limits where |μ/σ| > 5 (`saturated`) or σ = 0. The variance is
/// computed in units of σ² as `σ²·[(1+α²)Φ + αφ − (αΦ + φ)²]`.
#[inline(always)]
pub fn relu_moments_f32(m: f32, v: f32, floor: f32) -> (f32, f32) {
    let (a, s) = relu_alpha(m, v);
    let (pdf, upper) = relu_tail(a);
    relu_finish(m, v, a, s, pdf, upper, floor)
}

/// [`relu_moments_f32`]'s first stage: σ = √max(v, 0) (at least 1e-30) and α = μ/σ,
/// clamped to ±6.
#[inline(always)]
fn relu_alpha(m: f32, v: f32) -> (f32, f32) {
    let s = v.max(0.0).sqrt().max(1e-30);
    // An unsaturated element has |α| ≤ 5 (to rounding); the clamp only keeps a saturated
    // one, whose moments are the limits below, from subnormal intermediates (e.g. φ(9)²),
    // on which every vector operation takes a microcode assist.
    ((m / s).clamp(-6.0, 6.0), s)
}

/// [`relu_moments_f32`]'s second stage: φ(α) and 1 − Φ(|α|).
#[inline(always)]
fn relu_tail(a: f32) -> (f32, f32) {
    let pdf = 0.398_942_3 * exp_neg_f32(-0.5 * a * a);
    let z = a.abs();
    let t = 1.0 / (1.0 + 0.231_641_9 * z);
    let poly = t.mul_add(1.330_274_4, -1.821_256);
    let poly = t.mul_add(poly, 1.781_477_9);
    let poly = t.mul_add(poly, -0.356_563_78);
    let poly = t.mul_add(poly, 0.319_381_53);
    let poly = t * poly;
    (pdf, pdf * poly)
}

/// [`relu_moments_f32`]'s last stage: the moments from α, σ, φ(α) and `upper` =
/// 1 − Φ(|α|), or their limits.
#[inline(always)]
fn relu_finish(m: f32, v: f32, a: f32, s: f32, pdf: f32, upper: f32, floor: f32) -> (f32, f32) {
    let v = v.max(0.0);
    let cdf = if a >= 0.0 { 1.0 - upper } else { upper };
    let e1n = a * cdf + pdf; // E[ReLU]/σ
    let e2n = (1.0 + a * a) * cdf + a * pdf; // E[ReLU²]/σ²
    let mean = (s * e1n).max(0.0);
    let var = v * (e2n - e1n * e1n);
    // Limits: far above zero ReLU is the identity, far below it is 0.
    let sat = saturated(m, v);
    let above = sat && m > 0.0;
    let below = sat && m <= 0.0;
    // `m + 0.0` is `m` here (m > 0), but the compiler cannot tell it is the value the
    // slice already holds: with `m` itself, an in-place loop stores the mean only where it
    // changed, as a masked store (VMASKMOVPS), which is slow on AMD Zen (8192 elements on
    // one thread: 33 µs with it, 23 µs without).
    let mean = if above {
        m + 0.0
    } else if below {
        0.0
    } else {
        mean
    };
    let var = if above {
        v
    } else if below {
        0.0
    } else {
        var
    };
    (mean, var.max(floor))
}

/// [`relu_moments_f32`] over slices, in place. Where most inputs lie more than 5σ from zero
/// (a small input variance), the moments are the limits: a first pass flags the other
/// elements, which are gathered; the limits are written everywhere, the full formula runs
/// on the gathered ones as contiguous (vectorised) loops and the results are scattered.
/// Where at least [`DENSE_OPEN`] of them are open, the formula runs over all of them as they
/// lie instead. The output equals `relu_moments_f32` element for element.
#[inline(always)]
fn relu_slice(m: &mut [f32], v: &mut [f32], floor: f32, scratch: &mut ReluScratch) {
    let n = m.len().min(v.len());
    let (m, v) = (&mut m[..n], &mut v[..n]);
    // Every scratch value is written before it is read: they only grow, never zeroed.
    if scratch.open.len() < n {
        scratch.open.resize(n, 0);
    }
    if scratch.idx.len() < n + 8 {
        scratch.idx.resize(n + 8, 0);
    }
    let (open, idx) = (&mut scratch.open[..n], &mut scratch.idx[..n + 8]);
    // Pass 1 (vectorised): a flag per unsaturated element.
    for ((&m, &v), open) in m.iter().zip(v.iter()).zip(open.iter_mut()) {
        *open = !saturated(m, v.max(0.0)) as u8;
    }
    // Mostly open (as in the default network's trunk, ~70 %): the formula over every
    // element as it lies, which gives the limits where they hold, without the gather and
    // scatter.
    let open_count: usize = open.iter().map(|&f| f as usize).sum();
    if open_count * DENSE_OPEN.1 >= n * DENSE_OPEN.0 {
        relu_staged(m, v, floor);
        return;
    }
    // Their indices: eight flags at a time, skipping all-saturated groups, and a
    // branch-free compaction inside the others.
    let mut count = 0usize;
    let mut groups = open.chunks_exact(8);
    for (g, flags) in (&mut groups).enumerate() {
        let word = u64::from_le_bytes(flags.try_into().expect("8 flags"));
        if word == 0 {
            continue;
        }
        for (j, &f) in flags.iter().enumerate() {
            idx[count] = (g * 8 + j) as u32;
            count += f as usize;
        }
    }
    let tail = n - groups.remainder().len();
    for (j, &f) in groups.remainder().iter().enumerate() {
        idx[count] = (tail + j) as u32;
        count += f as usize;
    }
    let idx = &idx[..count];
    if scratch.cm.len() < count {
        scratch.cm.resize(count, 0.0);
        scratch.cv.resize(count, 0.0);
    }
    let (cm, cv) = (&mut scratch.cm[..count], &mut scratch.cv[..count]);
    for ((&i, a), b) in idx.iter().zip(cm.iter_mut()).zip(cv.iter_mut()) {
        (*a, *b) = (m[i as usize], v[i as usize]);
    }
    // The limits everywhere (vectorised; the gathered elements' are overwritten below).
    for (m, v) in m.iter_mut().zip(v.iter_mut()) {
        let vv = v.max(0.0);
        let above = *m > 0.0;
        // `max(m, 0) + 0` is `m` above zero and +0 otherwise (NaN too), as `if above { m }
        // else { 0 }`, but a value the compiler stores in full: from the `if`, it stores
        // only the zeros, as a masked store (see `relu_finish`).
        *v = if above { vv } else { 0.0 }.max(floor);
        *m = m.max(0.0) + 0.0;
    }
    relu_staged(cm, cv, floor);
    for ((&i, &a), &b) in idx.iter().zip(cm.iter()).zip(cv.iter()) {
        m[i as usize] = a;
        v[i as usize] = b;
    }
}

/// [`relu_moments_f32`] over the slices in place, in its three stages one after the other
/// over blocks of [`RELU_BLOCK`] elements (the intermediates in small buffers): the formula
/// in one loop is one long chain of dependent operations per element (two divisions, a
/// square root, two polynomials), more than the CPU can overlap across elements, and
/// three shorter loops keep more elements in flight. The same operations, the same bits.
#[inline(always)]
fn relu_staged(m: &mut [f32], v: &mut [f32], floor: f32) {
    let (mut a, mut s) = ([0f32; RELU_BLOCK], [0f32; RELU_BLOCK]);
    let (mut pdf, mut upper) = ([0f32; RELU_BLOCK], [0f32; RELU_BLOCK]);
    for (m, v) in m.chunks_mut(RELU_BLOCK).zip(v.chunks_mut(RELU_BLOCK)) {
        let n = m.len().min(v.len());
        let (a, s, pdf, upper) = (&mut a[..n], &mut s[..n], &mut pdf[..n], &mut upper[..n]);
        for (((m, v), a), s) in m.iter().zip(v.iter()).zip(a.iter_mut()).zip(s.iter_mut()) {
            (*a, *s) = relu_alpha(*m, *v);
        }
        for ((a, p), u) in a.iter().zip(pdf.iter_mut()).zip(upper.iter_mut()) {
            (*p, *u) = relu_tail(*a);
        }
        let stats = a.iter().zip(s.iter()).zip(pdf.iter().zip(upper.iter()));
        for ((m, v), ((a, s), (p, u))) in m.iter_mut().zip(v.iter_mut()).zip(stats) {
            (*m, *v) = relu_finish(*m, *v, *a, *s, *p, *u, floor);
        }
    }
}

/// Elements per block of [`relu_staged`]' stages.
const RELU_BLOCK: usize = 128;

/// [`relu_slice`] runs the formula over every element when at least this fraction of
/// them is open: measured on the AVX2 EPYC, 8192 elements, dense / gathered 0.95 at a
/// third open, 0.69 at 58 %, 0.51 at 88 % (the gather and scatter cost more than the
/// saturated elements' share of the formula).
const DENSE_OPEN: (usize, usize) = (1, 3);

/// [`relu_slice`]'s flags, indices and gathered inputs, reused from call to call.
#[derive(Default)]
struct ReluScratch {
    open: Vec<u8>,
    idx: Vec<u32>,
    cm: Vec<f32>,
    cv: Vec<f32>,
}

thread_local! {
    /// This thread's [`ReluScratch`] (zeroed allocations per call were about a tenth of
    /// the head-only ADF pass's time).
    static RELU_SCRATCH: std::cell::RefCell<ReluScratch> = std::cell::RefCell::new(ReluScratch::default());
}

/// ADF ReLU of the elementwise Gaussians (`m`, `v`) into (`om`, `ov`), on this thread:
/// [`relu_moments_f32`] element for element.
pub(crate) fn relu_into(m: &[f32], v: &[f32], om: &mut [f32], ov: &mut [f32], floor: f32) {
    let n = m.len().min(v.len()).min(om.len()).min(ov.len());
    om[..n].copy_from_slice(&m[..n]);
    ov[..n].copy_from_slice(&v[..n]);
    relu_in_place(&mut om[..n], &mut ov[..n], floor);
}

/// [`relu_into`] in place: (`m`, `v`) become the moments of their ReLU.
pub(crate) fn relu_in_place(m: &mut [f32], v: &mut [f32], floor: f32) {
    // The scratch is borrowed out here, so the loops themselves stay inside the
    // `#[target_feature]` function (a closure in between is compiled without it).
    RELU_SCRATCH.with(|scratch| {
        kernels::simd::arch().dispatch(ReluSlice {
            m,
            v,
            floor,
            scratch: &mut scratch.borrow_mut(),
        })
    })
}

struct ReluSlice<'a> {
    m: &'a mut [f32],
    v: &'a mut [f32],
    floor: f32,
    scratch: &'a mut ReluScratch,
}

impl pulp::WithSimd for ReluSlice<'_> {
    type Output = ();
    // inline(always) so the loop is compiled inside pulp's `#[target_feature]` wrapper.
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        relu_slice(self.m, self.v, self.floor, self.scratch)
    }
}

/// Mean and variance of max(X1, X2) for independent Gaussians (Clark 1961).
pub fn max_moments(m1: f64, v1: f64, m2: f64, v2: f64) -> (f64, f64) {
    let theta2 = v1.max(0.0) + v2.max(0.0);
    if theta2 <= 1e-24 {
        return if m1 >= m2 { (m1, v1) } else { (m2, v2) };
    }
    let theta = theta2.sqrt();
    let a = (m1 - m2) / theta;
    let c = std_normal_cdf(a);
    let cn = 1.0 - c;
    let p = std_normal_pdf(a);
    let e1 = m1 * c + m2 * cn + theta * p;
    let e2 = (m1 * m1 + v1) * c + (m2 * m2 + v2) * cn + (m1 + m2) * theta * p;
    (e1, (e2 - e1 * e1).max(0.0))
}

fn to_vecs(g: &Gaussian) -> Result<(Vec<f32>, Vec<f32>)> {
    Ok((
        g.mean.flatten_all()?.to_vec1::<f32>()?,
        g.var.flatten_all()?.to_vec1::<f32>()?,
    ))
}

/// ADF ReLU.
pub fn relu(g: &Gaussian, floor: f64) -> Result<Gaussian> {
    let shape = g.mean.shape().clone();
    // One custom op reads both tensors in place and writes `[2, n]` (means, then
    // variances); the two halves are contiguous views of it, so nothing is copied.
    let out = g
        .mean
        .contiguous()?
        .apply_op2_no_bwd(&g.var.contiguous()?, &AdfRelu(floor as f32))?;
    Ok(Gaussian {
        mean: out.narrow(0, 0, 1)?.reshape(shape.clone())?,
        var: out.narrow(0, 1, 1)?.reshape(shape)?,
    })
}

struct AdfRelu(f32);

impl candle_core::CustomOp2 for AdfRelu {
    fn name(&self) -> &'static str {
        "tactile-adf-relu"
    }
    fn cpu_fwd(
        &self,
        s1: &candle_core::CpuStorage,
        l1: &candle_core::Layout,
        s2: &candle_core::CpuStorage,
        l2: &candle_core::Layout,
    ) -> candle_core::Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let m = crate::ops::contiguous_f32(s1, l1, "adf relu: input")?;
        let v = crate::ops::contiguous_f32(s2, l2, "adf relu: input")?;
        if m.len() != v.len() {
            candle_core::bail!("adf relu: mean and variance sizes differ");
        }
        let n = m.len();
        let floor = self.0;
        let mut out = vec![0f32; 2 * n];
        let (om, ov) = out.split_at_mut(n);
        let run =
            |m: &[f32], v: &[f32], om: &mut [f32], ov: &mut [f32]| relu_into(m, v, om, ov, floor);
        // Two halves on the rayon pool when there is enough work to pay for the hand-off.
        if n >= 2048 {
            let h = n / 2;
            let (om1, om2) = om.split_at_mut(h);
            let (ov1, ov2) = ov.split_at_mut(h);
            rayon::join(
                || run(&m[..h], &v[..h], om1, ov1),
                || run(&m[h..], &v[h..], om2, ov2),
            );
        } else {
            run(m, v, om, ov);
        }
        Ok((
            candle_core::CpuStorage::F32(out),
            candle_core::Shape::from((2, n)),
        ))
    }
}

/// ADF 2×2 stride-2 max-pool on `[B, C, H, W]` (H, W even): max of the two rows' pairwise maxima.
pub fn max_pool2x2(g: &Gaussian) -> Result<Gaussian> {
    let (b, c, h, w) = g.mean.dims4()?;
    let (m, v) = to_vecs(g)?;
    let (ho, wo) = (h / 2, w / 2);
    let mut om = vec![0f32; b * c * ho * wo];
    let mut ov = vec![0f32; b * c * ho * wo];
    for bc in 0..b * c {
        let base = bc * h * w;
        for i in 0..ho {
            for j in 0..wo {
                let at = |di: usize, dj: usize| {
                    let k = base + (2 * i + di) * w + 2 * j + dj;
                    (m[k] as f64, v[k] as f64)
                };
                let (a, b2, c2, d) = (at(0, 0), at(0, 1), at(1, 0), at(1, 1));
                let top = max_moments(a.0, a.1, b2.0, b2.1);
                let bot = max_moments(c2.0, c2.1, d.0, d.1);
                let r = max_moments(top.0, top.1, bot.0, bot.1);
                let o = bc * ho * wo + i * wo + j;
                om[o] = r.0 as f32;
                ov[o] = r.1 as f32;
            }
        }
    }
    let dev = g.mean.device();
    Ok(Gaussian {
        mean: Tensor::from_vec(om, (b, c, ho, wo), dev)?,
        var: Tensor::from_vec(ov, (b, c, ho, wo), dev)?,
    })
}

/// ADF convolution with weight `[C_out, C_in, k, k]`, optional bias `[C_out]`.
/// `w2` must be `w ⊙ w` (pass it precomputed to save the square). The reference the
/// tests hold the fused network's convolutions to.
#[cfg(test)]
pub(crate) fn conv2d(
    g: &Gaussian,
    w: &Tensor,
    w2: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    stride: usize,
) -> Result<Gaussian> {
    let mut mean = g.mean.conv2d(w, padding, stride, 1, 1)?;
    if let Some(b) = bias {
        mean = mean.broadcast_add(&b.reshape((1, (), 1, 1))?)?;
    }
    let var = g.var.conv2d(w2, padding, stride, 1, 1)?;
    Ok(Gaussian { mean, var })
}

/// ADF linear layer with weight `[out, in]` on `[B, in]`; `w2 = w ⊙ w` (the tests'
/// reference).
#[cfg(test)]
pub(crate) fn linear(
    g: &Gaussian,
    w: &Tensor,
    w2: &Tensor,
    bias: Option<&Tensor>,
) -> Result<Gaussian> {
    let mut mean = g.mean.matmul(&w.t()?)?;
    if let Some(b) = bias {
        mean = mean.broadcast_add(b)?;
    }
    let var = g.var.matmul(&w2.t()?)?;
    Ok(Gaussian { mean, var })
}

/// ADF global average pool `[B, C, H, W] → [B, C]`.
pub fn global_avg_pool(g: &Gaussian) -> Result<Gaussian> {
    let (_, _, h, w) = g.mean.dims4()?;
    let k = (h * w) as f64;
    Ok(Gaussian {
        mean: g.mean.flatten_from(2)?.mean(2)?,
        var: (g.var.flatten_from(2)?.mean(2)? / k)?,
    })
}

/// ADF residual add.
pub fn add(a: &Gaussian, b: &Gaussian) -> Result<Gaussian> {
    Ok(Gaussian {
        mean: (&a.mean + &b.mean)?,
        var: (&a.var + &b.var)?,
    })
}

/// ADF dropout with a keep mask of the same shape (values 0 or 1/(1−p)).
pub fn dropout(g: &Gaussian, mask: &Tensor) -> Result<Gaussian> {
    Ok(Gaussian {
        mean: g.mean.mul(mask)?,
        var: g.var.mul(&mask.sqr()?)?,
    })
}

/// Combine MC samples of per-sample (mean, data variance): mean of means, and total
/// variance = mean data variance + variance of the means (population variance, 1/n).
pub fn combine_mc(means: &[[f64; 2]], vars: &[[f64; 2]]) -> ([f64; 2], [f64; 2]) {
    let n = means.len().max(1) as f64;
    let mut mu = [0.0; 2];
    let mut dv = [0.0; 2];
    for (m, v) in means.iter().zip(vars) {
        for j in 0..2 {
            mu[j] += m[j] / n;
            dv[j] += v[j] / n;
        }
    }
    let mut mv = [0.0; 2];
    for m in means {
        for j in 0..2 {
            mv[j] += (m[j] - mu[j]).powi(2) / n;
        }
    }
    (mu, [dv[0] + mv[0], dv[1] + mv[1]])
}

#[cfg(test)]
mod tests {
    use crate::adf::{self, combine_mc, Gaussian};
    use crate::test_util::{close, monte_carlo, randn, R};
    use candle_core::{Device, Tensor};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn subnormals_flush_to_zero_and_nothing_else_changes() {
        assert_eq!(adf::flush_subnormal(1e-40).to_bits(), 0);
        assert_eq!(adf::flush_subnormal(-1e-41).to_bits(), 0);
        // The largest and the smallest subnormal.
        assert_eq!(
            adf::flush_subnormal(f32::from_bits(0x007f_ffff)).to_bits(),
            0
        );
        assert_eq!(adf::flush_subnormal(-f32::from_bits(1)).to_bits(), 0);
        for v in [
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
            0.0,
            -0.0,
            f32::INFINITY,
            1.5,
            -3e-30,
            f32::MAX,
        ] {
            assert_eq!(adf::flush_subnormal(v).to_bits(), v.to_bits());
        }
        assert!(adf::flush_subnormal(f32::NAN).is_nan());
    }

    #[test]
    fn adf_linear_matches_monte_carlo() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (din, dout) = (20, 5);
        let m = randn(&mut rng, din, 1.0);
        let v: Vec<f32> = (0..din).map(|_| rng.random_range(0.05..0.5)).collect();
        let w = randn(&mut rng, dout * din, 0.3);
        let b = randn(&mut rng, dout, 0.1);
        let wt = Tensor::from_vec(w.clone(), (dout, din), &Device::Cpu)?;
        let bt = Tensor::from_vec(b.clone(), dout, &Device::Cpu)?;
        let g = Gaussian {
            mean: Tensor::from_vec(m.clone(), (1, din), &Device::Cpu)?,
            var: Tensor::from_vec(v.clone(), (1, din), &Device::Cpu)?,
        };
        let out = adf::linear(&g, &wt, &wt.sqr()?, Some(&bt))?;
        let am = out.mean.flatten_all()?.to_vec1::<f32>()?;
        let av = out.var.flatten_all()?.to_vec1::<f32>()?;
        let (mm, mv) = monte_carlo(&m, &v, 40_000, &mut rng, |x| {
            (0..dout)
                .map(|o| b[o] + (0..din).map(|i| w[o * din + i] * x[i]).sum::<f32>())
                .collect()
        });
        for o in 0..dout {
            // Linear maps are exact: only sampling error (SE of mean ≈ σ/200, of var ≈ 0.7 %·var).
            assert!(
                close(am[o] as f64, mm[o], 0.02, 0.0),
                "mean {o}: {} vs {}",
                am[o],
                mm[o]
            );
            assert!(
                close(av[o] as f64, mv[o], 0.0, 0.05),
                "var {o}: {} vs {}",
                av[o],
                mv[o]
            );
        }
        Ok(())
    }

    #[test]
    fn adf_conv_matches_monte_carlo() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (c, h, co, k) = (2, 5, 3, 3);
        let n = c * h * h;
        let m = randn(&mut rng, n, 1.0);
        let v: Vec<f32> = (0..n).map(|_| rng.random_range(0.05..0.5)).collect();
        let w = Tensor::from_vec(
            randn(&mut rng, co * c * k * k, 0.3),
            (co, c, k, k),
            &Device::Cpu,
        )?;
        let b = Tensor::from_vec(randn(&mut rng, co, 0.1), co, &Device::Cpu)?;
        let g = Gaussian {
            mean: Tensor::from_vec(m.clone(), (1, c, h, h), &Device::Cpu)?,
            var: Tensor::from_vec(v.clone(), (1, c, h, h), &Device::Cpu)?,
        };
        let out = adf::conv2d(&g, &w, &w.sqr()?, Some(&b), 1, 2)?;
        let am = out.mean.flatten_all()?.to_vec1::<f32>()?;
        let av = out.var.flatten_all()?.to_vec1::<f32>()?;
        // Reference: candle's own conv on sampled inputs.
        let (mm, mv) = monte_carlo(&m, &v, 20_000, &mut rng, |x| {
            let xt = Tensor::from_vec(x.to_vec(), (1, c, h, h), &Device::Cpu).unwrap();
            xt.conv2d(&w, 1, 2, 1, 1)
                .unwrap()
                .broadcast_add(&b.reshape((1, co, 1, 1)).unwrap())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        });
        assert_eq!(am.len(), mm.len());
        for i in 0..am.len() {
            assert!(
                close(am[i] as f64, mm[i], 0.02, 0.0),
                "mean {i}: {} vs {}",
                am[i],
                mm[i]
            );
            assert!(
                close(av[i] as f64, mv[i], 0.002, 0.05),
                "var {i}: {} vs {}",
                av[i],
                mv[i]
            );
        }
        Ok(())
    }

    #[test]
    fn adf_relu_matches_monte_carlo() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let m: Vec<f32> = vec![-2.0, -0.5, 0.0, 0.3, 1.0, 3.0, 0.1];
        let v: Vec<f32> = vec![1.0, 0.25, 2.0, 0.04, 1.0, 0.5, 1e-4];
        let g = Gaussian {
            mean: Tensor::from_vec(m.clone(), m.len(), &Device::Cpu)?,
            var: Tensor::from_vec(v.clone(), v.len(), &Device::Cpu)?,
        };
        let out = adf::relu(&g, 0.0)?;
        let am = out.mean.to_vec1::<f32>()?;
        let av = out.var.to_vec1::<f32>()?;
        let (mm, mv) = monte_carlo(&m, &v, 200_000, &mut rng, |x| {
            x.iter().map(|a| a.max(0.0)).collect()
        });
        for i in 0..m.len() {
            // Moment matching is exact for the first two moments; 200k draws: SE ≲ 0.3 % of σ.
            assert!(
                close(am[i] as f64, mm[i], 0.005, 0.01),
                "mean {i}: {} vs {}",
                am[i],
                mm[i]
            );
            assert!(
                close(av[i] as f64, mv[i], 1e-4, 0.02),
                "var {i}: {} vs {}",
                av[i],
                mv[i]
            );
        }
        Ok(())
    }

    #[test]
    fn fast_relu_moments_match_exact_ones() {
        // The f32 hot-loop version against the f64 reference over a grid of μ/σ and scales.
        for &s in &[1e-3f64, 0.1, 1.0, 30.0] {
            for i in -120..=120 {
                let m = s * i as f64 / 10.0;
                let (em, ev) = adf::relu_moments(m, s * s, 0.0);
                let (fm, fv) = adf::relu_moments_f32(m as f32, (s * s) as f32, 0.0);
                assert!(
                    (fm as f64 - em).abs() <= 2e-6 * s + 1e-6 * em.abs(),
                    "mean m={m} s={s}: {fm} vs {em}"
                );
                assert!(
                    (fv as f64 - ev).abs() <= 2e-5 * s * s,
                    "var m={m} s={s}: {fv} vs {ev}"
                );
            }
        }
        // Zero variance: exactly ReLU.
        assert_eq!(adf::relu_moments_f32(0.7, 0.0, 0.0), (0.7, 0.0));
        assert_eq!(adf::relu_moments_f32(-0.7, 0.0, 0.0), (0.0, 0.0));
    }

    #[test]
    fn adf_maxpool_matches_monte_carlo() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let m = randn(&mut rng, 16, 1.0);
        let v: Vec<f32> = (0..16).map(|_| rng.random_range(0.1..0.6)).collect();
        let g = Gaussian {
            mean: Tensor::from_vec(m.clone(), (1, 1, 4, 4), &Device::Cpu)?,
            var: Tensor::from_vec(v.clone(), (1, 1, 4, 4), &Device::Cpu)?,
        };
        let out = adf::max_pool2x2(&g)?;
        let am = out.mean.flatten_all()?.to_vec1::<f32>()?;
        let av = out.var.flatten_all()?.to_vec1::<f32>()?;
        let (mm, mv) = monte_carlo(&m, &v, 100_000, &mut rng, |x| {
            let mut o = Vec::new();
            for i in 0..2 {
                for j in 0..2 {
                    let at = |a: usize, b: usize| x[(2 * i + a) * 4 + 2 * j + b];
                    o.push(at(0, 0).max(at(0, 1)).max(at(1, 0)).max(at(1, 1)));
                }
            }
            o
        });
        for i in 0..4 {
            // Clark's rule re-Gaussianises after each pairwise max: an approximation (≈5 % in var).
            assert!(
                close(am[i] as f64, mm[i], 0.03, 0.03),
                "mean {i}: {} vs {}",
                am[i],
                mm[i]
            );
            assert!(
                close(av[i] as f64, mv[i], 0.01, 0.15),
                "var {i}: {} vs {}",
                av[i],
                mv[i]
            );
        }
        Ok(())
    }

    #[test]
    fn combine_mc_is_mean_data_variance_plus_variance_of_means() {
        let means = [[1.0, -2.0], [3.0, 0.0]];
        let vars = [[0.5, 1.0], [1.5, 3.0]];
        let (m, v) = combine_mc(&means, &vars);
        assert_eq!(m, [2.0, -1.0]);
        // data: (0.5+1.5)/2 = 1, (1+3)/2 = 2; model: ((1-2)²+(3-2)²)/2 = 1, ((-2+1)²+(0+1)²)/2 = 1.
        assert_eq!(v, [2.0, 3.0]);
    }

    #[test]
    fn adf_relu_over_tensors_equals_the_scalar_formula() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        // Odd lengths (remainders), one above the threshold for the two-thread split; a mix of
        // saturated and unsaturated inputs, zero and negative variances, zero means and a NaN;
        // mostly saturated (the gathered second pass) and mostly open (the dense one).
        for &(n, open) in &[(37usize, false), (5001, false), (37, true), (5001, true)] {
            let mut m = randn(&mut rng, n, 1.0);
            let mut v: Vec<f32> = randn(&mut rng, n, 1.0)
                .iter()
                .map(|z| match (open, z.abs() > 0.3) {
                    (false, true) => 1e-4,
                    (false, false) => z * z,
                    (true, _) => z * z + 0.5,
                })
                .collect();
            let opened = m
                .iter()
                .zip(&v)
                .filter(|(m, v)| !adf::saturated(**m, **v))
                .count();
            assert_eq!(opened * 3 >= n, open, "n {n}: {opened} open");
            m[0] = 0.0;
            v[0] = 0.0;
            v[1] = -0.5;
            m[2] = f32::NAN;
            m[3] = 5.0;
            v[3] = 1.0; // exactly 5σ: the full formula
            let g = Gaussian {
                mean: Tensor::from_vec(m.clone(), n, &Device::Cpu)?,
                var: Tensor::from_vec(v.clone(), n, &Device::Cpu)?,
            };
            let out = adf::relu(&g, 1e-6)?;
            let (om, ov) = (out.mean.to_vec1::<f32>()?, out.var.to_vec1::<f32>()?);
            for i in 0..n {
                let (em, ev) = adf::relu_moments_f32(m[i], v[i], 1e-6);
                let same =
                    |a: f32, b: f32| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
                assert!(
                    same(om[i], em) && same(ov[i], ev),
                    "n {n}, element {i}: ({}, {}) vs ({em}, {ev})",
                    om[i],
                    ov[i]
                );
            }
        }
        Ok(())
    }

    #[test]
    fn relu_limits_beyond_five_sigma_are_within_f32_precision() {
        // The fast ReLU takes the limits where |μ/σ| > 5; the exact moments there differ from
        // them by less than 6e-8·σ (mean) and 6e-7·σ² (variance).
        for &a in &[5.0001f64, 5.5, 7.0, 12.0] {
            let (m_hi, v_hi) = adf::relu_moments(a, 1.0, 0.0);
            assert!(
                (m_hi - a).abs() < 6e-8 && (v_hi - 1.0).abs() < 6e-7,
                "α = {a}: {m_hi}, {v_hi}"
            );
            let (m_lo, v_lo) = adf::relu_moments(-a, 1.0, 0.0);
            assert!(
                m_lo.abs() < 6e-8 && v_lo.abs() < 6e-7,
                "α = −{a}: {m_lo}, {v_lo}"
            );
        }
    }
}

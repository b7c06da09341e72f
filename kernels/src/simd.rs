//! The instruction set the kernels run on: the best one the CPU has (AVX-512,
//! AVX2 + FMA, or plain scalar code), chosen at run time, or the one the environment
//! variable `TACTILE_BENCH_SIMD` names (`auto`, `avx512`, `avx2`, `scalar`).
//!
//! Every product in the estimator's training and inference is one of this crate's kernels, and each keeps
//! every output element one fused multiply-add chain in a fixed order: the instruction set
//! changes the speed, not the bits. Forcing `scalar` on a CPU with AVX-512 therefore trains
//! the same model bytes, only slower; that is how the claim is tested
//! (`tests/simd_independence.rs`), and how a user can check it on their own machine.
//!
//! The register blocks of the kernels are a table per instruction set, here:
//! [`block_rows`] (and [`by_block_rows!`](crate::by_block_rows) for the kernels generic over
//! the block height).

use std::sync::OnceLock;

/// A `TACTILE_BENCH_SIMD` value that names no instruction set, or one the CPU lacks.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SimdError {
    /// Not `auto`, `avx512`, `avx2` or `scalar`.
    #[error("invalid TACTILE_BENCH_SIMD = {0}: expected auto, avx512, avx2 or scalar")]
    Unknown(String),
    /// An instruction set this CPU does not have.
    #[error("invalid TACTILE_BENCH_SIMD = {0}: this CPU does not have that instruction set")]
    Missing(&'static str),
}

/// The environment variable that picks the instruction set.
pub const ENV: &str = "TACTILE_BENCH_SIMD";

/// An instruction set the kernels can run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Simd {
    /// The best the CPU has.
    Auto,
    /// AVX-512 (F, VL, DQ, BW, CD).
    Avx512,
    /// AVX2 + FMA.
    Avx2,
    /// Plain scalar code (what the compiler makes of it for the baseline x86-64 target).
    Scalar,
}

impl Simd {
    /// Parse `auto`, `avx512`, `avx2` or `scalar`.
    pub fn parse(s: &str) -> Result<Simd, SimdError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "" | "auto" => Ok(Simd::Auto),
            "avx512" => Ok(Simd::Avx512),
            "avx2" => Ok(Simd::Avx2),
            "scalar" => Ok(Simd::Scalar),
            _ => Err(SimdError::Unknown(s.to_string())),
        }
    }

    /// The `pulp` dispatcher for this choice; an error when the CPU lacks it.
    fn arch(self) -> Result<pulp::Arch, SimdError> {
        let missing = |name: &'static str| SimdError::Missing(name);
        match self {
            Simd::Auto => Ok(pulp::Arch::new()),
            Simd::Scalar => Ok(pulp::Arch::Scalar),
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => pulp::x86::V4::try_new()
                .map(pulp::Arch::V4)
                .ok_or_else(|| missing("avx512")),
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => pulp::x86::V3::try_new()
                .map(pulp::Arch::V3)
                .ok_or_else(|| missing("avx2")),
            #[cfg(not(target_arch = "x86_64"))]
            Simd::Avx512 | Simd::Avx2 => Err(missing(if self == Simd::Avx512 {
                "avx512"
            } else {
                "avx2"
            })),
        }
    }
}

/// The instruction set `TACTILE_BENCH_SIMD` asks for (unset: [`Simd::Auto`]), checked
/// against the CPU: the binary calls this first, so a bad value is an error with its name
/// before any work starts.
pub fn from_env() -> Result<Simd, SimdError> {
    let simd = match std::env::var(ENV) {
        Ok(v) => Simd::parse(&v)?,
        Err(std::env::VarError::NotPresent) => Simd::Auto,
        Err(std::env::VarError::NotUnicode(v)) => Simd::parse(&v.to_string_lossy())?,
    };
    simd.arch()?;
    Ok(simd)
}

/// The dispatcher every kernel runs on: `TACTILE_BENCH_SIMD`'s choice, read once (a value
/// [`from_env`] would reject falls back to the best the CPU has).
pub fn arch() -> pulp::Arch {
    static ARCH: OnceLock<pulp::Arch> = OnceLock::new();
    *ARCH.get_or_init(|| {
        from_env()
            .and_then(Simd::arch)
            .unwrap_or_else(|_| pulp::Arch::new())
    })
}

/// The name of the instruction set the kernels run on, for reports (`avx512`, `avx2`,
/// `scalar`).
pub fn active() -> &'static str {
    match arch() {
        #[cfg(target_arch = "x86_64")]
        pulp::Arch::V4(_) => "avx512",
        #[cfg(target_arch = "x86_64")]
        pulp::Arch::V3(_) => "avx2",
        _ => "scalar",
    }
}

/// Rows per register block of the gemm-family kernels on `arch` (the table, one row per
/// instruction set): 8 with 16-lane vectors (AVX-512), else 6 (AVX2: 6 rows × 2 vectors are
/// 12 of the 16 vector registers; scalar code takes the same shape).
pub fn block_rows(arch: pulp::Arch) -> usize {
    block_rows_for(lanes(arch))
}

/// [`block_rows`] for vectors of `lanes` f32s.
pub const fn block_rows_for(lanes: usize) -> usize {
    if lanes >= 16 {
        8
    } else {
        6
    }
}

/// `f::<S, R>(args)` with `R` the register-block rows of the instruction set `S`
/// ([`block_rows_for`]): each arm names its height as a constant, so the kernel is compiled
/// for it.
#[macro_export]
#[doc(hidden)]
macro_rules! by_block_rows {
    ($f:ident::<$S:ident>($($arg:expr),* $(,)?)) => {
        if $crate::simd::block_rows_for(<$S as pulp::Simd>::F32_LANES) == 8 {
            $f::<$S, 8>($($arg),*)
        } else {
            $f::<$S, 6>($($arg),*)
        }
    };
}

/// The AVX2 + FMA subset of `arch` (an AVX-512 CPU's too), for a kernel written with AVX2
/// intrinsics whose order of additions is that of 8-lane vectors on every CPU; `None` on
/// scalar code.
pub fn avx2(arch: pulp::Arch) -> Option<AvxTwo> {
    match arch {
        #[cfg(target_arch = "x86_64")]
        pulp::Arch::V4(v4) => Some(*v4),
        #[cfg(target_arch = "x86_64")]
        pulp::Arch::V3(v3) => Some(v3),
        _ => None,
    }
}

/// The AVX2 + FMA token ([`avx2`]); a type with no value off x86-64.
#[cfg(target_arch = "x86_64")]
pub type AvxTwo = pulp::x86::V3;
/// The AVX2 + FMA token ([`avx2`]); a type with no value off x86-64.
#[cfg(not(target_arch = "x86_64"))]
pub type AvxTwo = std::convert::Infallible;

/// Every instruction set this CPU has, scalar first (what the bit-identity tests compare).
pub fn available() -> Vec<pulp::Arch> {
    let mut arches = vec![pulp::Arch::Scalar];
    #[cfg(target_arch = "x86_64")]
    {
        if let Some(s) = pulp::x86::V3::try_new() {
            arches.push(pulp::Arch::V3(s));
        }
        if let Some(s) = pulp::x86::V4::try_new() {
            arches.push(pulp::Arch::V4(s));
        }
    }
    arches
}

/// f32 lanes of a vector on `arch` (16 with AVX-512, 8 with AVX2, 1 scalar).
pub fn lanes(arch: pulp::Arch) -> usize {
    struct Lanes;
    impl pulp::WithSimd for Lanes {
        type Output = usize;
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _: S) -> usize {
            S::F32_LANES
        }
    }
    arch.dispatch(Lanes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_four_names_and_rejects_others_by_name() {
        assert_eq!(Simd::parse("auto").unwrap(), Simd::Auto);
        assert_eq!(Simd::parse("AVX512").unwrap(), Simd::Avx512);
        assert_eq!(Simd::parse(" avx2 ").unwrap(), Simd::Avx2);
        assert_eq!(Simd::parse("scalar").unwrap(), Simd::Scalar);
        let e = Simd::parse("sse9").unwrap_err().to_string();
        assert!(
            e.contains("TACTILE_BENCH_SIMD") && e.contains("sse9"),
            "{e}"
        );
        assert!(Simd::Scalar.arch().is_ok());
    }
}

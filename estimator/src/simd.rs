//! The instruction set the crate's kernels run on: the best one the CPU has (AVX-512,
//! AVX2 + FMA, or plain scalar code), chosen at run time, or the one the environment
//! variable `TACTILE_BENCH_SIMD` names (`auto`, `avx512`, `avx2`, `scalar`).
//!
//! Every product in training and inference is one of this crate's kernels, and each keeps
//! every output element one fused multiply-add chain in a fixed order: the instruction set
//! changes the speed, not the bits. Forcing `scalar` on a CPU with AVX-512 therefore trains
//! the same model bytes, only slower; that is how the claim is tested
//! (`tests/simd_independence.rs`), and how a user can check it on their own machine.

use std::sync::OnceLock;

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
    pub fn parse(s: &str) -> crate::Result<Simd> {
        match s.trim().to_ascii_lowercase().as_str() {
            "" | "auto" => Ok(Simd::Auto),
            "avx512" => Ok(Simd::Avx512),
            "avx2" => Ok(Simd::Avx2),
            "scalar" => Ok(Simd::Scalar),
            _ => Err(crate::EstimatorError::invalid(
                "TACTILE_BENCH_SIMD",
                s,
                "expected auto, avx512, avx2 or scalar",
            )),
        }
    }

    /// The `pulp` dispatcher for this choice; an error when the CPU lacks it.
    fn arch(self) -> crate::Result<pulp::Arch> {
        let missing = |name: &str| {
            crate::EstimatorError::invalid(
                "TACTILE_BENCH_SIMD",
                name,
                "this CPU does not have that instruction set",
            )
        };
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
pub fn from_env() -> crate::Result<Simd> {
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
pub(crate) fn arch() -> pulp::Arch {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_four_names_and_rejects_others_by_name() {
        assert_eq!(Simd::parse("auto").unwrap(), Simd::Auto);
        assert_eq!(Simd::parse("AVX512").unwrap(), Simd::Avx512);
        assert_eq!(Simd::parse(" avx2 ").unwrap(), Simd::Avx2);
        assert_eq!(Simd::parse("scalar").unwrap(), Simd::Scalar);
        let e = crate::test_util::err_string(Simd::parse("sse9"));
        assert!(
            e.contains("TACTILE_BENCH_SIMD") && e.contains("sse9"),
            "{e}"
        );
        assert!(Simd::Scalar.arch().is_ok());
    }
}

//! Runtime selection of the instruction-set path every kernel runs on.
//!
//! The path is chosen once per process from what the CPU supports ([`Isa::detect`]), unless the
//! environment variable `FLOWSSC_ISA` forces one (`scalar`, `avx2`, `avx512`, `avx512bf16`).
//! Kernels take the [`Isa`] as an explicit argument, so tests run every available path side by
//! side in one process without global state.

use std::sync::OnceLock;

/// An instruction-set path a kernel can run on, from the portable reference upwards.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Isa {
    /// Portable scalar code: the reference every SIMD path is tested against.
    Scalar,
    /// AVX2 + FMA + F16C (Haswell and later, Zen 1 and later).
    Avx2,
    /// AVX-512 F/BW/DQ/VL (+ F16C) without the bf16 dot-product instructions.
    Avx512,
    /// AVX-512 with `avx512_bf16` (`vdpbf16ps`, `vcvtne2ps2bf16`), e.g. Zen 4, Cooper Lake.
    Avx512Bf16,
}

/// The environment variable that forces a dispatch path.
pub const ISA_ENV: &str = "FLOWSSC_ISA";

/// Why a requested dispatch path cannot be used.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum IsaError {
    /// The name is not one of the known paths.
    #[error(
        "{ISA_ENV}={found:?} is not a dispatch path; expected one of scalar, avx2, avx512, avx512bf16"
    )]
    UnknownName {
        /// The value that was given.
        found: String,
    },
    /// This CPU lacks an instruction set the path needs.
    #[error("dispatch path {requested:?} is not supported by this CPU (best available: {best:?})")]
    Unsupported {
        /// The path that was asked for.
        requested: Isa,
        /// The best path this CPU supports.
        best: Isa,
    },
}

impl Isa {
    /// Every path, from the reference upwards.
    pub const ALL: [Isa; 4] = [Isa::Scalar, Isa::Avx2, Isa::Avx512, Isa::Avx512Bf16];

    /// The best path this CPU supports.
    pub fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            let avx512 = std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512bw")
                && std::arch::is_x86_feature_detected!("avx512dq")
                && std::arch::is_x86_feature_detected!("avx512vl")
                && std::arch::is_x86_feature_detected!("f16c")
                && std::arch::is_x86_feature_detected!("fma");
            if avx512 && std::arch::is_x86_feature_detected!("avx512bf16") {
                return Isa::Avx512Bf16;
            }
            if avx512 {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
                && std::arch::is_x86_feature_detected!("f16c")
            {
                return Isa::Avx2;
            }
        }
        Isa::Scalar
    }

    /// Whether this CPU can run the path.
    pub fn is_supported(self) -> bool {
        self <= Isa::detect()
    }

    /// Every path this CPU can run, from the reference upwards (what tests iterate over).
    pub fn available() -> Vec<Isa> {
        Isa::ALL
            .into_iter()
            .filter(|isa| isa.is_supported())
            .collect()
    }

    /// The path for this process: `FLOWSSC_ISA` when set (and supported), otherwise the best one.
    /// Read once and cached.
    pub fn active() -> Isa {
        static ACTIVE: OnceLock<Isa> = OnceLock::new();
        *ACTIVE.get_or_init(|| match std::env::var(ISA_ENV) {
            Ok(name) => match Isa::parse(&name) {
                Ok(isa) => isa,
                Err(err) => panic!("{err}"),
            },
            Err(_) => Isa::detect(),
        })
    }

    /// Parses a path name and checks that this CPU supports it.
    pub fn parse(name: &str) -> Result<Isa, IsaError> {
        let isa = match name.trim().to_ascii_lowercase().as_str() {
            "scalar" => Isa::Scalar,
            "avx2" => Isa::Avx2,
            "avx512" => Isa::Avx512,
            "avx512bf16" | "avx512_bf16" => Isa::Avx512Bf16,
            _ => {
                return Err(IsaError::UnknownName {
                    found: name.to_string(),
                });
            }
        };
        if !isa.is_supported() {
            return Err(IsaError::Unsupported {
                requested: isa,
                best: Isa::detect(),
            });
        }
        Ok(isa)
    }

    /// The path's name as `FLOWSSC_ISA` spells it.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Scalar => "scalar",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
            Isa::Avx512Bf16 => "avx512bf16",
        }
    }
}

impl std::fmt::Display for Isa {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The CPU's model name as `/proc/cpuinfo` gives it (e.g. "AMD EPYC"), or "unknown": printed
/// with every benchmark so each figure says which machine it came from.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|text| {
            text.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, name)| name.trim().to_owned())
        })
        .filter(|name| !name.is_empty())
        .unwrap_or_else(|| "unknown".to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scalar_is_always_available_and_paths_are_ordered() {
        let available = Isa::available();
        assert_eq!(available[0], Isa::Scalar);
        assert!(available.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(*available.last().unwrap(), Isa::detect());
    }

    #[test]
    fn names_round_trip_and_unknown_names_are_rejected() {
        for isa in Isa::available() {
            assert_eq!(Isa::parse(isa.name()), Ok(isa));
        }
        assert!(matches!(
            Isa::parse("neon"),
            Err(IsaError::UnknownName { .. })
        ));
    }
}

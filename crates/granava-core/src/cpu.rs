//! Whether this processor runs the instructions this build was compiled for.
//!
//! On x86-64 the project builds for x86-64-v3 (`.cargo/config.toml`: AVX2, FMA, BMI1/2 and the
//! rest of that level, on every x86-64 processor since about 2015): the solver's row loops take
//! fewer instructions and the same bits. A build for that level on an older processor would
//! stop at its first such instruction with SIGILL. `check` says so in words instead, before
//! anything else runs, and how to build for the baseline.

/// A feature of the x86-64-v3 level and where `cpuid` reports it: (name, leaf, register, bit).
type Feature = (&'static str, u32, u8, u32);

const ECX: u8 = 1;
const EBX: u8 = 2;

/// x86-64-v3 beyond the baseline: v2 (SSE3, SSSE3, SSE4.1, SSE4.2, POPCNT, CMPXCHG16B,
/// LAHF/SAHF) and v3 (AVX, AVX2, BMI1, BMI2, F16C, FMA, LZCNT, MOVBE, XSAVE).
const V3: [Feature; 16] = [
    ("sse3", 1, ECX, 0),
    ("ssse3", 1, ECX, 9),
    ("fma", 1, ECX, 12),
    ("cmpxchg16b", 1, ECX, 13),
    ("sse4.1", 1, ECX, 19),
    ("sse4.2", 1, ECX, 20),
    ("movbe", 1, ECX, 22),
    ("popcnt", 1, ECX, 23),
    ("xsave", 1, ECX, 26),
    ("avx", 1, ECX, 28),
    ("f16c", 1, ECX, 29),
    ("bmi1", 7, EBX, 3),
    ("avx2", 7, EBX, 5),
    ("bmi2", 7, EBX, 8),
    ("lahf-sahf", 0x8000_0001, ECX, 0),
    ("lzcnt", 0x8000_0001, ECX, 5),
];

/// What `cpuid` and `xgetbv` told: (ECX, EBX) of leaves 1, 7 and 0x8000_0001 (zeros for a
/// leaf the processor lacks), and XCR0 (0 where the OS has not enabled XSAVE: no AVX state).
#[derive(Clone, Copy, Debug, Default)]
pub struct Report {
    pub leaf1: (u32, u32),
    pub leaf7: (u32, u32),
    pub ext1: (u32, u32),
    pub xcr0: u64,
}

/// The x86-64-v3 features `r` lacks, in `V3`'s order; "os-avx-state" where the operating
/// system does not save the AVX registers (XCR0 bits 1 and 2), without which AVX faults too.
pub fn missing(r: &Report) -> Vec<&'static str> {
    let mut out: Vec<&'static str> = V3
        .iter()
        .filter(|&&(_, leaf, reg, bit)| {
            let (ecx, ebx) = match leaf {
                1 => r.leaf1,
                7 => r.leaf7,
                _ => r.ext1,
            };
            let word = if reg == ECX { ecx } else { ebx };
            word >> bit & 1 == 0
        })
        .map(|f| f.0)
        .collect();
    if r.xcr0 & 0b110 != 0b110 {
        out.push("os-avx-state");
    }
    out
}

/// This processor's `Report`.
#[cfg(target_arch = "x86_64")]
pub fn report() -> Report {
    use std::arch::x86_64::{__cpuid, __cpuid_count, _xgetbv};
    // SAFETY: `cpuid` exists on every x86-64 processor; leaves above the maximum it reports
    // are not asked. `xgetbv` is executed only where leaf 1 reports OSXSAVE (ECX bit 27), the
    // condition under which the instruction exists and XCR0 is readable.
    #[allow(unused_unsafe)]
    unsafe {
        let max = __cpuid(0).eax;
        let max_ext = __cpuid(0x8000_0000).eax;
        let pair = |r: std::arch::x86_64::CpuidResult| (r.ecx, r.ebx);
        let leaf1 = if max >= 1 { pair(__cpuid(1)) } else { (0, 0) };
        let leaf7 = if max >= 7 {
            pair(__cpuid_count(7, 0))
        } else {
            (0, 0)
        };
        let ext1 = if max_ext >= 0x8000_0001 {
            pair(__cpuid(0x8000_0001))
        } else {
            (0, 0)
        };
        let xcr0 = if leaf1.0 >> 27 & 1 == 1 {
            _xgetbv(0)
        } else {
            0
        };
        Report {
            leaf1,
            leaf7,
            ext1,
            xcr0,
        }
    }
}

/// `Err` with the message for the user where this build needs x86-64-v3 and the processor
/// lacks part of it; `Ok` otherwise (and on every build for another level or architecture).
///
/// Called first thing in `main`: only code of the baseline's instructions may run before it,
/// which is why the message is one static string.
#[inline(never)]
pub fn check() -> Result<(), &'static str> {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    if !missing(&report()).is_empty() {
        return Err(
            "granava: this build is for x86-64-v3 processors (AVX2, FMA, BMI2: x86-64 \
             processors since about 2015), and this one lacks part of that level. Build for \
             the x86-64 baseline instead (the same results, slower): \
             RUSTFLAGS=\"\" cargo build --release\n",
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A report with every feature of `V3` and the AVX state enabled.
    fn full() -> Report {
        let mut r = Report {
            xcr0: 0b111,
            ..Report::default()
        };
        for f in &V3 {
            *word(&mut r, f) |= 1 << f.3;
        }
        r
    }

    /// The register of `r` that reports feature `f`.
    fn word<'a>(r: &'a mut Report, f: &Feature) -> &'a mut u32 {
        let slot = match f.1 {
            1 => &mut r.leaf1,
            7 => &mut r.leaf7,
            _ => &mut r.ext1,
        };
        if f.2 == ECX { &mut slot.0 } else { &mut slot.1 }
    }

    #[test]
    fn a_report_names_exactly_the_features_it_lacks() {
        assert!(missing(&full()).is_empty());
        // Each feature cleared alone is the one named.
        for f in &V3 {
            let mut r = full();
            *word(&mut r, f) &= !(1 << f.3);
            assert_eq!(missing(&r), vec![f.0], "{}", f.0);
        }
        // An OS that does not save the AVX registers (XCR0 without bit 2).
        let r = Report {
            xcr0: 0b011,
            ..full()
        };
        assert_eq!(missing(&r), vec!["os-avx-state"]);
        // A pre-2013 processor: SSE4.2 and POPCNT, no AVX, nothing in leaf 7, no XSAVE state.
        let old = Report {
            leaf1: (
                (1 << 0) | (1 << 9) | (1 << 13) | (1 << 19) | (1 << 20) | (1 << 23),
                0,
            ),
            leaf7: (0, 0),
            ext1: (1, 0),
            xcr0: 0,
        };
        assert_eq!(
            missing(&old),
            vec![
                "fma",
                "movbe",
                "xsave",
                "avx",
                "f16c",
                "bmi1",
                "avx2",
                "bmi2",
                "lzcnt",
                "os-avx-state"
            ]
        );
    }

    /// The processor running the tests has what this build was compiled for (else the test
    /// binary could not have got here, but `check` must agree).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn this_processor_passes_the_check_of_its_own_build() {
        assert_eq!(check(), Ok(()));
        if cfg!(target_feature = "avx2") {
            assert!(missing(&report()).is_empty(), "{:?}", report());
        }
    }
}

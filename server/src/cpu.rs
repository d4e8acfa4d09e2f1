//! Run-time choice of the AVX2 builds of the hot paths. The wheel and binaries are built for
//! baseline x86-64; a hot function's body is also compiled with AVX2 enabled and picked when the
//! CPU has it. Nothing is fused (Rust never contracts to FMA), so both builds give the same bits.

use std::sync::atomic::{AtomicBool, Ordering};

/// Tests set this to run the portable builds on a CPU with AVX2 (both must give the same bits).
pub(crate) static PORTABLE_ONLY: AtomicBool = AtomicBool::new(false);

/// Tests set this to run the AVX2 builds on a CPU with AVX-512 (all builds must give the same bits).
pub(crate) static AVX2_AT_MOST: AtomicBool = AtomicBool::new(false);

/// Tests set this to run every batch period one instance at a time (the lanes must give the same bits).
pub(crate) static ONE_AT_A_TIME: AtomicBool = AtomicBool::new(false);

/// Whether batch periods run one instance at a time instead of as lanes (tests only).
#[inline]
pub(crate) fn one_at_a_time() -> bool {
    ONE_AT_A_TIME.load(Ordering::Relaxed)
}

/// Whether to take the AVX-512 builds (one lane vector per register).
#[inline]
pub(crate) fn avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f") && !AVX2_AT_MOST.load(Ordering::Relaxed) && avx2()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether to take the AVX2 builds.
#[inline]
pub(crate) fn avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && !PORTABLE_ONLY.load(Ordering::Relaxed)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

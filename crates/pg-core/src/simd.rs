//! Run-time choice of SIMD builds for hot loops.
//!
//! [`simd_dispatch!`] compiles a function body twice: with AVX2 and FMA, used
//! when the CPU has them, and for the baseline target. The wheel stays
//! portable while the loops inlined into the body vectorise 4 f64 lanes wide.
//! The feature check is a cached atomic load, so the dispatch costs a few
//! nanoseconds per call.

/// Defines `fn $name`, whose body is compiled twice: with AVX2 and FMA,
/// called when the CPU has them (chosen at run time), and for the baseline
/// target. The wheel stays portable while the body's loops (inlined into it)
/// vectorise 4 f64 lanes wide. Rust never contracts floats into FMAs without
/// fast-math, so both builds give bit-identical results.
macro_rules! simd_dispatch {
    ($(#[$meta:meta])* fn $name:ident($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty $body:block) => {
        $(#[$meta])*
        fn $name($($arg: $ty),*) -> $ret {
            #[inline(always)]
            fn body($($arg: $ty),*) -> $ret $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
                unsafe fn avx512($($arg: $ty),*) -> $ret {
                    body($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512vl")
                    && std::arch::is_x86_feature_detected!("avx512dq")
                    && std::arch::is_x86_feature_detected!("avx512bw")
                {
                    // SAFETY: the CPU supports the features `avx512` is compiled with.
                    return unsafe { avx512($($arg),*) };
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($arg: $ty),*) -> $ret {
                    body($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the CPU supports the features `avx2` is compiled with.
                    return unsafe { avx2($($arg),*) };
                }
            }
            body($($arg),*)
        }
    };
}

//! Run-time choice of SIMD builds for hot loops.
//!
//! [`simd_dispatch!`] compiles a function body three times: with AVX-512
//! (F, VL, DQ, BW), with AVX2 and FMA, and for the baseline target, and calls
//! the best the CPU has. The wheel stays portable while the loops inlined
//! into the body vectorise 8 or 4 f64 lanes wide. The feature checks are
//! cached atomic loads, so the dispatch costs a few nanoseconds per call.

/// Defines `fn $name`, whose body is compiled for AVX-512, for AVX2 + FMA
/// and for the baseline target, the build chosen at run time (see the module
/// doc). Rust never contracts floats into FMAs without fast-math, and the
/// bodies keep their lane order fixed, so every build gives bit-identical
/// results.
macro_rules! simd_dispatch {
    // A function without a return type: as one returning `()`.
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        simd_dispatch! { $(#[$meta])* $vis fn $name($($arg: $ty),*) -> () $body }
    };
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty $body:block) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) -> $ret {
            #[inline(always)]
            fn body($($arg: $ty),*) -> $ret $body
            #[cfg(test)]
            if $crate::simd::FORCE_BASELINE.load(std::sync::atomic::Ordering::Relaxed) {
                return body($($arg),*);
            }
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

/// Call `f(b)` for every set bit `b` of `mask`, lowest first (the survivors
/// of a branch-free test, visited without a branch per point).
#[inline(always)]
pub(crate) fn for_each_bit(mut mask: u64, mut f: impl FnMut(u32)) {
    while mask != 0 {
        f(mask.trailing_zeros());
        mask &= mask - 1;
    }
}

/// Up to 64 flags as one bit mask, flag `j` at bit `j` (a loop that
/// vectorises).
#[inline(always)]
pub(crate) fn bit_mask(flags: impl Iterator<Item = bool>) -> u64 {
    flags
        .take(64)
        .enumerate()
        .fold(0u64, |m, (j, f)| m | u64::from(f) << j)
}

/// 64 flags as one bit mask, flag `j` at bit `j`. Eight flags (bytes 0 or 1)
/// are read as one little-endian u64 and gathered by one multiply: byte
/// `i`'s bit, at `8 i`, lands at `56 + i` (the partial products of the
/// other bytes fall below bit 56 or past bit 63), so the top byte is the
/// eight flags. [`bit_mask`] on bools compiled to a byte insert and extract
/// per flag, more than the test that made the flags.
#[inline(always)]
pub(crate) fn bool_mask(flags: &[bool; 64]) -> u64 {
    flags
        .chunks_exact(8)
        .enumerate()
        .fold(0, |mask, (g, eight)| {
            let bytes = u64::from_le_bytes(std::array::from_fn(|k| u8::from(eight[k])));
            mask | (bytes.wrapping_mul(0x0102_0408_1020_4080) >> 56) << (8 * g)
        })
}

/// Push `base + b` for every set bit `b` of `mask`, lowest first.
#[inline(always)]
pub(crate) fn push_bits(out: &mut Vec<u32>, base: u32, mask: u64) {
    for_each_bit(mask, |b| out.push(base + b));
}

/// Push `base + j` for every `flags[j]` that is set.
#[inline(always)]
pub(crate) fn push_flagged(out: &mut Vec<u32>, base: u32, flags: &[bool; 64]) {
    push_bits(out, base, bool_mask(flags));
}

/// Tests set this to run the baseline build of every [`simd_dispatch!`]
/// function, to check that all builds agree bit for bit.
#[cfg(test)]
pub(crate) static FORCE_BASELINE: std::sync::atomic::AtomicBool =
    std::sync::atomic::AtomicBool::new(false);

#[cfg(test)]
mod tests {
    use super::FORCE_BASELINE;
    use crate::depth::{depth_to_points, DepthImage, DepthOptions, Intrinsics};
    use std::sync::atomic::Ordering;

    /// The multiply of `bool_mask` packs every pattern of eight flags, at
    /// every place in the 64.
    #[test]
    fn bool_mask_is_bit_mask() {
        for pattern in 0..256u64 {
            for g in 0..8 {
                let mut flags = [false; 64];
                for b in 0..8 {
                    flags[8 * g + b] = pattern >> b & 1 == 1;
                }
                // Noise in the other groups must not leak into this one.
                flags[(8 * g + 8 + (pattern as usize % 7)) % 64] ^= g % 2 == 1;
                assert_eq!(
                    super::bool_mask(&flags),
                    super::bit_mask(flags.iter().copied()),
                    "{flags:?}"
                );
            }
        }
    }

    /// Every dispatched kernel gives the same bits in its vectorised build
    /// (the one this CPU picks) and in the baseline build.
    #[test]
    fn all_builds_agree() {
        let cloud = crate::test_cloud(20_000, 3, 0.5);
        let (w, h) = (64u32, 48u32);
        let depth: Vec<u16> = (0..w * h)
            .map(|i| {
                if i % 17 == 0 {
                    0
                } else {
                    400 + ((i * 7919) % 900) as u16
                }
            })
            .collect();
        let intr = Intrinsics::new(w, h, 40.0, 41.0, 31.5, 23.5).unwrap();
        let opts = DepthOptions {
            max_depth_m: 1.2,
            ..Default::default()
        };
        let plane = [0.05, -0.1, -0.99, 0.45];
        let run = || {
            let down = crate::voxel::voxel_down_sample(&cloud, 0.01).unwrap();
            let img =
                crate::voxel::depth_to_voxels(DepthImage::U16(&depth), &intr, &opts, 0.004, true)
                    .unwrap();
            let pts = depth_to_points(DepthImage::U16(&depth), &intr, &opts).unwrap();
            let hull = crate::hull::plane_hull(&cloud, None, &plane).unwrap();
            let prism = crate::prism::prism_crop(
                &cloud,
                &plane,
                &hull.polygon,
                &crate::prism::PrismOptions::band(-0.1, 0.2),
            )
            .unwrap();
            (down, img, pts, hull, prism)
        };
        let fast = run();
        FORCE_BASELINE.store(true, Ordering::Relaxed);
        let baseline = run();
        FORCE_BASELINE.store(false, Ordering::Relaxed);
        assert!(fast == baseline, "a SIMD build differs from the baseline");
    }
}

//! Which instruction set the simulator's hot path is compiled for, chosen
//! at run time: AVX-512 (eight f64 per instruction: the plant's eight
//! lanes in one register, 32 registers), else AVX2 with FMA (four f64, a
//! multiply-add in one), else the build's baseline.
//!
//! All tiers bring the same IEEE operations in the same order: Rust never
//! fuses a multiply and an add nor reorders a sum by itself, and the hot
//! path's `mul_add`s round once on every tier (an FMA instruction, or libm's
//! exact `fma`). So every tier gives the same bits; the plant's and the
//! sensor chain's tests hold each tier the CPU has to that.

use std::sync::OnceLock;

/// A piece of hot-path work. `run` and everything it calls must be
/// `#[inline(always)]` (but for other hot-path work it starts through
/// [`Tier::run`]), so that all of it is compiled for the tier `T`.
pub(crate) trait HotPath {
    type Output;
    fn run<T: Tier>(self) -> Self::Output;
}

/// An instruction set: [`Tier::run`] calls hot-path work compiled for it,
/// out of line (one copy of the work's code however often it is called).
pub(crate) trait Tier {
    /// # Safety
    /// The CPU must have the tier's instruction set: call it only from work
    /// already running in this tier, or after [`TierId::available`].
    unsafe fn run<W: HotPath>(work: W) -> W::Output;
}

/// The build's baseline instruction set.
pub(crate) struct Portable;

impl Tier for Portable {
    #[inline(never)]
    unsafe fn run<W: HotPath>(work: W) -> W::Output {
        work.run::<Portable>()
    }
}

/// An x86-64 tier: its work compiled with `target_feature(enable = ...)`.
macro_rules! x86_tier {
    ($(#[$doc:meta])* $name:ident, $features:literal) => {
        $(#[$doc])*
        #[cfg(target_arch = "x86_64")]
        pub(crate) struct $name;

        #[cfg(target_arch = "x86_64")]
        impl Tier for $name {
            #[inline(always)]
            unsafe fn run<W: HotPath>(work: W) -> W::Output {
                #[target_feature(enable = $features)]
                #[inline(never)]
                fn compiled<W: HotPath>(work: W) -> W::Output {
                    work.run::<$name>()
                }
                // SAFETY: the caller vouches for the tier's instruction set.
                unsafe { compiled(work) }
            }
        }
    };
}

x86_tier!(
    /// AVX2 and FMA.
    Avx2,
    "avx2,fma"
);

x86_tier!(
    /// AVX-512 (foundation, and the 256- and 128-bit forms of its
    /// instructions) with AVX2 and FMA.
    Avx512,
    "avx2,fma,avx512f,avx512vl"
);

/// The tiers by name, to choose one at run time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum TierId {
    Portable,
    Avx2,
    Avx512,
}

impl TierId {
    #[cfg(test)]
    pub(crate) const ALL: [TierId; 3] = [TierId::Portable, TierId::Avx2, TierId::Avx512];

    /// Whether this CPU has the tier's instruction set (std caches the answer).
    pub(crate) fn available(self) -> bool {
        match self {
            TierId::Portable => true,
            #[cfg(target_arch = "x86_64")]
            TierId::Avx2 => {
                std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            TierId::Avx512 => {
                TierId::Avx2.available()
                    && std::is_x86_feature_detected!("avx512f")
                    && std::is_x86_feature_detected!("avx512vl")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The widest tier this CPU has (found once).
    #[inline(always)]
    pub(crate) fn best() -> TierId {
        static BEST: OnceLock<TierId> = OnceLock::new();
        *BEST.get_or_init(|| {
            if TierId::Avx512.available() {
                TierId::Avx512
            } else if TierId::Avx2.available() {
                TierId::Avx2
            } else {
                TierId::Portable
            }
        })
    }

    /// Runs `work` compiled for this tier; `None` when the CPU lacks it.
    #[cfg(test)]
    pub(crate) fn run<W: HotPath>(self, work: W) -> Option<W::Output> {
        // SAFETY: the CPU has the tier's instruction set, checked first.
        self.available()
            .then(|| unsafe { self.run_unchecked(work) })
    }

    /// # Safety
    /// The CPU must have the tier's instruction set.
    #[inline(always)]
    unsafe fn run_unchecked<W: HotPath>(self, work: W) -> W::Output {
        // SAFETY: passed on from the caller.
        unsafe {
            match self {
                TierId::Portable => Portable::run(work),
                #[cfg(target_arch = "x86_64")]
                TierId::Avx2 => Avx2::run(work),
                #[cfg(target_arch = "x86_64")]
                TierId::Avx512 => Avx512::run(work),
                #[cfg(not(target_arch = "x86_64"))]
                _ => Portable::run(work),
            }
        }
    }
}

/// Runs `work` compiled for the widest tier this CPU has.
#[inline(always)]
pub(crate) fn vectorized<W: HotPath>(work: W) -> W::Output {
    // SAFETY: `best` names a tier the CPU has.
    unsafe { TierId::best().run_unchecked(work) }
}

//! Cache-line alignment for the hot path's lane arrays.
//!
//! The hot path moves its arrays eight f64 at a time (one AVX-512 register,
//! 64 bytes). An `[f64; N]` is only 8-byte aligned, so where it lands in a
//! stack frame or a struct decides whether each such load and store touches
//! one cache line or two: measured on this machine, the same build ran from
//! about 300 to 390 ns a scan with the stack's offset modulo 64 bytes. Lane
//! arrays are therefore kept in [`CacheAligned`] (state vectors, the sensor
//! chain's locals) or in structs aligned to 64 bytes whose fields are whole
//! lines.

use std::ops::{Deref, DerefMut};

/// A value starting on a 64-byte boundary.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C, align(64))]
pub struct CacheAligned<T>(pub T);

impl<T> Deref for CacheAligned<T> {
    type Target = T;
    #[inline(always)]
    fn deref(&self) -> &T {
        &self.0
    }
}

impl<T> DerefMut for CacheAligned<T> {
    #[inline(always)]
    fn deref_mut(&mut self) -> &mut T {
        &mut self.0
    }
}

impl<const N: usize> CacheAligned<[f64; N]> {
    /// All zeros (std's `Default` stops at arrays of 32).
    pub const ZERO: Self = CacheAligned([0.0; N]);
}

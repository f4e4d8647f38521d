//! New buffers that a kernel writes once, without a zeroing pass first.
//! A `vec![0.0; n]` that the next pass overwrites is a pass of its own
//! over memory: the allocator's `memset` of a reused block (4.9% of a
//! training step of the small model at one thread, most of it layer
//! norm's, attention's, GELU's and AdamW's outputs; 0.7% with these).
//! The kernels here take their outputs as `MaybeUninit<f32>` and write
//! each value before any read.

use std::mem::MaybeUninit;

/// `N` new vectors of `lens` values, handed to `fill` as their
/// uninitialised memory, and returned once `fill` has written them.
///
/// # Safety
///
/// `fill` writes every value of each of the slices it is given.
#[allow(unsafe_code)]
pub(super) unsafe fn written<const N: usize>(
    lens: [usize; N],
    fill: impl FnOnce([&mut [MaybeUninit<f32>]; N]),
) -> [Vec<f32>; N] {
    let mut vectors = lens.map(Vec::with_capacity);
    let mut i = 0;
    fill(vectors.each_mut().map(|v| {
        let memory = &mut v.spare_capacity_mut()[..lens[i]];
        i += 1;
        memory
    }));
    for (v, len) in vectors.iter_mut().zip(lens) {
        // SAFETY: the capacity is at least `len`, and the caller's `fill`
        // wrote every one of the first `len` values.
        unsafe { v.set_len(len) };
    }
    vectors
}

/// Initialised values seen as memory a kernel may write (for the callers
/// whose outputs already exist: [`super::gemm::gemm`], tests, benches).
///
/// # Safety
///
/// Only initialised values are written through the view (the kernels'
/// `MaybeUninit::write`, never a `MaybeUninit::uninit()`), so `x` stays
/// initialised.
#[allow(unsafe_code)]
pub unsafe fn as_uninit(x: &mut [f32]) -> &mut [MaybeUninit<f32>] {
    // SAFETY: `[f32]` and `[MaybeUninit<f32>]` have the same layout; the
    // caller keeps the values initialised.
    unsafe { &mut *(std::ptr::from_mut(x) as *mut [MaybeUninit<f32>]) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_vectors_hold_what_was_written() {
        // SAFETY: each slice is written whole.
        #[allow(unsafe_code)]
        let [a, b, empty] = unsafe {
            written([3, 5, 0], |[a, b, empty]| {
                for (i, x) in a.iter_mut().enumerate() {
                    x.write(i as f32);
                }
                b.write_copy_of_slice(&[1.0, 2.0, 3.0, 4.0, 5.0]);
                assert!(empty.is_empty());
            })
        };
        assert_eq!(a, [0.0, 1.0, 2.0]);
        assert_eq!(b, [1.0, 2.0, 3.0, 4.0, 5.0]);
        assert!(empty.is_empty());
        let mut c = vec![1.0f32, 2.0];
        // SAFETY: an initialised value is written.
        #[allow(unsafe_code)]
        let view = unsafe { as_uninit(&mut c) };
        view[1].write(7.0);
        assert_eq!(c, [1.0, 7.0]);
    }
}

//! NumPy arrays as the Rust core's flat row-major slices.
//!
//! rust-numpy's `as_slice` also hands out a Fortran-order array's memory, which holds the
//! entries in column-major order: read as rows, a (N, k) batch would be scrambled without an
//! error. Every binding takes its flat slices from here, which accept C order only.

use numpy::ndarray::Dimension;
use numpy::{Element, PyReadonlyArray, PyReadwriteArray, PyUntypedArrayMethods};

/// The entries of `a` in row-major order when its memory holds them so (C-contiguous).
pub fn c_slice<'a, T: Element, D: Dimension>(a: &'a PyReadonlyArray<'_, T, D>) -> Option<&'a [T]> {
    if a.is_c_contiguous() {
        a.as_slice().ok()
    } else {
        None
    }
}

/// [`c_slice`], writable.
pub fn c_slice_mut<'a, T: Element, D: Dimension>(
    a: &'a mut PyReadwriteArray<'_, T, D>,
) -> Option<&'a mut [T]> {
    if a.is_c_contiguous() {
        a.as_slice_mut().ok()
    } else {
        None
    }
}

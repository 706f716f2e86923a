//! Arrays, and the one shape-check helper of the crate.
//!
//! Batch rule (every function): an argument has a *core* shape (e.g. `(C, H, W)` for an image,
//! `(4, 4)` for a pose) after optional leading batch dimensions. The batch shape of a call is
//! the longest of its arguments' leading dimensions; every argument's leading dimensions must be
//! either that batch shape or empty (then the argument is shared by all samples).

use std::mem::MaybeUninit;

use crate::error::{Error, Result};

/// A borrowed C-contiguous `f32` array: flat data plus its shape.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    /// Elements in row-major order.
    pub data: &'a [f32],
    /// Dimensions, outermost first.
    pub shape: &'a [usize],
}

impl<'a> View<'a> {
    /// Wraps `data` with `shape`; fails when the element count differs.
    pub fn new(what: &str, data: &'a [f32], shape: &'a [usize]) -> Result<Self> {
        let len: usize = shape.iter().product();
        if len != data.len() {
            return Err(Error::BufferLength { what: what.to_string(), len: data.len(), shape: fmt_shape(shape) });
        }
        Ok(View { data, shape })
    }
}

/// An owned C-contiguous array returned by the allocating variants.
#[derive(Debug, Clone, PartialEq)]
pub struct Array<T> {
    /// Elements in row-major order.
    pub data: Vec<T>,
    /// Dimensions, outermost first.
    pub shape: Vec<usize>,
}

impl<T: Clone> Array<T> {
    pub(crate) fn filled(shape: Vec<usize>, value: T) -> Self {
        let len = shape.iter().product();
        Array { data: vec![value; len], shape }
    }
}

/// `(2, 3, 4)`; `()` for a scalar.
pub(crate) fn fmt_shape(shape: &[usize]) -> String {
    let inner: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    if inner.len() == 1 {
        format!("({},)", inner[0])
    } else {
        format!("({})", inner.join(", "))
    }
}

/// One argument of a call, with the core shape it must have. `None` in `core` means "any size"
/// for that dimension (checked by the caller against another argument).
pub(crate) struct Arg<'a> {
    pub name: &'static str,
    pub view: View<'a>,
    /// Expected core dims; `None` = free (checked elsewhere).
    pub core: Vec<Option<usize>>,
    /// Human-readable core, e.g. `"C, H, W"`.
    pub core_names: &'static str,
}

impl<'a> Arg<'a> {
    pub fn new(name: &'static str, view: View<'a>, core: Vec<Option<usize>>, core_names: &'static str) -> Self {
        Arg { name, view, core, core_names }
    }

    fn batch_dims(&self) -> &'a [usize] {
        &self.view.shape[..self.view.shape.len() - self.core.len()]
    }

    /// The core dimensions actually received.
    pub fn core_dims(&self) -> &'a [usize] {
        &self.view.shape[self.view.shape.len() - self.core.len()..]
    }

    /// Elements per sample.
    pub fn sample_len(&self) -> usize {
        self.core_dims().iter().product()
    }

    /// Whether the argument carries its own batch (else it is shared).
    pub fn batched(&self) -> bool {
        !self.batch_dims().is_empty()
    }

    /// The slice of sample `b` (the whole array when shared).
    pub fn sample(&self, b: usize) -> &'a [f32] {
        let n = self.sample_len();
        if self.batched() {
            &self.view.data[b * n..(b + 1) * n]
        } else {
            self.view.data
        }
    }
}

/// Checks rank and fixed core sizes of every argument and returns the call's batch shape.
pub(crate) fn batch_shape(args: &[&Arg<'_>]) -> Result<Vec<usize>> {
    for a in args {
        // `View`'s fields are public, so a view may bypass `View::new`: re-check its length.
        check_len(a.name, a.view)?;
        let nd = a.core.len();
        let expected_core: Vec<String> = a
            .core
            .iter()
            .zip(a.core_names.split(", "))
            .map(|(c, n)| c.map(|v| v.to_string()).unwrap_or_else(|| n.to_string()))
            .collect();
        let expected = format!("(…, {})", expected_core.join(", "));
        if a.view.shape.len() < nd {
            return Err(Error::ShapeMismatch {
                what: format!("{} must have shape (…, {})", a.name, a.core_names),
                expected,
                got: fmt_shape(a.view.shape),
            });
        }
        let core = a.core_dims();
        if a.core.iter().zip(core).any(|(e, g)| e.is_some_and(|e| e != *g)) {
            return Err(Error::ShapeMismatch {
                what: format!("{} must have shape (…, {})", a.name, a.core_names),
                expected,
                got: fmt_shape(a.view.shape),
            });
        }
    }
    let longest = args.iter().max_by_key(|a| a.batch_dims().len()).map(|a| a.batch_dims()).unwrap_or(&[]);
    let longest_name = args.iter().find(|a| a.batch_dims() == longest).map(|a| a.name).unwrap_or("");
    for a in args {
        let b = a.batch_dims();
        if !b.is_empty() && b != longest {
            return Err(Error::ShapeMismatch {
                what: format!(
                    "leading (batch) dims of {} must equal those of {} {} or be absent",
                    a.name,
                    longest_name,
                    fmt_shape(args.iter().find(|x| x.name == longest_name).map(|x| x.view.shape).unwrap_or(&[]))
                ),
                expected: format!("({}…)", longest.iter().map(|d| format!("{d}, ")).collect::<String>()),
                got: fmt_shape(a.view.shape),
            });
        }
    }
    Ok(longest.to_vec())
}

/// Fails when a view's buffer does not hold exactly `product(shape)` elements.
pub(crate) fn check_len(name: &str, v: View<'_>) -> Result<()> {
    let len: usize = v.shape.iter().product();
    if len != v.data.len() {
        return Err(Error::BufferLength { what: name.to_string(), len: v.data.len(), shape: fmt_shape(v.shape) });
    }
    Ok(())
}

/// Fails unless `arg`'s core dims `[from..]` equal `dims` (taken from `other`).
pub(crate) fn check_same(arg: &Arg<'_>, from: usize, dims: &[usize], other: &Arg<'_>, which: &str) -> Result<()> {
    let got = &arg.core_dims()[from..];
    if got != dims {
        return Err(Error::ShapeMismatch {
            what: format!(
                "{} and {} must agree on {} ({} has shape {})",
                arg.name,
                other.name,
                which,
                other.name,
                fmt_shape(other.view.shape)
            ),
            expected: format!(
                "(…, {}{})",
                if from > 0 { "*, " } else { "" },
                dims.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")
            ),
            got: fmt_shape(arg.view.shape),
        });
    }
    Ok(())
}

/// Fails when an image/map dimension is below `min`.
pub(crate) fn check_min_hw(arg: &Arg<'_>, h: usize, w: usize, min: usize, why: &str) -> Result<()> {
    if h < min || w < min {
        return Err(Error::TooSmall {
            what: arg.name.to_string(),
            got: fmt_shape(arg.view.shape),
            why: format!("{why} (H and W must be at least {min})"),
        });
    }
    Ok(())
}

/// Checks that a caller-provided output buffer has the right length.
pub(crate) fn check_out<T>(what: &str, buf: &[T], shape: &[usize]) -> Result<()> {
    let len: usize = shape.iter().product();
    if buf.len() != len {
        return Err(Error::BufferLength { what: what.to_string(), len: buf.len(), shape: fmt_shape(shape) });
    }
    Ok(())
}

/// Two new arrays of shapes `shape_a`, `shape_b` filled by `fill`, without zero-filling them first
/// (for 8×3×128×416 outputs that memset was a tenth of a warp).
///
/// # Safety
/// When `fill` returns `Ok`, it must have written every element of both buffers.
pub(crate) unsafe fn new_arrays<A, B>(
    shape_a: Vec<usize>,
    shape_b: Vec<usize>,
    fill: impl FnOnce(&mut [MaybeUninit<A>], &mut [MaybeUninit<B>]) -> Result<()>,
) -> Result<(Array<A>, Array<B>)> {
    let (n_a, n_b): (usize, usize) = (shape_a.iter().product(), shape_b.iter().product());
    let (mut a, mut b) = (Vec::<A>::with_capacity(n_a), Vec::<B>::with_capacity(n_b));
    fill(&mut a.spare_capacity_mut()[..n_a], &mut b.spare_capacity_mut()[..n_b])?;
    // SAFETY: `fill` returned `Ok`, so it initialised all `n_a` and `n_b` elements (the caller's
    // contract), and the capacities are at least these lengths.
    unsafe {
        a.set_len(n_a);
        b.set_len(n_b);
    }
    Ok((Array { data: a, shape: shape_a }, Array { data: b, shape: shape_b }))
}

/// An initialised buffer viewed as one that a kernel fills.
///
/// # Safety
/// Only initialised values (`MaybeUninit::new`) may be stored through the view, so that `buf`
/// stays initialised (`MaybeUninit<T>` has `T`'s layout).
pub(crate) unsafe fn as_uninit<T>(buf: &mut [T]) -> &mut [MaybeUninit<T>] {
    // SAFETY: same layout; the caller only stores initialised values.
    unsafe { &mut *(buf as *mut [T] as *mut [MaybeUninit<T>]) }
}

/// `batch ++ core`.
pub(crate) fn concat(batch: &[usize], core: &[usize]) -> Vec<usize> {
    batch.iter().chain(core.iter()).copied().collect()
}

//! Bilinear resizing with torch's `F.interpolate(mode="bilinear", align_corners=False)`
//! semantics (no antialias), and mean normalisation of disparities.

use crate::batch::{each1, Exec};
use crate::error::{Error, Result};
use crate::shape::{batch_shape, check_out, concat, fmt_shape, Arg, Array, View};

/// Most elements [`resize_bilinear`] allocates for its output: 2^31 `f32` (8 GiB). A larger
/// request is a mistake (a size in the wrong unit, `10**6`), and refusing it up front keeps an
/// allocation failure from aborting the process (Python included).
pub const MAX_RESIZE_ELEMENTS: usize = 1 << 31;

/// One output coordinate's taps: source indices `i0`, `i1` and weights `λ0`, `λ1`.
type Tap = (usize, usize, f64, f64);

/// Source index and weights of output coordinate `d`, as torch computes them (in `f32`):
/// `src = max(0, (in/out) · (dst + 0.5) − 0.5)`, `i0 = ⌊src⌋`, `i1 = min(i0 + 1, in − 1)`,
/// `λ1 = src − i0`, `λ0 = 1 − λ1`.
fn tap(n_in: usize, n_out: usize, d: usize) -> Tap {
    let scale = n_in as f32 / n_out as f32;
    let src = (scale * (d as f32 + 0.5) - 0.5).max(0.0);
    let i0 = src as usize;
    let i1 = if i0 < n_in - 1 { i0 + 1 } else { i0 };
    let l1 = src - i0 as f32;
    let l0 = 1.0 - l1;
    (i0, i1, l0 as f64, l1 as f64)
}

fn taps(n_in: usize, n_out: usize) -> Vec<Tap> {
    (0..n_out).map(|d| tap(n_in, n_out, d)).collect()
}

/// A zeroed buffer of `len` elements, or an error (not an abort) when memory runs out.
fn try_zeroed<T: Clone>(len: usize, value: T, what: &str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(len).map_err(|_| Error::InvalidValue {
        what: what.to_string(),
        value: format!("{len} elements"),
        why: "not enough memory for the output".to_string(),
    })?;
    v.resize(len, value);
    Ok(v)
}

/// Like [`taps`], failing instead of aborting when the allocation fails.
fn try_taps(n_in: usize, n_out: usize) -> Result<Vec<Tap>> {
    let mut v = try_zeroed(n_out, (0, 0, 0.0, 0.0), "height, width")?;
    for (d, t) in v.iter_mut().enumerate() {
        *t = tap(n_in, n_out, d);
    }
    Ok(v)
}

/// Resizes `x (…, H, W)` to `(…, height, width)`. Outputs of more than
/// `MAX_RESIZE_ELEMENTS` are refused ([`Error::InvalidValue`]).
pub fn resize_bilinear(x: View<'_>, height: usize, width: usize, exec: Exec) -> Result<Array<f32>> {
    let batch = check(x, height, width)?;
    let shape = concat(&batch, &[height, width]);
    let len = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).filter(|&n| n <= MAX_RESIZE_ELEMENTS);
    let Some(len) = len else {
        return Err(Error::InvalidValue {
            what: "height, width".to_string(),
            value: format!("({height}, {width})"),
            why: format!(
                "the output {} would hold more than 2^31 elements (the limit of resize_bilinear)",
                fmt_shape(&shape)
            ),
        });
    };
    let mut out = Array { data: try_zeroed(len, 0.0f32, "resized")?, shape };
    resize_bilinear_into(x, height, width, &mut out.data, exec)?;
    Ok(out)
}

fn check(x: View<'_>, height: usize, width: usize) -> Result<Vec<usize>> {
    let arg = Arg::new("x", x, vec![None, None], "H, W");
    let batch = batch_shape(&[&arg])?;
    let core = arg.core_dims();
    if core[0] == 0 || core[1] == 0 || height == 0 || width == 0 {
        return Err(Error::TooSmall {
            what: "x".to_string(),
            got: format!("{} → ({height}, {width})", fmt_shape(x.shape)),
            why: "input and output H and W must be at least 1".to_string(),
        });
    }
    Ok(batch)
}

/// [`resize_bilinear`] into a caller buffer `(…, height, width)`.
pub fn resize_bilinear_into(x: View<'_>, height: usize, width: usize, out: &mut [f32], exec: Exec) -> Result<()> {
    let batch = check(x, height, width)?;
    let shape = concat(&batch, &[height, width]);
    // A product that overflows can match no buffer.
    if shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).is_none() {
        return Err(Error::BufferLength { what: "resized".to_string(), len: out.len(), shape: fmt_shape(&shape) });
    }
    check_out("resized", out, &shape)?;
    let nd = x.shape.len();
    let (h, w) = (x.shape[nd - 2], x.shape[nd - 1]);
    let n = out.len() / (height * width);
    let ty = try_taps(h, height)?;
    let tx = try_taps(w, width)?;
    each1(exec, n, out, height * width, |b, o| {
        resize_plane(&x.data[b * h * w..(b + 1) * h * w], w, &ty, &tx, o);
        Ok(())
    })
}

fn resize_plane(
    x: &[f32],
    w: usize,
    ty: &[(usize, usize, f64, f64)],
    tx: &[(usize, usize, f64, f64)],
    out: &mut [f32],
) {
    let width = tx.len();
    for (r, &(y0, y1, a0, a1)) in ty.iter().enumerate() {
        let (row0, row1) = (&x[y0 * w..(y0 + 1) * w], &x[y1 * w..(y1 + 1) * w]);
        for (c, &(x0, x1, b0, b1)) in tx.iter().enumerate() {
            let top = b0 * row0[x0] as f64 + b1 * row0[x1] as f64;
            let bot = b0 * row1[x0] as f64 + b1 * row1[x1] as f64;
            out[r * width + c] = (a0 * top + a1 * bot) as f32;
        }
    }
}

/// Resizes one `(h, w)` plane (used by the objective).
pub(crate) fn resize_one(x: &[f32], h: usize, w: usize, height: usize, width: usize, out: &mut [f32]) {
    let ty = taps(h, height);
    let tx = taps(w, width);
    resize_plane(x, w, &ty, &tx, out);
}

/// `disp / mean(disp)` over the last two dims of `disp (…, H, W)`; the mean is an `f64` sum in
/// raster order. Fails when a mean is 0 or negative (disparities are positive); NaN propagates.
pub fn mean_normalize(disp: View<'_>, exec: Exec) -> Result<Array<f32>> {
    let mut out = Array::filled(disp.shape.to_vec(), 0.0f32);
    mean_normalize_into(disp, &mut out.data, exec)?;
    Ok(out)
}

/// [`mean_normalize`] into a caller buffer of the same shape.
pub fn mean_normalize_into(disp: View<'_>, out: &mut [f32], exec: Exec) -> Result<()> {
    let arg = Arg::new("disp", disp, vec![None, None], "H, W");
    batch_shape(&[&arg])?;
    check_out("normalised disp", out, disp.shape)?;
    let len = arg.sample_len();
    if len == 0 {
        return Err(Error::TooSmall {
            what: "disp".to_string(),
            got: fmt_shape(disp.shape),
            why: "H and W must be at least 1".to_string(),
        });
    }
    let n = out.len() / len;
    each1(exec, n, out, len, |b, o| normalize_one(&disp.data[b * len..(b + 1) * len], o, b))
}

pub(crate) fn normalize_one(d: &[f32], out: &mut [f32], b: usize) -> Result<()> {
    let mean = d.iter().map(|&v| v as f64).sum::<f64>() / d.len() as f64;
    if mean <= 0.0 {
        return Err(Error::InvalidValue {
            what: format!("disp (sample {b})"),
            value: format!("mean {mean}"),
            why: "the mean disparity must be > 0".to_string(),
        });
    }
    for (o, &v) in out.iter_mut().zip(d) {
        *o = (v as f64 / mean) as f32;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view<'a>(data: &'a [f32], shape: &'a [usize]) -> View<'a> {
        View { data, shape }
    }

    #[test]
    fn huge_outputs_are_refused_before_allocating() {
        // 10^6 × 10^6 = 10^12 elements (4 TB) used to abort on the allocation; 2^40 × 2^40
        // overflowed the element count (a panic). 2^31 + 1 elements is one over the limit.
        let x = [1.0f32; 16];
        for (h, w) in [(1_000_000, 1_000_000), (1 << 40, 1 << 40), (1 << 31, 2), (usize::MAX, usize::MAX)] {
            let e = resize_bilinear(view(&x, &[1, 4, 4]), h, w, Exec::Serial).unwrap_err();
            assert!(matches!(e, Error::InvalidValue { .. }), "{e}");
            let msg = e.to_string();
            assert!(msg.contains(&format!("({h}, {w})")) && msg.contains("2^31"), "{msg}");
        }
        // The caller-buffer variant cannot overflow either.
        let mut out = [0.0f32; 4];
        assert!(resize_bilinear_into(view(&x, &[1, 4, 4]), usize::MAX, 2, &mut out, Exec::Serial).is_err());
        // Within the limit it works: 4x4 → 2x2 of a constant is the constant.
        let ok = resize_bilinear(view(&x, &[1, 4, 4]), 2, 2, Exec::Serial).unwrap();
        assert_eq!((ok.shape, ok.data), (vec![1, 2, 2], vec![1.0; 4]));
    }
}

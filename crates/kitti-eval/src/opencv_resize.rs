//! Bilinear resize of a prediction to the ground-truth size, OpenCV's generic `INTER_LINEAR`
//! algorithm (`docs/design.md` "Evaluation"; spec §9), evaluated only at the pixels the metrics need.
//!
//! Per destination column: `fx = (float)((dx + 0.5)·scale − 0.5)`, `sx = floor(fx)`, `fx −= sx`;
//! `sx < 0 → (0, 0)`, `sx ≥ W−1 → (W−1, 0)`; weights `(1 − fx, fx)` in f32. Rows use the same
//! formula with source rows clipped and no border reset of the weight. The horizontal pass comes
//! first and both passes run in f32, so evaluating one pixel gives the same bits as resizing the
//! whole map.

crate::choice::choice_enum! {
    /// How source coordinates are computed.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
    pub enum Coords {
        /// OpenCV's generic path: coordinates rounded to f32 before the floor (the default).
        F32 = "f32" [default],
        /// Coordinates kept in f64, only the fraction cast to f32 (close to the IPP-enabled wheels).
        F64 = "f64",
    }
}

/// Interpolation taps of one axis: for each destination index, two source indices and weights.
#[derive(Debug, Clone)]
pub(crate) struct Taps {
    /// First source index.
    pub i0: Vec<u32>,
    /// Second source index.
    pub i1: Vec<u32>,
    /// Weight of the first.
    pub w0: Vec<f32>,
    /// Weight of the second.
    pub w1: Vec<f32>,
}

fn taps(src: usize, dst: usize, coords: Coords, reset_border: bool) -> Taps {
    let inv_scale = dst as f64 / src as f64;
    let scale = 1.0 / inv_scale;
    let mut t = Taps {
        i0: Vec::with_capacity(dst),
        i1: Vec::with_capacity(dst),
        w0: Vec::with_capacity(dst),
        w1: Vec::with_capacity(dst),
    };
    let last = src as i64 - 1;
    for d in 0..dst {
        let (mut s, mut f) = match coords {
            Coords::F32 => {
                let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
                let s = f.floor();
                (s as i64, f - s)
            }
            Coords::F64 => {
                let f = (d as f64 + 0.5) * scale - 0.5;
                let s = f.floor();
                (s as i64, (f - s) as f32)
            }
        };
        if reset_border {
            if s < 0 {
                s = 0;
                f = 0.0;
            }
            if s >= last {
                s = last;
                f = 0.0;
            }
        }
        let s0 = s.clamp(0, last);
        let s1 = (s + 1).clamp(0, last);
        t.i0.push(s0 as u32);
        t.i1.push(s1 as u32);
        t.w0.push(1.0 - f);
        t.w1.push(f);
    }
    t
}

/// The taps of a `(src_h, src_w) → (dst_h, dst_w)` resize.
#[derive(Debug, Clone)]
pub struct Resizer {
    cols: Taps,
    rows: Taps,
    src_w: usize,
    /// True when the source already has the destination size (values are copied).
    identity: bool,
}

impl Resizer {
    /// Builds the taps.
    pub fn new(src_h: usize, src_w: usize, dst_h: usize, dst_w: usize, coords: Coords) -> Resizer {
        Resizer {
            cols: taps(src_w, dst_w, coords, true),
            rows: taps(src_h, dst_h, coords, false),
            src_w,
            identity: src_h == dst_h && src_w == dst_w,
        }
    }

    /// The resized value at destination pixel `(row, col)` of source `src` (row-major `src_h × src_w`).
    #[inline]
    pub fn at(&self, src: &[f32], row: usize, col: usize) -> f32 {
        if self.identity {
            return src[row * self.src_w + col];
        }
        let (c0, c1) = (self.cols.i0[col] as usize, self.cols.i1[col] as usize);
        let (a0, a1) = (self.cols.w0[col], self.cols.w1[col]);
        let (r0, r1) = (self.rows.i0[row] as usize, self.rows.i1[row] as usize);
        let (b0, b1) = (self.rows.w0[row], self.rows.w1[row]);
        let s0 = &src[r0 * self.src_w..];
        let s1 = &src[r1 * self.src_w..];
        let t0 = s0[c0] * a0 + s0[c1] * a1;
        let t1 = s1[c0] * a0 + s1[c1] * a1;
        t0 * b0 + t1 * b1
    }

    /// Resizes the whole map (row-major `dst_h × dst_w`).
    pub fn resize(&self, src: &[f32]) -> Vec<f32> {
        let (h, w) = (self.rows.i0.len(), self.cols.i0.len());
        let mut out = Vec::with_capacity(h * w);
        for r in 0..h {
            for c in 0..w {
                out.push(self.at(src, r, c));
            }
        }
        out
    }
}

/// True when OpenCV would silently switch `INTER_LINEAR` to `INTER_AREA` (exact 2× downscale).
pub fn opencv_would_use_area(src_h: usize, src_w: usize, dst_h: usize, dst_w: usize) -> bool {
    src_w == 2 * dst_w && src_h == 2 * dst_h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spec_example_row_upsampling() {
        // Spec §9: [[0, 1]] resized to width 4 gives [0, 0.25, 0.75, 1]: fx = (dx+0.5)/2 − 0.5 =
        // −0.25, 0.25, 0.75, 1.25 → border, 0.25, 0.75, border.
        let r = Resizer::new(1, 2, 1, 4, Coords::F32);
        assert_eq!(r.resize(&[0.0, 1.0]), vec![0.0, 0.25, 0.75, 1.0]);
    }

    #[test]
    fn same_size_is_a_copy() {
        let src: Vec<f32> = (0..12).map(|v| v as f32 * 0.37).collect();
        let r = Resizer::new(3, 4, 3, 4, Coords::F32);
        assert_eq!(r.resize(&src), src);
    }

    #[test]
    fn vertical_top_border_keeps_weights() {
        // Rows are not border-reset: dy = 0 of a 2 → 4 upsampling has sy = −1 → rows (0, 0) with
        // weights (0.25, 0.75), which still returns the first row's value.
        let r = Resizer::new(2, 1, 4, 1, Coords::F32);
        assert_eq!(r.resize(&[2.0, 6.0]), vec![2.0, 3.0, 5.0, 6.0]);
    }
}

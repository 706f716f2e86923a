//! The ground truth of one frame, as every reader returns it (docs/design.md "Evaluation"): a
//! leaf module, so the readers (velodyne, npz, the export folder) depend on it and not on the
//! ground-truth jobs that use them.

/// Ground truth of one frame, sparse: the pixels with depth > 0 in row-major order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GtFrame {
    /// Image height.
    pub height: usize,
    /// Image width.
    pub width: usize,
    /// Flat pixel indices `row·width + col`, ascending.
    pub pixels: Vec<u32>,
    /// Depth in metres at those pixels (> 0).
    pub depth: Vec<f32>,
}

impl GtFrame {
    /// From a dense row-major map (pixels ≤ 0 or NaN are "no data").
    pub fn from_dense(height: usize, width: usize, dense: &[f32]) -> GtFrame {
        let mut pixels = Vec::new();
        let mut depth = Vec::new();
        for (i, &d) in dense.iter().enumerate() {
            if d > 0.0 {
                pixels.push(i as u32);
                depth.push(d);
            }
        }
        GtFrame { height, width, pixels, depth }
    }

    /// The dense row-major map (0 where there is no data).
    pub fn to_dense(&self) -> Vec<f32> {
        self.view().to_dense()
    }

    /// A borrowed view.
    pub fn view(&self) -> GtView<'_> {
        GtView { height: self.height, width: self.width, pixels: &self.pixels, depth: &self.depth }
    }
}

/// Borrowed sparse ground truth of one frame (see [`GtFrame`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GtView<'a> {
    /// Image height.
    pub height: usize,
    /// Image width.
    pub width: usize,
    /// Flat pixel indices `row·width + col`, ascending.
    pub pixels: &'a [u32],
    /// Depth in metres at those pixels (> 0).
    pub depth: &'a [f32],
}

impl GtView<'_> {
    /// The dense row-major map (0 where there is no data).
    pub fn to_dense(&self) -> Vec<f32> {
        let mut out = vec![0f32; self.height * self.width];
        for (&p, &d) in self.pixels.iter().zip(self.depth) {
            out[p as usize] = d;
        }
        out
    }
}

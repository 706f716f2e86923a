//! Photometric error (DESIGN.md "Losses"): mean over channels of
//! `α · clamp((1 − SSIM)/2, 0, 1) + (1 − α) · |x − y|`, `α = 0.85` (the paper's code, like
//! Monodepth).

use crate::batch::{each1, Exec};
use crate::error::{Error, Result};
use crate::shape::{check_out, Array, View};
use crate::ssim::{check as ssim_check, ssim_plane, Scratch};

/// Default weight `α` of the SSIM term.
pub const SSIM_WEIGHT: f32 = 0.85;

/// Photometric error of `x` and `y` (same shape `(…, C, H, W)`) → `(…, H, W)`.
pub fn photometric_error(x: View<'_>, y: View<'_>, ssim_weight: f32, exec: Exec) -> Result<Array<f32>> {
    let shape = ssim_check(x, y)?;
    let out_shape = out_shape(&shape);
    let mut out = Array::filled(out_shape, 0.0f32);
    photometric_error_into(x, y, ssim_weight, &mut out.data, exec)?;
    Ok(out)
}

fn out_shape(shape: &[usize]) -> Vec<usize> {
    let nd = shape.len();
    let mut s = shape[..nd - 3].to_vec();
    s.extend_from_slice(&shape[nd - 2..]);
    s
}

pub(crate) fn check_weight(ssim_weight: f32) -> Result<()> {
    if !(0.0..=1.0).contains(&ssim_weight) {
        return Err(Error::InvalidValue {
            what: "ssim_weight".to_string(),
            value: ssim_weight.to_string(),
            why: "must lie in [0, 1]".to_string(),
        });
    }
    Ok(())
}

/// [`photometric_error`] into a caller buffer `(…, H, W)`.
pub fn photometric_error_into(
    x: View<'_>,
    y: View<'_>,
    ssim_weight: f32,
    out: &mut [f32],
    exec: Exec,
) -> Result<()> {
    check_weight(ssim_weight)?;
    let shape = ssim_check(x, y)?;
    check_out("photometric_error", out, &out_shape(&shape))?;
    let nd = shape.len();
    let (c, h, w) = (shape[nd - 3], shape[nd - 2], shape[nd - 1]);
    let n = out.len() / (h * w);
    let len = c * h * w;
    each1(exec, n, out, h * w, |b, o| {
        let mut pe = Photometric::new(c, h, w);
        pe.error(&x.data[b * len..(b + 1) * len], &y.data[b * len..(b + 1) * len], ssim_weight, o);
        Ok(())
    })
}

/// Reusable buffers for the photometric error of one `(C, H, W)` sample.
pub(crate) struct Photometric {
    c: usize,
    h: usize,
    w: usize,
    scratch: Scratch,
    ssim: Vec<f32>,
}

impl Photometric {
    pub fn new(c: usize, h: usize, w: usize) -> Self {
        Photometric { c, h, w, scratch: Scratch::new(h, w), ssim: vec![0.0; h * w] }
    }

    /// Error map `(H, W)` of one sample; channel terms summed in `f64`, then divided by `C`.
    pub fn error(&mut self, x: &[f32], y: &[f32], ssim_weight: f32, out: &mut [f32]) {
        let hw = self.h * self.w;
        let a = ssim_weight as f64;
        let mut acc = vec![0.0f64; hw];
        for ch in 0..self.c {
            let (xc, yc) = (&x[ch * hw..(ch + 1) * hw], &y[ch * hw..(ch + 1) * hw]);
            ssim_plane(xc, yc, self.h, self.w, &mut self.scratch, &mut self.ssim);
            for i in 0..hw {
                let d = ((1.0 - self.ssim[i]) / 2.0).clamp(0.0, 1.0) as f64;
                let l1 = (xc[i] - yc[i]).abs() as f64;
                acc[i] += a * d + (1.0 - a) * l1;
            }
        }
        let inv_c = self.c as f64;
        for (o, s) in out.iter_mut().zip(acc) {
            *o = (s / inv_c) as f32;
        }
    }
}

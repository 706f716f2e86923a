//! `convert-gt`: monodepth2's `gt_depths.npz` as an `export-gt` folder.

use std::path::Path;

use super::export::write_gt_folder;
use super::{ExportSummary, GtOrigin};
use crate::error::{Error, Result};
use crate::npz;

/// Converts monodepth2's `gt_depths.npz` ([`npz`]) into an `export-gt` folder (`source` `"npz"`,
/// frames in file order, no split recorded), written like [`super::export_gt`]: nothing is written
/// unless the whole file was read.
pub fn convert_gt(npz_path: &Path, out: &Path) -> Result<ExportSummary> {
    let gts = npz::read_gt_npz(npz_path)?;
    write_gt_folder(out, &gts, None, GtOrigin::Npz, None, false).map_err(|e| match e {
        Error::Invalid { what, why } => Error::Invalid { what: format!("{}: {what}", npz_path.display()), why },
        e => e,
    })
}

//! The printed table, the JSON and the per-image CSV of two evaluations, byte for byte against
//! golden files in `tests/data/report_goldens/`.
//!
//! The goldens were written by the binary *before* the `--regions` option existed, so this test
//! holds every output of an evaluation without `--regions` to what it was. The `sfmlearner` ones
//! (no median scaling) were blessed again for the scale report (issue 30), which only added to
//! them: a `kitti-eval scale:` line, `"scale_ratios"` / `"scale_ratio"` fields and a last
//! `scale_ratio` CSV column; the `monodepth2` ones (median scaling) are the originals. Regenerate them only
//! for an intended change of the output: `KITTI_EVAL_BLESS=1 cargo test -p kitti-eval --test
//! report_goldens` (and say why in the commit).

use std::path::{Path, PathBuf};
use std::process::Command;

use kitti_eval::npy;

const N: usize = 3;
const H: usize = 30;
const W: usize = 48;
const PRED_H: usize = 12;
const PRED_W: usize = 24;

/// A fixed integer hash (no RNG crate, the same numbers everywhere).
fn hash(i: usize, r: usize, c: usize, salt: usize) -> usize {
    let mut x = (i * 73_856_093) ^ (r * 19_349_663) ^ (c * 83_492_791) ^ (salt * 2_654_435_761);
    x ^= x >> 13;
    x = x.wrapping_mul(0x5bd1_e995);
    x ^ (x >> 15)
}

/// Ground truth of frame `i`: on about 40 % of the pixels a depth of 2..90 m in steps of 1/256
/// (exact in f32; some above the 80 m cap, so the mask matters), 0 elsewhere.
fn gt_map(i: usize) -> Vec<f32> {
    (0..H * W)
        .map(|p| {
            let (r, c) = (p / W, p % W);
            if hash(i, r, c, 1) % 5 < 2 {
                2.0 + (hash(i, r, c, 2) % (88 * 256)) as f32 / 256.0
            } else {
                0.0
            }
        })
        .collect()
}

/// Disparity predictions `(N, PRED_H, PRED_W)`: 1/depth for depths of 3..60 m.
fn pred_stack() -> Vec<f32> {
    (0..N * PRED_H * PRED_W).map(|k| 1.0 / (3.0 + (hash(k, 7, 11, 3) % 5700) as f32 / 100.0)).collect()
}

/// Writes the fixture under `dir`: `gt/00000i.npy`, `pred.npy`, `split.txt`.
fn write_fixture(dir: &Path) {
    std::fs::create_dir_all(dir.join("gt")).unwrap();
    let mut split = String::new();
    for i in 0..N {
        npy::write(&dir.join("gt").join(format!("{i:06}.npy")), &[H, W], &gt_map(i)).unwrap();
        split.push_str(&format!(
            "2011_09_26/2011_09_26_drive_0002_sync {} {}\n",
            20 + i,
            if i == 1 { 'r' } else { 'l' }
        ));
    }
    npy::write(&dir.join("pred.npy"), &[N, PRED_H, PRED_W], &pred_stack()).unwrap();
    std::fs::write(dir.join("split.txt"), split).unwrap();
}

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/report_goldens")
}

/// `text` with the temporary folder replaced by `<TMP>` (the goldens must not depend on it).
fn placeholder(text: &str, tmp: &Path) -> String {
    text.replace(&tmp.display().to_string(), "<TMP>")
}

/// Runs `kitti-eval eval` with `extra` arguments on the fixture in `tmp`; returns
/// `(stdout, json, csv)` with the folder replaced by `<TMP>`.
fn outputs(tmp: &Path, extra: &[&str]) -> (String, String, String) {
    let (json, csv) = (tmp.join("r.json"), tmp.join("r.csv"));
    let out = Command::new(env!("CARGO_BIN_EXE_kitti-eval"))
        .arg("eval")
        .args(["--pred", &tmp.join("pred.npy").display().to_string()])
        .args(["--gt", &tmp.join("gt").display().to_string()])
        .args(["--split", &tmp.join("split.txt").display().to_string()])
        .args(["--json", &json.display().to_string(), "--per-image", &csv.display().to_string()])
        .args(["--threads", "1"])
        .args(extra)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let read = |p: &Path| placeholder(&std::fs::read_to_string(p).unwrap(), tmp);
    (placeholder(&String::from_utf8(out.stdout).unwrap(), tmp), read(&json), read(&csv))
}

fn check_against_goldens(name: &str, extra: &[&str]) {
    let tmp = tempfile::tempdir().unwrap();
    write_fixture(tmp.path());
    let (stdout, json, csv) = outputs(tmp.path(), extra);
    let files = [(format!("{name}.txt"), stdout), (format!("{name}.json"), json), (format!("{name}.csv"), csv)];
    if std::env::var_os("KITTI_EVAL_BLESS").is_some() {
        std::fs::create_dir_all(golden_dir()).unwrap();
        for (file, got) in &files {
            std::fs::write(golden_dir().join(file), got).unwrap();
        }
        return;
    }
    for (file, got) in &files {
        let want = std::fs::read_to_string(golden_dir().join(file))
            .unwrap_or_else(|e| panic!("{file}: {e} (KITTI_EVAL_BLESS=1 writes the goldens)"));
        assert_eq!(got, &want, "{file} differs from its golden");
    }
}

#[test]
fn monodepth2_outputs_are_unchanged() {
    // The default preset: disparity resized 12×24 → 30×48, Garg crop, 1e-3 < gt < 80, median.
    check_against_goldens("monodepth2", &[]);
}

#[test]
fn sfmlearner_outputs_are_unchanged() {
    // SfMLearner's table (depth resized as depth), no median: a fixed factor, and the scale report.
    check_against_goldens(
        "sfmlearner",
        &["--protocol", "sfmlearner", "--pred-kind", "disp", "--no-median", "--scale", "3"],
    );
}

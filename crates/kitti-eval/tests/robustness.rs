//! The holes of issue 13, each closed by a named error (exit code 1) or by the documented
//! behaviour: ground-truth folder options vs the command line, the `kitti_gt.json` marker, output
//! files that are symlinks or special files, absurd thread counts, strict `.npy` headers, strict
//! calibration and split files.
// Spec §12.4 values are copied verbatim (9 significant digits round-trip f32 exactly).
#![allow(clippy::excessive_precision)]

use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use kitti_eval::calib::CalibFile;
use kitti_eval::{npy, split, Error};

fn run(args: &[&str], paths: &[(&str, &Path)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_kitti-eval"));
    cmd.args(args);
    for (flag, path) in paths {
        cmd.arg(flag).arg(path);
    }
    cmd.output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn fails_with(o: &Output, needles: &[&str]) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(1), "exit code; stderr: {e}");
    assert!(e.starts_with("kitti-eval: error: "), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    for n in needles {
        assert!(e.contains(n), "stderr lacks {n:?}: {e}");
    }
}

fn succeeds(o: &Output) -> String {
    assert!(o.status.success(), "exit {:?}: {}", o.status.code(), stderr(o));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Names in `dir` (sorted), to check that nothing (no temporary file) was left behind.
fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

/// A raw tree with calibration A of spec §12.4 and two scans (drive 0001 frames 0 and 1), its
/// split file, and a constant-disparity prediction stack `pred.npy` (2, 8, 16).
struct Raw {
    tmp: tempfile::TempDir,
}

impl Raw {
    fn new() -> Raw {
        let tmp = tempfile::tempdir().unwrap();
        let date = tmp.path().join("raw/2011_09_26");
        let velo = date.join("2011_09_26_drive_0001_sync/velodyne_points/data");
        std::fs::create_dir_all(&velo).unwrap();
        std::fs::write(date.join("calib_velo_to_cam.txt"), "R: 0 -1 0 0 0 -1 1 0 0\nT: 0 -0.08 -0.27\n").unwrap();
        std::fs::write(
            date.join("calib_cam_to_cam.txt"),
            "calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1.200000e+03 3.600000e+02\nR_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_02: 700 0 600 45 0 700 180 0.2 0 0 1 0.003\n",
        )
        .unwrap();
        // Point 11 of §12.4 lands at (179, 599) inside the Garg crop; point 6 at (59, 0) outside it.
        let pts: [[f32; 4]; 2] =
            [[50.2669983, 0.0617142841, -0.0804857165, 0.5], [30.2670002, 25.7331429, 5.06237125, 0.5]];
        let bytes: Vec<u8> = pts.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
        for frame in 0..2 {
            std::fs::write(velo.join(format!("{frame:010}.bin")), &bytes).unwrap();
        }
        std::fs::write(
            tmp.path().join("split.txt"),
            "2011_09_26/2011_09_26_drive_0001_sync 0 l\n2011_09_26/2011_09_26_drive_0001_sync 1 l\n",
        )
        .unwrap();
        npy::write(&tmp.path().join("pred.npy"), &[2, 8, 16], &vec![0.05f32; 2 * 8 * 16]).unwrap();
        Raw { tmp }
    }

    fn p(&self, name: &str) -> PathBuf {
        self.tmp.path().join(name)
    }

    /// `export-gt` into `name` with extra arguments.
    fn export(&self, name: &str, extra: &[&str]) -> PathBuf {
        let out = self.p(name);
        let mut args = vec!["export-gt"];
        args.extend_from_slice(extra);
        succeeds(&run(&args, &[("--raw", &self.p("raw")), ("--split", &self.p("split.txt")), ("--out", &out)]));
        out
    }

    fn eval(&self, gt: &Path, extra: &[&str]) -> Output {
        let mut args = vec!["eval"];
        args.extend_from_slice(extra);
        run(&args, &[("--pred", &self.p("pred.npy")), ("--gt", gt), ("--split", &self.p("split.txt"))])
    }
}

// ---------------------------------------------------------------- 1. ground-truth folder options

#[test]
fn explicit_gt_options_that_conflict_with_the_folder_are_errors() {
    let raw = Raw::new();
    let gt = raw.export("gt", &[]); // LiDAR depth, correct key
    fails_with(&raw.eval(&gt, &["--gt-depth", "camera"]), &["--gt-depth", "'lidar'", "'camera'", "kitti_gt.json"]);
    fails_with(&raw.eval(&gt, &["--legacy-sub2ind"]), &["--legacy-sub2ind", "legacy_sub2ind false"]);
    fails_with(&raw.eval(&gt, &["--eval-split", "eigen_benchmark"]), &["--eval-split", "velodyne", "eigen_benchmark"]);
    fails_with(&raw.eval(&gt, &["--annotated-root", "/somewhere"]), &["--annotated-root", "KITTI raw root"]);
    // Options that agree with the folder are fine.
    succeeds(&raw.eval(&gt, &["--gt-depth", "lidar", "--no-legacy-sub2ind", "--eval-split", "eigen"]));

    let gt2 = raw.export("gt2", &["--gt-depth", "camera", "--legacy-sub2ind"]);
    fails_with(&raw.eval(&gt2, &["--gt-depth", "lidar"]), &["--gt-depth", "'camera'", "'lidar'"]);
    fails_with(&raw.eval(&gt2, &["--no-legacy-sub2ind"]), &["--no-legacy-sub2ind", "legacy_sub2ind true"]);
}

#[test]
fn reports_record_the_ground_truth_options_in_json_and_text() {
    let raw = Raw::new();
    let gt = raw.export("gt", &["--gt-depth", "camera", "--legacy-sub2ind"]);
    let json = raw.p("r.json");
    let text = succeeds(&run(
        &["eval"],
        &[("--pred", &raw.p("pred.npy")), ("--gt", &gt), ("--split", &raw.p("split.txt")), ("--json", &json)],
    ));
    let doc = std::fs::read_to_string(&json).unwrap();
    for needle in [
        "\"ground_truth\": {\"type\": \"export-gt\"",
        "\"source\": \"velodyne\"",
        "\"gt_depth\": \"camera\"",
        "\"legacy_sub2ind\": true",
        "\"mode\": \"mono\"",
        "\"resize_coords\": \"f32\"",
        "\"mask\": \"range\"",
    ] {
        assert!(doc.contains(needle), "JSON lacks {needle}: {doc}");
    }
    // The monodepth2 block stays first and exact; the protocol follows it.
    assert!(text.starts_with("   Mono evaluation - using median scaling\n"), "{text}");
    assert!(
        text.contains("gt_depth=camera") && text.contains("legacy_sub2ind=true") && text.contains("source=velodyne"),
        "{text}"
    );
    // From a raw root, the options used are the ones given (or the defaults).
    let text = succeeds(&raw.eval(&raw.p("raw"), &["--gt-depth", "camera"]));
    assert!(
        text.contains("kitti-raw") && text.contains("gt_depth=camera") && text.contains("legacy_sub2ind=false"),
        "{text}"
    );
}

#[test]
fn an_export_of_annotated_maps_defaults_to_eigen_benchmark_and_refuses_lidar_options() {
    let raw = Raw::new();
    // Annotated maps merged into the raw tree (monodepth2's layout): 24×40, depth 10 m = 2560 on
    // every third pixel.
    let dir = raw.p("raw/2011_09_26/2011_09_26_drive_0001_sync/proj_depth/groundtruth/image_02");
    std::fs::create_dir_all(&dir).unwrap();
    let map: Vec<u16> = (0..24 * 40).map(|i| if i % 3 == 0 { 2560 } else { 0 }).collect();
    for f in 0..2 {
        std::fs::write(dir.join(format!("{f:010}.png")), kitti_eval::png16::encode(40, 24, &map)).unwrap();
    }
    let gt = raw.export("gt", &["--source", "annotated"]);
    let marker = std::fs::read_to_string(gt.join("kitti_gt.json")).unwrap();
    assert!(marker.contains("\"source\": \"annotated\", \"gt_depth\": null, \"legacy_sub2ind\": false"), "{marker}");
    let json = raw.p("r.json");
    succeeds(&run(
        &["eval"],
        &[("--pred", &raw.p("pred.npy")), ("--gt", &gt), ("--split", &raw.p("split.txt")), ("--json", &json)],
    ));
    let doc = std::fs::read_to_string(&json).unwrap();
    for needle in [
        "\"eval_split\": \"eigen_benchmark\"",
        "\"mask\": \"positive\"",
        "\"source\": \"annotated\", \"gt_depth\": null",
    ] {
        assert!(doc.contains(needle), "JSON lacks {needle}: {doc}");
    }
    fails_with(&raw.eval(&gt, &["--eval-split", "eigen"]), &["--eval-split", "annotated", "velodyne"]);
    fails_with(&raw.eval(&gt, &["--gt-depth", "lidar"]), &["--gt-depth", "annotated"]);
    fails_with(&raw.eval(&gt, &["--no-legacy-sub2ind"]), &["--no-legacy-sub2ind", "annotated"]);
    // export-gt itself: LiDAR options with --source annotated are refused too.
    let o = run(
        &["export-gt", "--source", "annotated", "--gt-depth", "camera"],
        &[("--raw", &raw.p("raw")), ("--split", &raw.p("split.txt")), ("--out", &raw.p("gt2"))],
    );
    fails_with(&o, &["--gt-depth", "--source annotated"]);
    assert!(!raw.p("gt2").exists());
}

#[test]
fn velodyne_only_options_are_refused_where_they_cannot_apply() {
    let raw = Raw::new();
    // A raw root evaluated on eigen_benchmark reads annotated maps: --gt-depth cannot apply.
    fails_with(
        &raw.eval(&raw.p("raw"), &["--eval-split", "eigen_benchmark", "--gt-depth", "camera"]),
        &["--gt-depth", "annotated"],
    );
    // Dense maps record no options: --gt-depth cannot be honoured.
    let dense = raw.p("dense");
    std::fs::create_dir(&dense).unwrap();
    for i in 0..2 {
        npy::write(&dense.join(format!("{i:06}.npy")), &[8, 16], &vec![10f32; 8 * 16]).unwrap();
    }
    fails_with(&raw.eval(&dense, &["--legacy-sub2ind"]), &["--legacy-sub2ind", "dense"]);
}

/// A change to the text of `kitti_gt.json`.
type Edit = Box<dyn Fn(&str) -> String>;

/// Rewrites `kitti_gt.json` of `gt` with `f` applied to its text.
fn edit_marker(gt: &Path, f: impl Fn(&str) -> String) {
    let p = gt.join("kitti_gt.json");
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(&p, f(&text)).unwrap();
}

#[test]
fn the_folder_marker_is_validated() {
    let raw = Raw::new();
    let cases: Vec<(Edit, Vec<&str>)> = vec![
        (Box::new(|_| "{not json".to_string()), vec!["kitti_gt.json", "not valid JSON"]),
        (Box::new(|t| t.replace("\"gt_depth\": \"lidar\", ", "")), vec!["kitti_gt.json", "missing field \"gt_depth\""]),
        (Box::new(|t| t.replace("\"version\": 1", "\"version\": 2")), vec!["kitti_gt.json", "version 2", "version 1"]),
        (Box::new(|t| t.replace("\"n_frames\": 2", "\"n_frames\": 3")), vec!["kitti_gt.json", "3 frames", "2"]),
        (
            Box::new(|t| t.replace("\"format\": \"kitti-eval-gt\"", "\"format\": \"other\"")),
            vec!["kitti_gt.json", "\"other\""],
        ),
        (
            Box::new(|t| t.replace("\"gt_depth\": \"lidar\"", "\"gt_depth\": \"laser\"")),
            vec!["kitti_gt.json", "gt_depth", "\"laser\""],
        ),
        (
            Box::new(|t| t.replace("\"legacy_sub2ind\": false", "\"legacy_sub2ind\": 0")),
            vec!["kitti_gt.json", "legacy_sub2ind"],
        ),
        (Box::new(|t| t.replace('}', ", \"extra\": 1}")), vec!["kitti_gt.json", "unknown field \"extra\""]),
        (
            Box::new(|t| t.replace('}', ", \"source\": \"velodyne\"}")),
            vec!["kitti_gt.json", "\"source\" appears twice"],
        ),
    ];
    for (k, (edit, needles)) in cases.iter().enumerate() {
        let gt = raw.export(&format!("gt{k}"), &[]);
        edit_marker(&gt, edit);
        fails_with(&raw.eval(&gt, &[]), needles);
        assert!(kitti_eval::gt::ExportedGt::load(&gt).is_err(), "case {k}");
    }
}

// ---------------------------------------------------------------- 2. output files

/// A folder with the fixture of `Raw` and `eval` writing `--json` to `json`.
fn eval_json_to(raw: &Raw, json: &Path) -> Output {
    let gt = raw.p("raw");
    run(&["eval"], &[("--pred", &raw.p("pred.npy")), ("--gt", &gt), ("--split", &raw.p("split.txt")), ("--json", json)])
}

#[test]
fn json_onto_a_symlink_writes_the_target_and_keeps_the_link() {
    let raw = Raw::new();
    let real = raw.p("reports");
    std::fs::create_dir(&real).unwrap();
    std::fs::write(real.join("r.json"), "old").unwrap();
    std::fs::set_permissions(real.join("r.json"), std::fs::Permissions::from_mode(0o640)).unwrap();
    let link = raw.p("latest.json");
    std::os::unix::fs::symlink("reports/r.json", &link).unwrap();
    succeeds(&eval_json_to(&raw, &link));
    assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the link was replaced");
    let doc = std::fs::read_to_string(real.join("r.json")).unwrap();
    assert!(doc.contains("\"abs_rel\""), "{doc}");
    // Replacing a file keeps its permission bits.
    assert_eq!(std::fs::metadata(real.join("r.json")).unwrap().permissions().mode() & 0o777, 0o640);
    assert_eq!(listing(&real), vec!["r.json"]);
    // A dangling link: its target is created.
    let dangling = raw.p("next.json");
    std::os::unix::fs::symlink("reports/new.json", &dangling).unwrap();
    succeeds(&eval_json_to(&raw, &dangling));
    assert!(std::fs::symlink_metadata(&dangling).unwrap().file_type().is_symlink());
    assert!(std::fs::read_to_string(real.join("new.json")).unwrap().contains("\"abs_rel\""));
}

#[test]
fn new_files_get_the_umask_mode_not_0600() {
    let raw = Raw::new();
    // A file created by this process shows the umask the child inherits.
    let probe = raw.p("probe");
    std::fs::File::create(&probe).unwrap();
    let expected = std::fs::metadata(&probe).unwrap().permissions().mode() & 0o777;
    let json = raw.p("r.json");
    succeeds(&eval_json_to(&raw, &json));
    assert_eq!(std::fs::metadata(&json).unwrap().permissions().mode() & 0o777, expected);
    let gt = raw.export("gt", &[]);
    for name in ["kitti_gt.json", "depth.npy", "index.tsv"] {
        assert_eq!(std::fs::metadata(gt.join(name)).unwrap().permissions().mode() & 0o777, expected, "{name}");
    }
}

#[test]
fn json_into_a_fifo_is_written_through() {
    let raw = Raw::new();
    let fifo = raw.p("fifo");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let (tx, rx) = std::sync::mpsc::channel();
    let reader_path = fifo.clone();
    std::thread::spawn(move || {
        let _ = tx.send(std::fs::read_to_string(&reader_path));
    });
    let o = eval_json_to(&raw, &fifo);
    let kind = std::fs::symlink_metadata(&fifo).unwrap().file_type();
    succeeds(&o);
    assert!(kind.is_fifo(), "the fifo was replaced by a regular file");
    let got = rx.recv_timeout(std::time::Duration::from_secs(20)).expect("reader finished").unwrap();
    assert!(got.contains("\"abs_rel\""), "{got}");
}

/// A character device equal to /dev/full (major 1, minor 7) in `dir`, when this process may make one.
fn dev_full_in(dir: &Path) -> Option<PathBuf> {
    let p = dir.join("full");
    let ok = Command::new("mknod")
        .arg(&p)
        .args(["c", "1", "7"])
        .stderr(std::process::Stdio::null())
        .status()
        .ok()?
        .success();
    (ok && std::fs::OpenOptions::new().write(true).open(&p).is_ok()).then_some(p)
}

#[test]
fn a_full_device_is_written_through_and_its_error_reported() {
    let raw = Raw::new();
    let dir = raw.p("out");
    std::fs::create_dir(&dir).unwrap();
    let Some(full) = dev_full_in(&dir) else {
        eprintln!("skipped: cannot create a character device here (needs root)");
        return;
    };
    fails_with(&eval_json_to(&raw, &full), &["full", "No space left on device"]);
    assert!(std::fs::symlink_metadata(&full).unwrap().file_type().is_char_device(), "the device node was replaced");
    // A failing --per-image leaves no --json behind (outputs are committed together), and no temporary.
    let json = dir.join("r.json");
    let o = run(
        &["eval"],
        &[
            ("--pred", &raw.p("pred.npy")),
            ("--gt", &raw.p("raw")),
            ("--split", &raw.p("split.txt")),
            ("--json", &json),
            ("--per-image", &full),
        ],
    );
    fails_with(&o, &["No space left on device"]);
    assert_eq!(listing(&dir), vec!["full"]);
}

#[test]
fn a_directory_as_output_is_refused() {
    let raw = Raw::new();
    let dir = raw.p("r.json");
    std::fs::create_dir(&dir).unwrap();
    fails_with(&eval_json_to(&raw, &dir), &["r.json", "directory"]);
    assert!(dir.is_dir() && listing(&dir).is_empty());
    assert_eq!(listing(raw.tmp.path()), vec!["pred.npy", "r.json", "raw", "split.txt"]);
}

// ---------------------------------------------------------------- 3. threads

#[test]
fn absurd_thread_counts_are_refused() {
    let raw = Raw::new();
    // 2000 > 1024: refused before any thread starts (100000 used to spawn them all).
    for n in ["2000", "100000"] {
        fails_with(&raw.eval(&raw.p("raw"), &["--threads", n]), &["--threads", n, "1024"]);
        let o = run(
            &["export-gt", "--threads", n],
            &[("--raw", &raw.p("raw")), ("--split", &raw.p("split.txt")), ("--out", &raw.p("gt"))],
        );
        fails_with(&o, &["--threads", n, "1024"]);
        assert!(!raw.p("gt").exists());
    }
    // Within the limit, more threads than frames is fine (clamped to the 2 frames).
    succeeds(&raw.eval(&raw.p("raw"), &["--threads", "1000"]));
}

// ---------------------------------------------------------------- 4. .npy headers

fn npy_with_header(version: u8, dict: &str, data: &[u8]) -> Vec<u8> {
    let mut b = b"\x93NUMPY".to_vec();
    b.extend_from_slice(&[version, 0]);
    if version == 1 {
        b.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    } else {
        b.extend_from_slice(&(dict.len() as u32).to_le_bytes());
    }
    b.extend_from_slice(dict.as_bytes());
    b.extend_from_slice(data);
    b
}

fn format_error(r: kitti_eval::Result<npy::ArrayF32>) -> String {
    match r {
        Err(e @ Error::Format { .. }) => e.to_string(),
        other => panic!("expected a format error, got {other:?}"),
    }
}

#[test]
fn npy_headers_follow_numpy_exactly() {
    let p = Path::new("x.npy");
    let data = [0u8; 8];
    // What numpy writes, and spacing/quoting variants numpy reads.
    for dict in [
        "{'descr': '<f4', 'fortran_order': False, 'shape': (2,), }\n",
        "{\"descr\": \"<f4\", \"fortran_order\": False, \"shape\": (2,)}",
        "{'shape': (2,), 'fortran_order': False, 'descr': '<f4'}   \n",
        "{ 'descr' : '<f4' , 'fortran_order' : False , 'shape' : ( 2 , ) , }",
    ] {
        let a = npy::parse_f32(p, &npy_with_header(1, dict, &data)).unwrap_or_else(|e| panic!("{dict:?}: {e}"));
        assert_eq!(a.shape, vec![2]);
    }
    let refused: [(&str, &str); 9] = [
        ("{'descr': '<f4', 'fortran_order': False, 'shape': (2,), 'extra': 1}", "unknown key 'extra'"),
        ("{'descr': '<f4', 'descr': '<f8', 'fortran_order': False, 'shape': (2,)}", "'descr' appears twice"),
        ("{'descr': '<f4', 'shape': (2,), 'shape': (1,)}", "'shape' appears twice"),
        ("{'descr': '<f4', 'shape': (2,)}", "no 'fortran_order'"),
        ("{'descr': '<f4', 'fortran_order': 0, 'shape': (2,)}", "'fortran_order' must be True or False"),
        ("{'descr': '<f4', 'fortran_order': False, 'shape': [2]}", "'shape' must be a tuple"),
        ("{'descr': '<f4', 'fortran_order': False, 'shape': (2,)} junk", "after the header dict"),
        ("{'descr': '<f4', 'fortran_order': False, 'shape': (2,),,}", "not a valid .npy header"),
        ("{'xdescr': '<f4', 'fortran_order': False, 'shape': (2,)}", "unknown key 'xdescr'"),
    ];
    for (dict, needle) in refused {
        let e = format_error(npy::parse_f32(p, &npy_with_header(1, dict, &data)));
        assert!(e.contains(needle) && e.contains("x.npy"), "{dict:?}: {e}");
    }
    // NumPy decodes version 1.0/2.0 headers as Latin-1: a byte such as 0xE9 inside 'descr' is an
    // unsupported dtype (found by fuzzing: it used to split a character and panic).
    let mut b = npy_with_header(1, "{'descr': '<f4', 'fortran_order': False, 'shape': (2,), }\n", &data);
    b[22] = 0xE9; // the 'f' of '<f4'
    assert!(format_error(npy::parse_f32(p, &b)).contains("unsupported dtype"));
    // Versions 1.0, 2.0, 3.0 only (numpy refuses any other, e.g. 1.1).
    let dict = "{'descr': '<f4', 'fortran_order': False, 'shape': (2,), }\n";
    for v in [2u8, 3] {
        assert_eq!(npy::parse_f32(p, &npy_with_header(v, dict, &data)).unwrap().shape, vec![2]);
    }
    let mut b = npy_with_header(1, dict, &data);
    b[7] = 1;
    assert!(format_error(npy::parse_f32(p, &b)).contains("version 1.1"));
}

#[test]
fn boolean_predictions_are_refused() {
    let raw = Raw::new();
    let dict = "{'descr': '|b1', 'fortran_order': False, 'shape': (2, 8, 16), }\n";
    let bytes = npy_with_header(1, dict, &[1u8; 2 * 8 * 16]);
    let e = format_error(npy::parse_f32(Path::new("mask.npy"), &bytes));
    assert!(e.contains("mask.npy") && e.contains("boolean"), "{e}");
    std::fs::write(raw.p("pred.npy"), &bytes).unwrap();
    fails_with(&raw.eval(&raw.p("raw"), &[]), &["pred.npy", "boolean"]);
}

// ---------------------------------------------------------------- 5. calibration and split files

#[test]
fn calibration_is_parsed_strictly() {
    let p = Path::new("calib_cam_to_cam.txt");
    let e = CalibFile::parse(p, "S_rect_02: 1242 375\nR_rect_00: 1 0 0 0 1 0 0 0 1\nS_rect_02: 1200 360\n")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("calib_cam_to_cam.txt") && e.contains("line 3") && e.contains("S_rect_02") && e.contains("line 1"),
        "{e}"
    );
    // A mistyped number is named as such (key, token, line), not reported as a missing key.
    let c = CalibFile::parse(
        p,
        "calib_time: 09-Jan-2012 13:57:47\nP_rect_02: 7.2e+02 0 6O0 45 0 700 180 0.2 0 0 1 0.003\n",
    )
    .unwrap();
    let e = c.get(p, "P_rect_02", 12).unwrap_err().to_string();
    assert!(
        e.contains("line 2") && e.contains("P_rect_02") && e.contains("\"6O0\"") && e.contains("not a number"),
        "{e}"
    );
    let c = CalibFile::parse(p, "T: 0 1.2.3 nan\n").unwrap();
    let e = c.get(p, "T", 3).unwrap_err().to_string();
    assert!(e.contains("`T`") && e.contains("\"1.2.3\""), "{e}");
    let c = CalibFile::parse(p, "T: 0 1 nan\n").unwrap();
    let e = c.get(p, "T", 3).unwrap_err().to_string();
    assert!(e.contains("`T`") && e.contains("\"nan\"") && e.contains("finite"), "{e}");
    // A text value (calib_time) is fine as long as nobody asks for it as numbers.
    assert!(CalibFile::parse(p, "\u{feff}calib_time: 09-Jan-2012 13:57:47\nT: 1 2 3\n")
        .unwrap()
        .get(p, "T", 3)
        .is_ok());
    let e = CalibFile::parse(p, ": 1 2 3\n").unwrap_err().to_string();
    assert!(e.contains("line 1") && e.contains("empty key"), "{e}");
}

#[test]
fn calibration_errors_reach_the_command_line() {
    let raw = Raw::new();
    let cam = raw.p("raw/2011_09_26/calib_cam_to_cam.txt");
    let text = std::fs::read_to_string(&cam).unwrap();
    std::fs::write(&cam, text.replace("P_rect_02: 700", "P_rect_02: 7OO")).unwrap();
    fails_with(&raw.eval(&raw.p("raw"), &[]), &["calib_cam_to_cam.txt", "P_rect_02", "\"7OO\""]);
    std::fs::write(&cam, format!("{text}R_rect_00: 1 0 0 0 1 0 0 0 1\n")).unwrap();
    fails_with(&raw.eval(&raw.p("raw"), &[]), &["calib_cam_to_cam.txt", "R_rect_00", "twice"]);
}

#[test]
fn a_byte_order_mark_at_the_start_of_a_split_is_stripped() {
    let p = Path::new("split.txt");
    let with_bom = split::parse_split(p, "\u{feff}2011_09_26/2011_09_26_drive_0001_sync 0 l\n").unwrap();
    let plain = split::parse_split(p, "2011_09_26/2011_09_26_drive_0001_sync 0 l\n").unwrap();
    assert_eq!(with_bom, plain);
    assert_eq!(with_bom[0].date(), "2011_09_26");
    // Anywhere else an invisible character in a path is an error naming the line.
    let e = split::parse_split(
        p,
        "2011_09_26/2011_09_26_drive_0001_sync 0 l\n2011_09_26/\u{feff}2011_09_26_drive_0001_sync 1 l\n",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("split.txt") && e.contains("line 2") && e.contains("U+FEFF"), "{e}");
    // Through the command line: the BOM'd split evaluates like the plain one.
    let raw = Raw::new();
    let text = std::fs::read_to_string(raw.p("split.txt")).unwrap();
    std::fs::write(raw.p("split.txt"), format!("\u{feff}{text}")).unwrap();
    succeeds(&raw.eval(&raw.p("raw"), &[]));
}

// ---------------------------------------------------------------- second probe (issue: 13 BAD, 25 WEAK)

/// A zip holding `data.npy` = `bytes`, stored (no compression), as `np.savez` writes it.
fn npz_of(path: &Path, bytes: &[u8]) {
    use std::io::Write;
    let mut z = zip::ZipWriter::new(std::fs::File::create(path).unwrap());
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    z.start_file("data.npy", opts).unwrap();
    z.write_all(bytes).unwrap();
    z.finish().unwrap();
}

/// `data.npy` of an object array `(n,)`: the `|O` header, then `pickle`.
fn object_npy(n: usize, pickle: &[u8]) -> Vec<u8> {
    let mut out = npy::header_bytes("|O", &[n]);
    out.extend_from_slice(pickle);
    out
}

#[test]
fn a_deeply_nested_pickle_is_a_named_error_not_a_crash() {
    // BAD 1: 1.2 KB compressed, a million nested 1-tuples around None. The recursive drop of the
    // nested values overflowed the stack (SIGSEGV, exit 139) in kitti-eval and in Python.
    let raw = Raw::new();
    let mut pickle = b"\x80\x02N".to_vec();
    pickle.extend(std::iter::repeat_n(0x85u8, 1_000_000));
    pickle.push(b'.');
    let deep = raw.p("deep.npz");
    npz_of(&deep, &object_npy(1, &pickle));
    let o = run(&["eval"], &[("--pred", &raw.p("pred.npy")), ("--gt", &deep)]);
    fails_with(&o, &["deep.npz", "nested deeper than 32 levels"]);
    let o = run(&["convert-gt", deep.to_str().unwrap()], &[("--out", &raw.p("gt"))]);
    fails_with(&o, &["nested deeper than 32 levels"]);
    assert!(!raw.p("gt").exists());
}

#[test]
fn nesting_that_dodges_the_depth_count_still_drops_without_recursion() {
    // Lists appended into each other after they were made (memo, then APPEND top-down) are not
    // re-measured; their drop must still not recurse. 200 000 empty lists are memoized, then
    // list k is appended into list k-1 (each check sees an empty list): one chain 200 000 deep,
    // then a STOP with values left on the stack.
    let raw = Raw::new();
    let n: u32 = 200_000;
    let mut p = b"\x80\x04".to_vec();
    for k in 0..n {
        p.push(b']');
        p.push(b'r');
        p.extend_from_slice(&k.to_le_bytes());
    }
    for k in 1..n {
        p.push(b'j');
        p.extend_from_slice(&(k - 1).to_le_bytes());
        p.push(b'j');
        p.extend_from_slice(&k.to_le_bytes());
        p.push(b'a');
    }
    p.push(b'.');
    let chain = raw.p("chain.npz");
    npz_of(&chain, &object_npy(1, &p));
    let o = run(&["eval"], &[("--pred", &raw.p("pred.npy")), ("--gt", &chain)]);
    // Refused by name (values left on the stack), not by a crash.
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.starts_with("kitti-eval: error: ") && e.contains("chain.npz"), "{e}");
}

#[test]
fn a_pickle_string_beyond_the_headers_bound_is_refused_before_it_is_inflated() {
    // WEAK: a 1.45 MB npz inflating to 1.49 GB peaked at 2.9 GB before its count error. The header
    // says one map; a BINBYTES8 of 2 GiB cannot be one map (at most 2^24 px of f8 = 128 MiB), so
    // it is refused from its length prefix, with no byte of it read.
    let raw = Raw::new();
    let mut p = b"\x80\x04\x8e".to_vec();
    p.extend_from_slice(&(2u64 << 30).to_le_bytes());
    p.extend_from_slice(b"only a few bytes");
    let big = raw.p("big.npz");
    npz_of(&big, &object_npy(1, &p));
    let o = run(&["eval"], &[("--pred", &raw.p("pred.npy")), ("--gt", &big)]);
    fails_with(&o, &["big.npz", "beyond what the array's header allows", "before inflating"]);
}

#[test]
fn a_fifo_as_a_prediction_file_is_refused_not_waited_on() {
    // BAD 12: a FIFO named 000000.npy in the prediction folder hung kitti-eval forever.
    let raw = Raw::new();
    let pred = raw.p("pc");
    std::fs::create_dir(&pred).unwrap();
    npy::write(&pred.join("000001.npy"), &[8, 16], &[0.05f32; 128]).unwrap();
    assert!(Command::new("mkfifo").arg(pred.join("000000.npy")).status().unwrap().success());
    let mut child = Command::new(env!("CARGO_BIN_EXE_kitti-eval"))
        .args(["eval", "--pred"])
        .arg(&pred)
        .arg("--gt")
        .arg(raw.p("raw"))
        .arg("--split")
        .arg(raw.p("split.txt"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > std::time::Duration::from_secs(60) {
            child.kill().unwrap();
            panic!("kitti-eval waited on the FIFO");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    fails_with(&child.wait_with_output().unwrap(), &["000000.npy", "not a regular file"]);
}

#[test]
fn an_oxts_latitude_beyond_the_poles_is_named() {
    // WEAK: latitude 95 gave "metrics are not finite", naming no file or value.
    let tmp = tempfile::tempdir().unwrap();
    let date = tmp.path().join("2011_01_01");
    let write = |p: PathBuf, t: &str| {
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, t).unwrap();
    };
    write(date.join("calib_imu_to_velo.txt"), "R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n");
    write(date.join("calib_velo_to_cam.txt"), "R: 0 -1 0 0 0 -1 1 0 0\nT: 0 0 0\n");
    write(
        date.join("calib_cam_to_cam.txt"),
        "R_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_02: 700 0 600 0 0 700 180 0 0 0 1 0\n",
    );
    let drive = date.join("2011_01_01_drive_0001_sync");
    for i in 0..6 {
        let lat = if i == 3 { 95.0 } else { 49.0 };
        write(drive.join(format!("oxts/data/{i:010}.txt")), &format!("{lat} 8.4 100 0 0 0"));
    }
    let traj = tmp.path().join("traj.txt");
    std::fs::write(&traj, "1 0 0 0 0 1 0 0 0 0 1 0\n".repeat(6)).unwrap();
    let o = run(&["pose", "--gt-format", "oxts"], &[("--pred", &traj), ("--gt", &drive)]);
    fails_with(&o, &["0000000003.txt", "latitude 95", "(-90, 90)"]);
}

#[test]
fn a_trajectory_scaled_by_1e300_scores_like_the_original() {
    // WEAK: translations x 1e300 overflowed sum(p.p) and were scored as a camera standing still.
    use kitti_eval::pose::evaluate_pose;
    let gt: Vec<[[f64; 4]; 4]> = (0..8)
        .map(|k| {
            let (s, c) = (0.1 * k as f64).sin_cos();
            [[c, 0.0, s, 2.0 * s], [0.0, 1.0, 0.0, 0.1 * k as f64], [-s, 0.0, c, 3.0 * k as f64], [0.0, 0.0, 0.0, 1.0]]
        })
        .collect();
    // A prediction that is off (so the metrics are not zero), then the same scaled by 1e300.
    let pred: Vec<[[f64; 4]; 4]> = gt
        .iter()
        .enumerate()
        .map(|(k, m)| {
            let mut m = *m;
            m[0][3] += 0.05 * (k % 3) as f64;
            m
        })
        .collect();
    let huge: Vec<[[f64; 4]; 4]> = pred
        .iter()
        .map(|m| {
            let mut m = *m;
            for row in m.iter_mut().take(3) {
                row[3] *= 1e300;
            }
            m
        })
        .collect();
    let a = evaluate_pose(&gt, &pred).unwrap();
    let b = evaluate_pose(&gt, &huge).unwrap();
    assert!(a.snippet_ate_mean > 1e-3 && a.ate_rmse > 1e-3, "{a:?}");
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-9 * x.abs().max(1e-12);
    assert!(close(a.snippet_ate_mean, b.snippet_ate_mean) && close(a.ate_rmse, b.ate_rmse), "{a:?}\n{b:?}");
    assert!(close(a.sim3_scale * 1e-300, b.sim3_scale), "{} vs {}", a.sim3_scale, b.sim3_scale);
}

#[test]
fn json_onto_an_input_is_refused_and_the_input_kept() {
    // BAD 11: --json pc/000000.npy destroyed the prediction it was scoring, exit 0.
    let raw = Raw::new();
    let pred = raw.p("pc");
    std::fs::create_dir(&pred).unwrap();
    for i in 0..2 {
        npy::write(&pred.join(format!("{i:06}.npy")), &[8, 16], &[0.05f32; 128]).unwrap();
    }
    let victim = pred.join("000000.npy");
    let before = std::fs::read(&victim).unwrap();
    let paths = |json: &Path| {
        run(
            &["eval"],
            &[("--pred", &pred), ("--gt", &raw.p("raw")), ("--split", &raw.p("split.txt")), ("--json", json)],
        )
    };
    fails_with(&paths(&victim), &["--json", "000000.npy", "input"]);
    assert_eq!(std::fs::read(&victim).unwrap(), before);
    // Onto the split file, or onto the stack given as --pred, as well.
    fails_with(&paths(&raw.p("split.txt")), &["--json", "split.txt", "destroy the input"]);
    fails_with(&raw.eval(&raw.p("raw"), &["--json", raw.p("pred.npy").to_str().unwrap()]), &["--pred"]);
    // A new file inside the prediction folder could shadow a prediction: refused too.
    fails_with(&paths(&pred.join("000002.npy")), &["inside the input folder"]);
    assert_eq!(listing(&pred), vec!["000000.npy", "000001.npy"]);
    // Into an export-gt folder as well.
    let gt = raw.export("gt", &[]);
    let before = listing(&gt);
    let o = run(&["eval"], &[("--pred", &raw.p("pred.npy")), ("--gt", &gt), ("--json", &gt.join("depth.npy"))]);
    fails_with(&o, &["inside the input folder", "--gt"]);
    assert_eq!(listing(&gt), before);
    // kitti-eval pose: --json onto --pred.
    let traj = raw.p("traj.txt");
    let line = "1 0 0 0 0 1 0 0 0 0 1 0\n";
    std::fs::write(&traj, line.repeat(6)).unwrap();
    let o = run(&["pose"], &[("--pred", &traj), ("--gt", &traj), ("--json", &traj)]);
    fails_with(&o, &["--json", "traj.txt", "destroy the input"]);
    assert_eq!(std::fs::read_to_string(&traj).unwrap(), line.repeat(6));
}

#[test]
fn one_path_for_two_outputs_is_refused() {
    // WEAK: --json same.out --per-image same.out kept only the CSV.
    let raw = Raw::new();
    let same = raw.p("same.out");
    fails_with(
        &raw.eval(&raw.p("raw"), &["--json", same.to_str().unwrap(), "--per-image", same.to_str().unwrap()]),
        &["--per-image", "--json", "same file"],
    );
    assert!(!same.exists());
    // A symlink to the other output is the same file.
    let link = raw.p("link.out");
    std::os::unix::fs::symlink("same.out", &link).unwrap();
    fails_with(
        &raw.eval(&raw.p("raw"), &["--json", same.to_str().unwrap(), "--per-image", link.to_str().unwrap()]),
        &["same file"],
    );
    // Devices are written through: /dev/null twice is fine.
    succeeds(&raw.eval(&raw.p("raw"), &["--json", "/dev/null", "--per-image", "/dev/null"]));
}

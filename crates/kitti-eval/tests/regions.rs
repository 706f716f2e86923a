//! `eval --regions ROOT`: the metrics over moving and static pixels, end to end (library and
//! command line), and the named errors of bad masks.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use kitti_eval::evaluate::{evaluate, EvalOptions};
use kitti_eval::gt::{GtFrame, GtRequest, GtSource};
use kitti_eval::predictions::{PredFrame, Predictions};
use kitti_eval::protocol::PredKind;
use kitti_eval::regions::Region;
use kitti_eval::split::SplitEntry;
use kitti_eval::{npy, png16, Crop, Error};

const DRIVE: &str = "2011_09_26/2011_09_26_drive_0001_sync";
const H: usize = 2;
const W: usize = 4;

/// Writes the mask of `DRIVE` frame `frame`, camera 2, under `root`.
fn write_mask(root: &Path, frame: u32, h: usize, w: usize, ids: &[u16]) -> PathBuf {
    let dir = root.join(DRIVE).join("moving_02/data");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("{frame:010}.png"));
    std::fs::write(&path, png16::encode(w, h, ids)).unwrap();
    path
}

fn entry(frame: u32, line_no: usize) -> SplitEntry {
    SplitEntry { drive: DRIVE.into(), frame, side: 'l', line_no }
}

/// Two 2×4 frames with ground truth 10 m everywhere. Frame 0's prediction is 5 m on the left
/// half and 10 m on the right, its mask marks the right half moving; frame 1 predicts 5 m
/// everywhere and has no mover.
struct Fixture {
    tmp: tempfile::TempDir,
}

impl Fixture {
    fn new() -> Fixture {
        let f = Fixture { tmp: tempfile::tempdir().unwrap() };
        write_mask(&f.masks(), 0, H, W, &[0, 0, 4, 4, 0, 0, 9, 9]);
        write_mask(&f.masks(), 1, H, W, &[0; H * W]);
        f
    }

    fn masks(&self) -> PathBuf {
        self.tmp.path().join("masks")
    }

    fn preds() -> Predictions {
        Predictions::Frames(vec![
            PredFrame { height: H, width: W, data: vec![5.0, 5.0, 10.0, 10.0, 5.0, 5.0, 10.0, 10.0] },
            PredFrame { height: H, width: W, data: vec![5.0; H * W] },
        ])
    }

    fn gt() -> GtSource {
        GtSource::in_memory(vec![GtFrame::from_dense(H, W, &[10.0; H * W]); 2], &GtRequest::default()).unwrap()
    }

    fn options(&self) -> EvalOptions {
        EvalOptions {
            pred_kind: Some(PredKind::Depth),
            crop: Some(Crop::None),
            threads: 1,
            regions: Some(self.masks()),
            ..EvalOptions::default()
        }
    }
}

#[test]
fn regions_use_the_all_pixel_ratio_and_skip_frames_without_movers() {
    // Frame 0: median(g) = 10, median(p) = median(5, 5, 10, 10, …) = 7.5, ratio 4/3: the static
    // half becomes 20/3 m (abs_rel 1/3, pred/gt 2/3), the moving half 40/3 m (abs_rel 1/3, pred/gt
    // 4/3). Frame 1: ratio 2 makes every pixel exact, and it has no moving pixel, so `moving` is
    // frame 0 alone (1 frame, 1 skipped, 4 pixels) while `static` averages frame 0's 1/3 and
    // frame 1's 0 (abs_rel 1/6, pred/gt (2/3 + 1)/2 = 5/6) over 4 + 8 = 12 pixels.
    let f = Fixture::new();
    let split = [entry(0, 1), entry(1, 2)];
    let report = evaluate(&Fixture::preds(), &Fixture::gt(), Some(&split), &f.options()).unwrap();
    let regions = report.regions.as_ref().unwrap();
    let mv = regions.get(Region::Moving);
    assert_eq!((mv.frames, mv.frames_skipped, mv.pixels), (1, 1, 4));
    assert!((mv.mean.abs_rel - 1.0 / 3.0).abs() < 1e-15 && (mv.pred_over_gt - 4.0 / 3.0).abs() < 1e-15);
    let st = regions.get(Region::Static);
    assert_eq!((st.frames, st.frames_skipped, st.pixels), (2, 0, 12));
    assert!((st.mean.abs_rel - 1.0 / 6.0).abs() < 1e-15 && (st.pred_over_gt - 5.0 / 6.0).abs() < 1e-15);
    // Every ratio 4/3 or 2/3 ≥ 1.25 fails a1 for frame 0; frame 1 is exact.
    assert_eq!((mv.mean.a1, st.mean.a1), (0.0, 0.5));
    assert!(report.frames[1].regions.unwrap().get(Region::Moving).is_none());
    // The all-pixel numbers do not depend on the masks.
    let plain =
        evaluate(&Fixture::preds(), &Fixture::gt(), Some(&split), &EvalOptions { regions: None, ..f.options() })
            .unwrap();
    assert_eq!((plain.mean, plain.ratio_median), (report.mean, report.ratio_median));
    assert!(plain.regions.is_none() && plain.frames.iter().all(|r| r.regions.is_none()));
}

#[test]
fn crop_applies_to_the_mask_as_to_the_ground_truth() {
    // Garg crop of a 2×4 map keeps rows 0..1 (0.408·2 = 0 .. 0.99·2 = 1) and columns 0..3
    // (0.036·4 = 0 .. 0.964·4 = 3): pixels 0, 1, 2. The moving pixels 3 and 7 lie outside, so
    // frame 0 has no moving pixel inside the crop and is skipped.
    let f = Fixture::new();
    write_mask(&f.masks(), 0, H, W, &[0, 0, 0, 1, 0, 0, 0, 1]);
    let split = [entry(0, 1), entry(1, 2)];
    let opts = EvalOptions { crop: Some(Crop::Garg), ..f.options() };
    let report = evaluate(&Fixture::preds(), &Fixture::gt(), Some(&split), &opts).unwrap();
    let regions = report.regions.unwrap();
    assert_eq!(regions.get(Region::Moving).frames, 0);
    assert_eq!(regions.get(Region::Moving).frames_skipped, 2);
    assert_eq!(regions.get(Region::Static).pixels, 6);
}

#[test]
fn bad_masks_are_named_errors() {
    let f = Fixture::new();
    let split = [entry(0, 1), entry(1, 2)];
    let run = |split: Option<&[SplitEntry]>| evaluate(&Fixture::preds(), &Fixture::gt(), split, &f.options());

    // A mask of another size: the path and both sizes.
    let path = write_mask(&f.masks(), 1, 3, 4, &[0; 12]);
    match run(Some(&split)).unwrap_err() {
        Error::MaskSize { path: p, expected_height_px: 2, expected_width_px: 4, height_px: 3, width_px: 4, frame } => {
            assert_eq!(p, path);
            assert!(frame.contains("split line 2"), "{frame}");
        }
        e => panic!("expected MaskSize, got {e}"),
    }
    // A missing mask: the path and the split line.
    std::fs::remove_file(&path).unwrap();
    let e = run(Some(&split)).unwrap_err();
    assert!(matches!(&e, Error::NotFound { path: p, .. } if *p == path), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("split line 2") && msg.contains("drive_0001_sync 0000000001 l"), "{msg}");
    // An RGB PNG: named by its colour type.
    let mut rgb = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut rgb, W as u32, H as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header().unwrap().write_image_data(&[0u8; 3 * H * W]).unwrap();
    }
    std::fs::write(&path, rgb).unwrap();
    let msg = run(Some(&split)).unwrap_err().to_string();
    assert!(msg.contains("0000000001.png") && msg.contains("grayscale") && msg.contains("Rgb"), "{msg}");
    // No split lines to find masks by.
    let e = run(None).unwrap_err();
    assert!(matches!(e, Error::RegionsNeedSplit { gt_kind: "in-memory", .. }), "{e}");
    assert!(e.to_string().contains("needs --split"), "{e}");
}

#[test]
fn an_8_bit_mask_reads_like_a_16_bit_one() {
    // The same ids as an 8-bit grey PNG give the same report.
    let f = Fixture::new();
    let split = [entry(0, 1), entry(1, 2)];
    let want = evaluate(&Fixture::preds(), &Fixture::gt(), Some(&split), &f.options()).unwrap();
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, W as u32, H as u32);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header().unwrap().write_image_data(&[0, 0, 4, 4, 0, 0, 9, 9]).unwrap();
    }
    std::fs::write(f.masks().join(DRIVE).join("moving_02/data/0000000000.png"), bytes).unwrap();
    let got = evaluate(&Fixture::preds(), &Fixture::gt(), Some(&split), &f.options()).unwrap();
    assert_eq!(got.regions, want.regions);
}

// ---- the command line

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kitti-eval")).args(args).output().unwrap()
}

/// The fixture as files: dense GT `gt/00000i.npy`, predictions `pred/00000i.npy`, `split.txt`.
fn cli_fixture(f: &Fixture) -> [String; 3] {
    let d = f.tmp.path();
    std::fs::create_dir_all(d.join("gt")).unwrap();
    std::fs::create_dir_all(d.join("pred")).unwrap();
    let Predictions::Frames(preds) = Fixture::preds() else { unreachable!() };
    for (i, p) in preds.iter().enumerate() {
        npy::write(&d.join(format!("gt/{i:06}.npy")), &[H, W], &[10f32; H * W]).unwrap();
        npy::write(&d.join(format!("pred/{i:06}.npy")), &[H, W], &p.data).unwrap();
    }
    std::fs::write(d.join("split.txt"), format!("{DRIVE} 0 l\n{DRIVE} 1 l\n")).unwrap();
    ["gt", "pred", "split.txt"].map(|n| d.join(n).display().to_string())
}

#[test]
fn cli_adds_rows_columns_and_keys_and_changes_nothing_else() {
    let f = Fixture::new();
    let [gt, pred, split] = cli_fixture(&f);
    let masks = f.masks().display().to_string();
    let d = f.tmp.path();
    let base = ["eval", "--pred-kind", "depth", "--crop", "none", "--gt", &gt, "--pred", &pred, "--split", &split];
    let out = |name: &str| d.join(name).display().to_string();
    let (j0, c0, j1, c1) = (out("a.json"), out("a.csv"), out("b.json"), out("b.csv"));
    let plain = run(&[&base[..], &["--json", &j0, "--per-image", &c0]].concat());
    let with = run(&[&base[..], &["--json", &j1, "--per-image", &c1, "--regions", &masks]].concat());
    assert!(plain.status.success() && with.status.success(), "{}", String::from_utf8_lossy(&with.stderr));

    // Text: the region table sits between the reference block and the protocol lines; removing
    // it gives the plain text back.
    let (t0, t1) = (String::from_utf8(plain.stdout).unwrap(), String::from_utf8(with.stdout).unwrap());
    let start = t1.find("\nkitti-eval regions: ").expect("region table");
    let end = t1.find("kitti-eval protocol: ").unwrap();
    assert_eq!(format!("{}{}", &t1[..start], &t1[end..]), t0);
    let table: Vec<&str> = t1[start..end].lines().collect();
    assert!(table[1].contains(&format!("masks={masks}")), "{t1}");
    assert!(table[3].starts_with("     all |"), "{t1}");
    // moving: abs_rel 1/3, 1 frame, 1 skipped, 4 pixels, pred/gt 4/3 (see the library test).
    assert!(table[4].starts_with("  moving |    0.333 |"), "{t1}");
    assert!(table[4].ends_with("|        1 |        1 |          4 |    1.333"), "{t1}");
    assert!(table[5].ends_with("|        2 |        0 |         12 |    0.833"), "{t1}");

    // JSON: a "regions" object after "n_frames" and one per image; nothing else differs.
    let (doc0, doc1) = (std::fs::read_to_string(&j0).unwrap(), std::fs::read_to_string(&j1).unwrap());
    let lines1: Vec<&str> = doc1.lines().collect();
    let at = lines1.iter().position(|l| l.starts_with("  \"regions\": ")).expect("regions");
    assert!(lines1[at - 1].starts_with("  \"n_frames\": 2"), "{doc1}");
    assert!(
        // 1/3 up to rounding (40/3 m is computed as 10 · 4/3).
        lines1[at].starts_with("  \"regions\": {\"moving\": {\"abs_rel\": 0.33333333333333")
            && lines1[at]
                .contains("\"frames\": 1, \"frames_skipped\": 1, \"pixels\": 4, \"pred_over_gt\": 1.3333333333333333}")
            && lines1[at].ends_with(&format!("\"root\": \"{masks}\"}},")),
        "{doc1}"
    );
    let stripped: Vec<String> = lines1
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != at)
        .map(|(_, l)| match l.find(", \"regions\": {") {
            Some(k) => format!("{}}}{}", &l[..k], if l.ends_with(',') { "," } else { "" }),
            None => l.to_string(),
        })
        .collect();
    assert_eq!(stripped.join("\n") + "\n", doc0);
    assert!(doc1.contains("\"regions\": {\"moving\": null, \"static\": {\"abs_rel\": 0.0, "), "{doc1}");

    // CSV: 2 × 9 columns after the old ones; frame 1 has 0 moving pixels and empty moving cells.
    let (csv0, csv1) = (std::fs::read_to_string(&c0).unwrap(), std::fs::read_to_string(&c1).unwrap());
    for (l0, l1) in csv0.lines().zip(csv1.lines()) {
        assert_eq!(&l1[..l0.len()], l0);
        assert_eq!(l1[l0.len()..].matches(',').count(), 18, "{l1}");
    }
    let header = csv1.lines().next().unwrap();
    assert!(header.ends_with(",a3,moving_pixels,moving_pred_over_gt,moving_abs_rel,moving_sq_rel,moving_rmse,moving_rmse_log,moving_a1,moving_a2,moving_a3,static_pixels,static_pred_over_gt,static_abs_rel,static_sq_rel,static_rmse,static_rmse_log,static_a1,static_a2,static_a3"), "{header}");
    let row1 = csv1.lines().nth(2).unwrap();
    assert!(row1.contains(",0,,,,,,,,,8,1,0,"), "{row1}");
}

#[test]
fn cli_errors_name_the_problem() {
    let f = Fixture::new();
    let [gt, pred, split] = cli_fixture(&f);
    let masks = f.masks().display().to_string();
    let base = ["eval", "--pred-kind", "depth", "--gt", &gt, "--pred", &pred, "--regions", &masks];
    let fails_with = |o: Output, needles: &[&str]| {
        let e = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(o.status.code(), Some(1), "{e}");
        assert!(e.starts_with("kitti-eval: error: ") && !e.contains("panicked"), "{e}");
        for n in needles {
            assert!(e.contains(n), "stderr lacks {n:?}: {e}");
        }
    };
    // Dense maps without a split name no frames.
    fails_with(run(&base), &["--regions", "needs --split", "dense-maps"]);
    let with_split = [&base[..], &["--split", &split]].concat();
    write_mask(&f.masks(), 0, 3, 5, &[0; 15]);
    fails_with(run(&with_split), &["moving_02/data/0000000000.png", "is 3x5", "ground truth is 2x4", "split line 1"]);
    std::fs::remove_file(f.masks().join(DRIVE).join("moving_02/data/0000000000.png")).unwrap();
    fails_with(run(&with_split), &["0000000000.png: file not found", "split line 1"]);
    let missing = f.tmp.path().join("nowhere").display().to_string();
    let mut args = with_split.clone();
    let k = args.iter().position(|a| *a == masks.as_str()).unwrap();
    args[k] = &missing;
    fails_with(run(&args), &["nowhere: file not found", "--regions must be the folder"]);
}

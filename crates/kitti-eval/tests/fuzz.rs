//! Arbitrary and mutated bytes fed to every reader (npy, PNG, velodyne scans, calibration, split
//! files, the `export-gt` folder and its `kitti_gt.json`): each returns `Ok` or a named error (a
//! [`Error::Format`] naming the file, or another variant with a message), never panics.
//!
//! Budget: `FUZZ_CASES` cases per property (fast enough for every `cargo test`); set
//! `PROPTEST_CASES` for a longer run, as `make fuzz` does (4096, release build).

use std::path::Path;

use proptest::prelude::*;

use kitti_eval::calib::{camera_calib, CalibFile};
use kitti_eval::gt::{parse_export_meta, ExportedGt, GtRequest, GtSource};
use kitti_eval::predictions::{read_frame_file, Predictions};
use kitti_eval::velodyne::{GtDepth, GtScratch};
use kitti_eval::{npy, png16, split, velodyne, Error};

/// Cases per property without `PROPTEST_CASES`.
const FUZZ_CASES: u32 = 128;

fn config() -> ProptestConfig {
    let cases = std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(FUZZ_CASES);
    ProptestConfig { cases, failure_persistence: None, ..ProptestConfig::default() }
}

/// Ok, or an error that says what is wrong: a `Format` error names `path`, every message is
/// non-empty. (A panic fails the property by itself.)
fn named<T>(path: &Path, r: kitti_eval::Result<T>) {
    if let Err(e) = r {
        let msg = e.to_string();
        assert!(!msg.trim().is_empty(), "empty message: {e:?}");
        if let Error::Format { path: p, .. } = &e {
            assert!(p.starts_with(path) || path.starts_with(p), "{e:?} does not name {}", path.display());
        }
    }
}

fn valid_npy() -> Vec<u8> {
    npy::to_bytes(&[2, 3, 4], &(0..24).map(|v| v as f32).collect::<Vec<_>>())
}

fn valid_png() -> Vec<u8> {
    png16::encode(5, 3, &(0..15).map(|v| v * 1000).collect::<Vec<u16>>())
}

fn valid_scan() -> Vec<u8> {
    [[10.0f32, 1.0, 0.5, 0.3], [20.0, -2.0, 1.0, 0.1], [-3.0, 0.0, 0.0, 0.0]]
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect()
}

const CAM_TO_CAM: &str = "calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1.200000e+03 3.600000e+02\n\
                          R_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_02: 700 0 600 45 0 700 180 0.2 0 0 1 0.003\n";
const VELO_TO_CAM: &str = "R: 0 -1 0 0 0 -1 1 0 0\nT: 0 -0.08 -0.27\n";

fn calib_a() -> kitti_eval::calib::CameraCalib {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("calib_cam_to_cam.txt"), CAM_TO_CAM).unwrap();
    std::fs::write(dir.path().join("calib_velo_to_cam.txt"), VELO_TO_CAM).unwrap();
    camera_calib(dir.path(), 2).unwrap()
}

/// A valid file with a few bytes overwritten, bytes inserted, and possibly cut short.
fn mutated(base: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    let len = base.len();
    (
        prop::collection::vec((0..len, any::<u8>()), 0..8),
        prop::collection::vec((0..=len, any::<u8>()), 0..3),
        0..=len + 3,
    )
        .prop_map(move |(edits, inserts, cut)| {
            let mut b = base.clone();
            for (i, v) in edits {
                b[i] = v;
            }
            for (i, v) in inserts {
                b.insert(i.min(b.len()), v);
            }
            b.truncate(cut);
            b
        })
}

/// Every in-memory reader on the same bytes.
fn all_readers(bytes: &[u8]) {
    let p = Path::new("fuzz.bin");
    named(p, npy::parse_f32(p, bytes));
    named(p, npy::read_header(p, &mut &bytes[..]));
    named(p, npy::parse_i64(p, bytes));
    named(p, npy::parse_u32(p, bytes));
    named(p, png16::decode(p, bytes));
    named(p, velodyne::scan_from_bytes(p, bytes));
    let text = String::from_utf8_lossy(bytes);
    named(p, CalibFile::parse(p, &text).and_then(|c| c.get(p, "P_rect_02", 12)));
    named(p, split::parse_split(p, &text));
    named(p, parse_export_meta(p, &text));
}

/// The files of a valid two-frame `export-gt` folder: (name, bytes).
fn valid_export() -> &'static [(String, Vec<u8>)] {
    static FILES: std::sync::OnceLock<Vec<(String, Vec<u8>)>> = std::sync::OnceLock::new();
    FILES.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("raw");
        let date = root.join("2011_09_26");
        let velo = date.join("2011_09_26_drive_0001_sync/velodyne_points/data");
        std::fs::create_dir_all(&velo).unwrap();
        std::fs::write(date.join("calib_cam_to_cam.txt"), CAM_TO_CAM).unwrap();
        std::fs::write(date.join("calib_velo_to_cam.txt"), VELO_TO_CAM).unwrap();
        for f in 0..2 {
            std::fs::write(velo.join(format!("{f:010}.bin")), valid_scan()).unwrap();
        }
        let entries = split::parse_split(
            Path::new("s"),
            "2011_09_26/2011_09_26_drive_0001_sync 0 l\n2011_09_26/2011_09_26_drive_0001_sync 1 l\n",
        )
        .unwrap();
        let opts =
            kitti_eval::gt::RawGtOptions::from_request(kitti_eval::gt::RawGtKind::Velodyne, &GtRequest::default(), "")
                .unwrap();
        let out = tmp.path().join("gt");
        kitti_eval::gt::export_gt(&root, &entries, &opts, &out).unwrap();
        let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                (e.file_name().to_string_lossy().into_owned(), std::fs::read(e.path()).unwrap())
            })
            .collect();
        files.sort();
        assert_eq!(files.len(), 6, "{:?}", files.iter().map(|f| &f.0).collect::<Vec<_>>());
        files
    })
}

/// Strategy: which file of the export folder to damage, and how.
fn damaged_export() -> impl Strategy<Value = (usize, Vec<u8>)> {
    (0..valid_export().len()).prop_flat_map(|k| (Just(k), mutated(valid_export()[k].1.clone())))
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        all_readers(&bytes);
    }

    #[test]
    fn npy_magic_then_arbitrary_header(header in "[ -~]{0,120}", data in prop::collection::vec(any::<u8>(), 0..64), version in 1u8..4) {
        // Passes the magic/length checks so the dict parser itself is exercised.
        let mut b = b"\x93NUMPY".to_vec();
        b.extend_from_slice(&[version, 0]);
        if version == 1 {
            b.extend_from_slice(&(header.len() as u16).to_le_bytes());
        } else {
            b.extend_from_slice(&(header.len() as u32).to_le_bytes());
        }
        b.extend_from_slice(header.as_bytes());
        b.extend_from_slice(&data);
        all_readers(&b);
    }

    #[test]
    fn npy_header_of_dict_fragments(
        parts in prop::collection::vec(prop::sample::select(vec![
            "'descr'", "'fortran_order'", "'shape'", "'x'", "\"descr\"", ": ", ", ", "'<f4'", "'|b1'", "'<i8'", "'|O'",
            "True", "False", "(", ")", "2", "3L", "-1", "0", "99999999999999999999", "{", "}", "[", "]", " ", "\n", "u'<f4'",
        ]), 0..16),
        data in prop::collection::vec(any::<u8>(), 0..48),
    ) {
        // Header dicts built from the grammar's own tokens: most are near misses of valid ones.
        let dict = parts.concat();
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(dict.len() as u16).to_le_bytes());
        b.extend_from_slice(dict.as_bytes());
        b.extend_from_slice(&data);
        all_readers(&b);
    }

    #[test]
    fn mutated_npy(bytes in mutated(valid_npy())) {
        all_readers(&bytes);
    }

    #[test]
    fn mutated_png(bytes in mutated(valid_png())) {
        all_readers(&bytes);
    }

    #[test]
    fn mutated_velodyne_scan_projects_or_fails_cleanly(bytes in mutated(valid_scan())) {
        // Any float bit pattern (NaN, inf, huge) in a scan of the right length projects without panic.
        let p = Path::new("0000000000.bin");
        named(p, GtScratch::new().gt_frame_from_bytes(p, &bytes, &calib_a(), GtDepth::Camera, true));
    }

    #[test]
    fn calib_like_text(lines in prop::collection::vec("[A-Za-z_0-9]{0,10}:?[ 0-9.e+naifO-]{0,40}", 0..10)) {
        let text = lines.join("\n");
        let p = Path::new("calib.txt");
        named(p, CalibFile::parse(p, &text).and_then(|c| c.get(p, "P_rect_02", 12)));
    }

    #[test]
    fn mutated_calibration_files(cam in mutated(CAM_TO_CAM.as_bytes().to_vec()), velo in mutated(VELO_TO_CAM.as_bytes().to_vec())) {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("calib_cam_to_cam.txt"), cam).unwrap();
        std::fs::write(dir.path().join("calib_velo_to_cam.txt"), velo).unwrap();
        named(dir.path(), camera_calib(dir.path(), 2));
    }

    #[test]
    fn split_like_text(lines in prop::collection::vec("\u{feff}?[0-9_/a-z\u{200b}]{0,30} [0-9]{0,12} [lrx]?", 0..10)) {
        let p = Path::new("split.txt");
        named(p, split::parse_split(p, &lines.join("\n")));
    }

    #[test]
    fn mutated_gt_marker_json(bytes in mutated(valid_export().iter().find(|f| f.0 == "kitti_gt.json").unwrap().1.clone())) {
        let p = Path::new("kitti_gt.json");
        named(p, parse_export_meta(p, &String::from_utf8_lossy(&bytes)));
    }

    #[test]
    fn damaged_export_folder_loads_or_fails_cleanly((k, bytes) in damaged_export()) {
        // One file of a valid folder damaged; the rest intact. Loading, opening for evaluation and
        // reading every frame must not panic.
        let tmp = tempfile::tempdir().unwrap();
        for (i, (name, good)) in valid_export().iter().enumerate() {
            std::fs::write(tmp.path().join(name), if i == k { &bytes } else { good }).unwrap();
        }
        named(tmp.path(), ExportedGt::load(tmp.path()).map(|gt| {
            for i in 0..gt.meta.n_frames {
                let f = gt.frame(i);
                assert!(f.pixels.iter().all(|&p| (p as usize) < f.height * f.width));
            }
        }));
        named(tmp.path(), GtSource::open(tmp.path(), None, &GtRequest::default()));
    }

    #[test]
    fn per_frame_prediction_files(npy_bytes in mutated(valid_npy()), png_bytes in mutated(valid_png())) {
        let tmp = tempfile::tempdir().unwrap();
        let (a, b) = (tmp.path().join("000000.npy"), tmp.path().join("000001.png"));
        std::fs::write(&a, npy_bytes).unwrap();
        std::fs::write(&b, png_bytes).unwrap();
        named(&a, read_frame_file(&a));
        named(&b, read_frame_file(&b));
        named(&a, kitti_eval::gt::read_dense_gt(&a));
        named(&b, kitti_eval::gt::read_dense_gt(&b));
        named(&a, Predictions::open(&a).map(|_| ()));
        named(tmp.path(), Predictions::open(tmp.path()).and_then(|p| p.frame(0, "fuzz").map(|_| ())));
    }
}

#[test]
fn valid_inputs_round_trip() {
    // The mutation bases are themselves valid (else the fuzzing above would only test errors).
    let a = npy::parse_f32(Path::new("x.npy"), &valid_npy()).unwrap();
    assert_eq!(a.shape, vec![2, 3, 4]);
    assert_eq!(a.data[23], 23.0);
    let img = png16::decode(Path::new("x.png"), &valid_png()).unwrap();
    assert_eq!((img.width, img.height, img.data[14]), (5, 3, 14000));
    assert_eq!(velodyne::scan_from_bytes(Path::new("s.bin"), &valid_scan()).unwrap().len(), 3);
    let tmp = tempfile::tempdir().unwrap();
    for (name, bytes) in valid_export() {
        std::fs::write(tmp.path().join(name), bytes).unwrap();
    }
    let gt = ExportedGt::load(tmp.path()).unwrap();
    assert_eq!((gt.entries.as_ref().map(Vec::len), gt.meta.n_frames), (Some(2), 2));
}

/// CRC-32 (PNG's, polynomial 0xEDB88320), to build chunks the decoder accepts.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

#[test]
fn png_claiming_a_huge_image_is_an_error_not_an_abort() {
    // A 16-bit grayscale IHDR of 2^31−1 × 2^31−1 pixels (8 EiB) with a valid CRC and no data:
    // the decoder must refuse it (its memory limit) instead of allocating.
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = b"IHDR".to_vec();
    ihdr.extend_from_slice(&0x7fff_ffffu32.to_be_bytes());
    ihdr.extend_from_slice(&0x7fff_ffffu32.to_be_bytes());
    ihdr.extend_from_slice(&[16, 0, 0, 0, 0]);
    png.extend_from_slice(&13u32.to_be_bytes());
    png.extend_from_slice(&ihdr);
    png.extend_from_slice(&crc32(&ihdr).to_be_bytes());
    let e = png16::decode(Path::new("huge.png"), &png).unwrap_err().to_string();
    assert!(e.contains("huge.png"), "{e}");
}

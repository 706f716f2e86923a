//! Arbitrary and mutated bytes fed to every reader: each returns `Err` (or `Ok`), never panics.

use std::path::Path;

use proptest::prelude::*;

use kitti_eval::calib::CalibFile;
use kitti_eval::{npy, png16, split, velodyne};

fn valid_npy() -> Vec<u8> {
    npy::to_bytes(&[2, 3, 4], &(0..24).map(|v| v as f32).collect::<Vec<_>>())
}

fn valid_png() -> Vec<u8> {
    png16::encode(5, 3, &(0..15).map(|v| v * 1000).collect::<Vec<u16>>())
}

/// A valid file with a few bytes overwritten and possibly cut short.
fn mutated(base: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    let len = base.len();
    (prop::collection::vec((0..len, any::<u8>()), 0..8), 0..=len).prop_map(move |(edits, cut)| {
        let mut b = base.clone();
        for (i, v) in edits {
            b[i] = v;
        }
        b.truncate(cut);
        b
    })
}

fn all_readers(bytes: &[u8]) {
    let p = Path::new("fuzz.bin");
    let _ = npy::parse_f32(p, bytes);
    let _ = npy::read_header(p, &mut &bytes[..]);
    let _ = png16::decode(p, bytes);
    let _ = velodyne::scan_from_bytes(p, bytes);
    let text = String::from_utf8_lossy(bytes);
    let _ = CalibFile::parse(p, &text);
    let _ = split::parse_split(p, &text);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        all_readers(&bytes);
    }

    #[test]
    fn npy_magic_then_arbitrary_header(header in "[ -~]{0,120}", data in prop::collection::vec(any::<u8>(), 0..64), v2 in any::<bool>()) {
        // Passes the magic/length checks so the dict parser itself is exercised.
        let mut b = b"\x93NUMPY".to_vec();
        if v2 {
            b.extend_from_slice(&[2, 0]);
            b.extend_from_slice(&(header.len() as u32).to_le_bytes());
        } else {
            b.extend_from_slice(&[1, 0]);
            b.extend_from_slice(&(header.len() as u16).to_le_bytes());
        }
        b.extend_from_slice(header.as_bytes());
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
    fn calib_like_text(lines in prop::collection::vec("[A-Za-z_0-9]{1,10}:[ 0-9.e+-]{0,40}", 0..10)) {
        let text = lines.join("\n");
        let _ = CalibFile::parse(Path::new("calib.txt"), &text).map(|c| c.get(Path::new("calib.txt"), "P_rect_02", 12).is_ok());
    }

    #[test]
    fn split_like_text(lines in prop::collection::vec("[0-9_/a-z]{0,30} [0-9]{0,12} [lrx]?", 0..10)) {
        let _ = split::parse_split(Path::new("split.txt"), &lines.join("\n"));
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
}

//! monodepth2's `gt_depths.npz`: the restricted pickle reader and `convert-gt`, on archives built
//! here byte by byte (pickles written opcode by opcode, as numpy and Python 2/3 write them).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

use kitti_eval::gt::{convert_gt, ExportedGt, GtFrame, GtOrigin, GtRequest, GtSource};
use kitti_eval::npy;
use kitti_eval::npz::read_gt_npz;

/// A pickle written opcode by opcode.
#[derive(Default)]
struct Pickle {
    b: Vec<u8>,
    memo: u8,
    /// Memo keys of the globals written so far.
    globals: Vec<(String, u8)>,
}

impl Pickle {
    fn op(&mut self, bytes: &[u8]) -> &mut Self {
        self.b.extend_from_slice(bytes);
        self
    }

    /// Pushes a global as Python writes it: a protocol-2 text GLOBAL memoized with BINPUT the first
    /// time, BINGET afterwards.
    fn global(&mut self, module: &str, name: &str) -> &mut Self {
        let key = format!("{module}.{name}");
        if let Some(&(_, k)) = self.globals.iter().find(|(g, _)| *g == key) {
            return self.get(k);
        }
        self.op(format!("c{module}\n{name}\n").as_bytes());
        let k = self.put();
        self.globals.push((key, k));
        self
    }

    fn put(&mut self) -> u8 {
        let k = self.memo;
        self.op(&[b'q', k]);
        self.memo += 1;
        k
    }

    fn get(&mut self, k: u8) -> &mut Self {
        self.op(&[b'h', k])
    }

    fn int(&mut self, v: u32) -> &mut Self {
        match v {
            0..=255 => self.op(&[b'K', v as u8]),
            256..=65535 => self.op(b"M").op(&(v as u16).to_le_bytes()),
            _ => self.op(b"J").op(&(v as i32).to_le_bytes()),
        }
    }

    fn bytes(&mut self, data: &[u8]) -> &mut Self {
        if data.len() < 256 {
            self.op(&[b'C', data.len() as u8]).op(data)
        } else {
            self.op(b"B").op(&(data.len() as u32).to_le_bytes()).op(data)
        }
    }

    fn unicode(&mut self, s: &str) -> &mut Self {
        self.op(b"X").op(&(s.len() as u32).to_le_bytes()).op(s.as_bytes())
    }

    /// `dtype(code, False, True)` BUILT with byte order `order` (numpy's reduction of a dtype).
    fn dtype(&mut self, code: &str, order: &str, flags: u8) -> &mut Self {
        self.global("numpy", "dtype").unicode(code).op(b"\x89\x88\x87R(K\x03").unicode(order);
        self.op(b"NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xff").int(flags as u32).op(b"tb")
    }

    /// `_reconstruct(ndarray, (0,), b'b')` BUILT with `(1, shape, dtype, False, data)`; `data` pushes
    /// the payload.
    fn array(&mut self, shape: &[u32], dtype: (&str, &str, u8), data: impl FnOnce(&mut Self)) {
        self.reconstruct();
        self.op(b"(K\x01(");
        for &d in shape {
            self.int(d);
        }
        self.op(b"t");
        self.dtype(dtype.0, dtype.1, dtype.2).op(b"\x89");
        data(self);
        self.op(b"tb");
    }

    /// `_reconstruct(ndarray, (0,), b'b')`: an empty array, to be BUILT.
    fn reconstruct(&mut self) -> &mut Self {
        self.global("numpy.core.multiarray", "_reconstruct").global("numpy", "ndarray");
        self.op(b"K\x00\x85").bytes(b"b").op(b"\x87R")
    }

    /// PROTO 2, then the object array `(n,)` up to its MARK for the elements.
    fn object_head(n: u32) -> Pickle {
        let mut p = Pickle::default();
        p.op(b"\x80\x02").reconstruct();
        p.op(b"(K\x01").int(n).op(b"\x85");
        p.dtype("O8", "|", 63).op(b"\x89]");
        p.put();
        p.op(b"(");
        p
    }
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// A pickled object array `(len(maps),)` of `<f4` maps `(h, w, values)`, as numpy writes it.
fn object_pickle(maps: &[(u32, u32, Vec<f32>)]) -> Vec<u8> {
    let mut p = Pickle::object_head(maps.len() as u32);
    for (h, w, v) in maps {
        p.array(&[*h, *w], ("f4", "<", 0), |p| {
            p.bytes(&f32_bytes(v));
        });
    }
    p.op(b"etb.");
    p.b
}

/// `data.npy` of an object array: the `|O` header, then the pickle.
fn object_npy(n: usize, pickle: &[u8]) -> Vec<u8> {
    let mut out = npy::header_bytes("|O", &[n]);
    out.extend_from_slice(pickle);
    out
}

/// A zip (deflate) holding `members`, as `np.savez_compressed` writes it.
fn write_npz(path: &Path, members: &[(&str, &[u8])]) {
    let mut z = zip::ZipWriter::new(std::fs::File::create(path).unwrap());
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
    for (name, data) in members {
        z.start_file(*name, opts).unwrap();
        z.write_all(data).unwrap();
    }
    z.finish().unwrap();
}

fn two_maps() -> Vec<(u32, u32, Vec<f32>)> {
    // Different shapes (the ragged case); zeros are "no depth".
    vec![(2, 3, vec![1.5, 0.0, 3.0, 0.0, 5.25, 6.0]), (3, 2, vec![0.0, 10.0, 20.0, 0.0, 0.0, 70.5])]
}

fn frame(h: usize, w: usize, v: &[f32]) -> GtFrame {
    GtFrame::from_dense(h, w, v)
}

fn npz_with_pickle(dir: &Path, pickle: &[u8], n: usize) -> PathBuf {
    let path = dir.join("gt_depths.npz");
    write_npz(&path, &[("data.npy", &object_npy(n, pickle))]);
    path
}

#[test]
fn ragged_object_array_reads_in_file_order() {
    let dir = tempfile::tempdir().unwrap();
    let maps = two_maps();
    let path = npz_with_pickle(dir.path(), &object_pickle(&maps), 2);
    let frames = read_gt_npz(&path).unwrap();
    // The maps hold exact f32 values, so the frames equal the dense maps bit for bit.
    assert_eq!(frames, vec![frame(2, 3, &maps[0].2), frame(3, 2, &maps[1].2)]);
}

#[test]
fn protocol4_stack_global_memoize_frame_and_f8_f2_elements() {
    // Protocol 4 as numpy 2 writes it: FRAME, SHORT_BINUNICODE + STACK_GLOBAL + MEMOIZE, LONG_BINGET.
    let mut p = Pickle::default();
    p.op(b"\x80\x04\x95\x00\x00\x00\x00\x00\x00\x00\x00");
    // Each global is pushed with SHORT_BINUNICODE + STACK_GLOBAL + MEMOIZE the first time, then
    // fetched with LONG_BINGET (memo keys 0, 1, 2: only globals are memoized here).
    let mut keys: Vec<(&str, u32)> = Vec::new();
    let mut global = |p: &mut Pickle, m: &'static str, n: &'static str| {
        if let Some(&(_, k)) = keys.iter().find(|(g, _)| *g == n) {
            p.op(b"j").op(&k.to_le_bytes());
            return;
        }
        p.op(&[0x8c, m.len() as u8]).op(m.as_bytes()).op(&[0x8c, n.len() as u8]).op(n.as_bytes());
        p.op(&[0x93, 0x94]);
        keys.push((n, keys.len() as u32));
    };
    let head = |p: &mut Pickle, global: &mut dyn FnMut(&mut Pickle, &'static str, &'static str)| {
        global(p, "numpy._core.multiarray", "_reconstruct");
        global(p, "numpy", "ndarray");
        p.op(b"K\x00\x85").bytes(b"b").op(b"\x87R");
    };
    let dtype = |p: &mut Pickle,
                 global: &mut dyn FnMut(&mut Pickle, &'static str, &'static str),
                 code: &str,
                 order: &str,
                 flags: u8| {
        global(p, "numpy", "dtype");
        p.op(&[0x8c, code.len() as u8]).op(code.as_bytes()).op(b"\x89\x88\x87R(K\x03");
        p.op(&[0x8c, order.len() as u8]).op(order.as_bytes());
        p.op(b"NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xff").int(flags as u32).op(b"tb");
    };
    head(&mut p, &mut global);
    p.op(b"(K\x01K\x02\x85");
    dtype(&mut p, &mut global, "O8", "|", 63);
    p.op(b"\x89](");
    // Element 0: float64 (1, 2) = [0.25, 40.0]; element 1: float16 (2, 1) = [2.0, 0.0] (0x4000 = 2.0).
    head(&mut p, &mut global);
    p.op(b"(K\x01K\x01K\x02\x86");
    dtype(&mut p, &mut global, "f8", "<", 0);
    p.op(b"\x89");
    p.bytes(&[0.25f64.to_le_bytes(), 40.0f64.to_le_bytes()].concat()).op(b"tb");
    head(&mut p, &mut global);
    p.op(b"(K\x01K\x02K\x01\x86");
    dtype(&mut p, &mut global, "f2", "<", 0);
    p.op(b"\x89").bytes(&[0x00, 0x40, 0x00, 0x00]).op(b"tbetb.");
    let dir = tempfile::tempdir().unwrap();
    let path = npz_with_pickle(dir.path(), &p.b, 2);
    // 0.25, 40 and 2 are exact in every float width, so the conversion to f32 is exact.
    assert_eq!(read_gt_npz(&path).unwrap(), vec![frame(1, 2, &[0.25, 40.0]), frame(2, 1, &[2.0, 0.0])]);
}

#[test]
fn python3_protocol2_codecs_encode_bytes() {
    // Protocol 2 under Python 3 writes bytes as _codecs.encode('<latin-1 text>', 'latin1').
    let mut p = Pickle::object_head(1);
    let raw = f32_bytes(&[8.0, 0.0]);
    let text: String = raw.iter().map(|&b| b as char).collect();
    p.array(&[1, 2], ("f4", "<", 0), |p| {
        p.global("_codecs", "encode").unicode(&text).unicode("latin1").op(b"\x86R");
    });
    p.op(b"etb.");
    let dir = tempfile::tempdir().unwrap();
    let path = npz_with_pickle(dir.path(), &p.b, 1);
    // Each char of the latin-1 text is one byte of the f32 data: [8.0, 0.0].
    assert_eq!(read_gt_npz(&path).unwrap(), vec![frame(1, 2, &[8.0, 0.0])]);
}

fn read_err(path: &Path) -> String {
    read_gt_npz(path).expect_err("must be refused").to_string()
}

#[test]
fn malicious_global_is_refused_and_convert_writes_nothing() {
    // pickle.dumps of a class whose __reduce__ returns (os.system, ('touch pwned',)), protocol 2.
    let mut p = Pickle::default();
    p.op(b"\x80\x02cposix\nsystem\nq\x00X\x0b\x00\x00\x00touch pwnedq\x01\x85q\x02Rq\x03.");
    let dir = tempfile::tempdir().unwrap();
    let path = npz_with_pickle(dir.path(), &p.b, 1);
    let msg = read_err(&path);
    assert!(msg.contains("posix.system") && msg.contains("refused") && msg.contains("data.npy"), "{msg}");
    let out = dir.path().join("gt_out");
    let err = convert_gt(&path, &out).unwrap_err().to_string();
    assert!(err.contains("posix.system"), "{err}");
    assert!(!out.exists(), "convert-gt left {out:?} behind");

    // builtins.eval through STACK_GLOBAL (protocol 4) is refused the same way.
    let mut p = Pickle::default();
    p.op(b"\x80\x04\x8c\x08builtins\x8c\x04eval\x93\x8c\x011\x85R.");
    let path = npz_with_pickle(dir.path(), &p.b, 1);
    assert!(read_err(&path).contains("builtins.eval"));
}

#[test]
fn unknown_opcode_is_named() {
    // EMPTY_DICT appears in no numpy array pickle (a dtype with fields would need it).
    let mut p = Pickle::object_head(1);
    p.op(b"}.");
    let dir = tempfile::tempdir().unwrap();
    let msg = read_err(&npz_with_pickle(dir.path(), &p.b, 1));
    assert!(msg.contains("EMPTY_DICT") && msg.contains("0x7d"), "{msg}");
}

#[test]
fn wrong_dtype_and_wrong_rank_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let one = |shape: &[u32], dtype: (&str, &str, u8), data: Vec<u8>| {
        let mut p = Pickle::object_head(1);
        p.array(shape, dtype, |p| {
            p.bytes(&data);
        });
        p.op(b"etb.");
        read_err(&npz_with_pickle(dir.path(), &p.b, 1))
    };
    let ints = one(&[1, 2], ("i8", "<", 0), vec![0; 16]);
    assert!(ints.contains("'<i8'") && ints.contains("signed integers"), "{ints}");
    let big = one(&[1, 2], ("f4", ">", 0), vec![0; 8]);
    assert!(big.contains("'>f4'") && big.contains("big-endian"), "{big}");
    let cube = one(&[1, 2, 2], ("f4", "<", 0), vec![0; 16]);
    assert!(cube.contains("3 dimensions"), "{cube}");
    // A shape whose data would be 40 GB, with 8 bytes present: refused by the length check before
    // anything of that size is allocated.
    let absurd = one(&[100_000, 100_000], ("f4", "<", 0), vec![0; 8]);
    assert!(absurd.contains("needs") && absurd.contains("holds 8"), "{absurd}");
}

#[test]
fn length_prefix_larger_than_the_data_is_truncation() {
    // BINBYTES claiming 1 MiB (within what one map may hold) with 3 bytes behind it: read as it
    // arrives, then refused. (A claim beyond the header's bound is refused before any read: the
    // robustness tests.)
    let mut p = Pickle::object_head(1);
    p.op(b"B").op(&(1u32 << 20).to_le_bytes()).op(b"abc");
    let dir = tempfile::tempdir().unwrap();
    let msg = read_err(&npz_with_pickle(dir.path(), &p.b, 1));
    assert!(msg.contains("truncated") && msg.contains("only 3 bytes"), "{msg}");
}

#[test]
fn equal_shapes_plain_stack_without_pickle() {
    // np.array of equal-shaped maps is a plain (N, H, W) float array: no pickle at all.
    let data: Vec<f32> = vec![1.0, 0.0, 2.0, 3.0, 0.0, 0.0, 4.5, 5.5];
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("eq.npz");
    write_npz(&path, &[("data.npy", &npy::to_bytes(&[2, 2, 2], &data))]);
    assert_eq!(read_gt_npz(&path).unwrap(), vec![frame(2, 2, &data[..4]), frame(2, 2, &data[4..])]);
    // An integer stack is refused by name (depths are floats in metres).
    let ints: Vec<i64> = vec![1; 8];
    write_npz(&path, &[("data.npy", &npy::to_bytes(&[2, 2, 2], &ints))]);
    assert!(read_err(&path).contains("signed integers"));
}

#[test]
fn corrupt_archives_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let good = npz_with_pickle(dir.path(), &object_pickle(&two_maps()), 2);
    let bytes = std::fs::read(&good).unwrap();
    let cut = dir.path().join("cut.npz");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    assert!(read_err(&cut).contains("not a valid .npz"));
    // A flipped byte inside the deflate stream: a bad stream or a wrong CRC-32, never a silent read.
    let mut flipped = bytes.clone();
    flipped[60] ^= 0xff;
    let bad = dir.path().join("flipped.npz");
    std::fs::write(&bad, &flipped).unwrap();
    let msg = read_err(&bad);
    assert!(msg.contains("flipped.npz") && msg.contains("corrupt .npz member data.npy"), "{msg}");
    // Another member name: not monodepth2's layout.
    let other = dir.path().join("other.npz");
    write_npz(&other, &[("depth.npy", &npy::to_bytes(&[1, 1, 1], &[1f32]))]);
    assert!(read_err(&other).contains("'depth.npy'"));
}

#[test]
fn convert_gt_folder_holds_the_same_frames_and_says_npz() {
    let dir = tempfile::tempdir().unwrap();
    let maps = two_maps();
    let path = npz_with_pickle(dir.path(), &object_pickle(&maps), 2);
    let out = dir.path().join("gt");
    let summary = convert_gt(&path, &out).unwrap();
    // 4 + 3 pixels are > 0 in the two maps.
    assert_eq!((summary.n_frames, summary.n_pixels), (2, 7));
    let loaded = ExportedGt::load(&out).unwrap();
    assert_eq!(loaded.meta.source, GtOrigin::Npz);
    assert_eq!((loaded.meta.gt_depth, loaded.entries.is_none()), (None, true));
    let direct = read_gt_npz(&path).unwrap();
    for (i, f) in direct.iter().enumerate() {
        assert_eq!(loaded.frame(i), f.view());
    }
    let marker = std::fs::read_to_string(out.join("kitti_gt.json")).unwrap();
    assert!(marker.contains("\"source\": \"npz\"") && marker.contains("\"legacy_sub2ind\": null"), "{marker}");
    // A generation option cannot be honoured by maps that record none.
    let req = GtRequest { legacy_sub2ind: Some(true), ..GtRequest::default() };
    let e = GtSource::open(&out, None, &req).unwrap_err().to_string();
    assert!(e.contains("--legacy-sub2ind") && e.contains("npz"), "{e}");
    let e = GtSource::open(&path, None, &req).unwrap_err().to_string();
    assert!(e.contains("--legacy-sub2ind") && e.contains("gt_depths.npz"), "{e}");
}

#[test]
fn cli_eval_npz_equals_converted_folder() {
    let dir = tempfile::tempdir().unwrap();
    let path = npz_with_pickle(dir.path(), &object_pickle(&two_maps()), 2);
    let pred = dir.path().join("pred.npy");
    let disp: Vec<f32> = (0..2 * 4 * 6).map(|i| 0.05 + 0.01 * (i % 7) as f32).collect();
    npy::write(&pred, &[2, 4, 6], &disp).unwrap();
    let bin = env!("CARGO_BIN_EXE_kitti-eval");
    let out = dir.path().join("gt");
    let o = Command::new(bin).arg("convert-gt").arg(&path).arg("--out").arg(&out).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let eval = |gt: &Path| {
        let o = Command::new(bin)
            .args(["eval", "--eval-split", "eigen_benchmark", "--pred"])
            .arg(&pred)
            .arg("--gt")
            .arg(gt)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        // The table (first lines) only; the last line names the ground truth's type and path.
        let text = String::from_utf8(o.stdout).unwrap();
        text.lines().filter(|l| l.starts_with('&') || l.contains("Scaling")).collect::<Vec<_>>().join("\n")
    };
    // The folder stores exactly the npz's pixels > 0, so the same numbers follow.
    let (a, b) = (eval(&path), eval(&out));
    assert!(a.contains('&'), "{a}");
    assert_eq!(a, b);
}

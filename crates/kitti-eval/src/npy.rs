//! NumPy `.npy` files (format versions 1.0, 2.0 and 3.0), read and written without NumPy.
//!
//! Header: `\x93NUMPY`, major and minor version bytes, the header length (u16 LE for v1,
//! u32 LE for v2/v3), then a Python dict literal such as
//! `{'descr': '<f4', 'fortran_order': False, 'shape': (697, 192, 640), }` padded with spaces and
//! a final `\n`. Object arrays (`|O`) hold Python pickles and are refused: this crate never
//! executes pickled data.
//!
//! # Why not `ndarray-npy` or `npyz` (issue 11)
//!
//! This reader stays hand-written; a library was weighed against what it does, and did not fit:
//!
//! * **Header checks.** `ndarray-npy` (0.9, `npy/header.rs`) parses the dict with `py_literal`
//!   and takes the *last* of duplicated keys silently, and it refuses a header without the final
//!   `\n`. This reader refuses `'descr'`/`'shape'` given twice, accepts the spacing and quoting
//!   variants NumPy reads (`tests/robustness.rs`, `npy_headers_follow_numpy_exactly`), and says
//!   which key is wrong, missing or unknown; the library's errors name neither the file nor, for
//!   duplicates, the problem. Keeping these checks means parsing the header here anyway.
//! * **Conversion without a second copy.** Predictions may be `<f8`, `<f2`, big-endian, integer
//!   or Fortran-order; they are converted to `f32` in 1 MiB chunks as they are read
//!   (`read_f32_from`, also on a zip member stream of `gt_depths.npz`, whose length comes from
//!   the zip). `ndarray-npy` reads an array of exactly the file's element type (so an `<f8` Eigen
//!   stack would be held once as f64 and again as f32) and has no `f16`.
//! * **The mapped stack** (343 MB, `predictions.rs`) needs only the header and the data offset;
//!   the view itself is one `bytemuck::cast_slice`. A library would save no code there.
//! * **Object arrays** (`|O`, monodepth2's pickled `gt_depths.npz`) must reach `crate::pickle`'s
//!   restricted reader with the header already parsed (`AnyHeader`); libraries refuse them.
//! * **Cost.** `ndarray-npy` brings `ndarray` and `py_literal` (with `pest`/`pest_derive` and
//!   `num-bigint`) to replace the part of this file that is least code: the header writer and the
//!   three plain readers. `npyz` was not adopted for the same header and conversion reasons (not
//!   checked in the same detail).

use std::io::{Read, Write};
use std::path::Path;

use crate::error::{Error, Result};

const MAGIC: &[u8; 6] = b"\x93NUMPY";
/// Largest header we accept; NumPy itself refuses headers above 10 000 bytes by default.
const MAX_HEADER_BYTES: usize = 1 << 20;

/// Element type of an array, as its `descr` says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DType {
    /// IEEE half, single or double precision, in the given byte order.
    Float {
        /// Bytes per element.
        bytes: usize,
        /// Little-endian byte order.
        little: bool,
    },
    /// Unsigned integer.
    UInt {
        /// Bytes per element.
        bytes: usize,
        /// Little-endian byte order.
        little: bool,
    },
    /// Signed integer.
    Int {
        /// Bytes per element.
        bytes: usize,
        /// Little-endian byte order.
        little: bool,
    },
    /// `|b1`.
    Bool,
}

impl DType {
    fn parse(descr: &str) -> Option<DType> {
        let bytes = descr.as_bytes();
        if descr == "|b1" {
            return Some(DType::Bool);
        }
        if bytes.len() < 3 {
            return None;
        }
        let little = match bytes[0] {
            b'<' | b'|' | b'=' => true,
            b'>' => false,
            _ => return None,
        };
        // `get`: a non-ASCII descr (a Latin-1 header) must not split a character.
        let size_txt = descr.get(2..).filter(|t| !t.is_empty() && t.bytes().all(|b| b.is_ascii_digit()))?;
        let size: usize = size_txt.parse().ok()?;
        let dt = match (bytes[1], size) {
            (b'f', 2 | 4 | 8) => DType::Float { bytes: size, little },
            (b'u', 1 | 2 | 4 | 8) => DType::UInt { bytes: size, little },
            (b'i', 1 | 2 | 4 | 8) => DType::Int { bytes: size, little },
            _ => return None,
        };
        Some(dt)
    }

    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            DType::Float { bytes, .. } | DType::UInt { bytes, .. } | DType::Int { bytes, .. } => bytes,
            DType::Bool => 1,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, DType::Float { .. })
    }
}

/// A parsed `.npy` header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NpyHeader {
    /// Element type.
    pub dtype: DType,
    /// Fortran (column-major) element order.
    pub fortran_order: bool,
    /// Array shape (empty for a scalar).
    pub shape: Vec<usize>,
    /// Byte offset of the data from the start of the file.
    pub data_offset: usize,
}

impl NpyHeader {
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// True when the array has no element.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Text of a header dict, shortened for messages.
fn clip_dict(dict: &str) -> String {
    let mut s: String = dict.trim_end().chars().take(200).collect();
    if dict.trim_end().chars().count() > 200 {
        s.push('…');
    }
    s
}

/// A cursor over the header dict: the subset of Python literal syntax that NumPy writes and reads
/// (`ast.literal_eval` of a dict of three literals).
struct DictParser<'a> {
    chars: std::iter::Peekable<std::str::Chars<'a>>,
}

impl DictParser<'_> {
    fn skip_ws(&mut self) {
        while self.chars.next_if(|c| matches!(c, ' ' | '\t' | '\n' | '\r')).is_some() {}
    }

    fn expect(&mut self, want: char, what: &str) -> std::result::Result<(), String> {
        self.skip_ws();
        match self.chars.next() {
            Some(c) if c == want => Ok(()),
            Some(c) => Err(format!("expected {what}, found {c:?}")),
            None => Err(format!("expected {what}, found the end of the header")),
        }
    }

    /// `'text'` or `"text"` (an optional `u` prefix, as Python 2 may write); no escapes.
    fn string(&mut self, what: &str) -> std::result::Result<String, String> {
        self.skip_ws();
        self.chars.next_if_eq(&'u');
        let quote = match self.chars.next() {
            Some(q @ ('\'' | '"')) => q,
            Some(c) => return Err(format!("expected {what} in quotes, found {c:?}")),
            None => return Err(format!("expected {what}, found the end of the header")),
        };
        let mut out = String::new();
        loop {
            match self.chars.next() {
                Some(c) if c == quote => return Ok(out),
                Some('\\') => return Err(format!("escape sequences are not supported in {what}")),
                Some('\n') | None => return Err(format!("unterminated {what}")),
                Some(c) => out.push(c),
            }
        }
    }

    fn word(&mut self) -> String {
        self.skip_ws();
        let mut out = String::new();
        while let Some(c) = self.chars.next_if(|c| c.is_ascii_alphanumeric() || *c == '_') {
            out.push(c);
        }
        out
    }

    /// A tuple of non-negative integers: `()`, `(3,)`, `(2, 3)`, `(2, 3,)`; `3L` when `allow_long`
    /// (NumPy strips Python 2's long suffix from version 1.0 and 2.0 headers).
    fn shape(&mut self, allow_long: bool) -> std::result::Result<Vec<usize>, String> {
        self.skip_ws();
        if self.chars.next_if_eq(&'(').is_none() {
            return Err("'shape' must be a tuple of integers such as (697, 192, 640)".into());
        }
        let mut dims = Vec::new();
        let mut trailing_comma = false;
        loop {
            self.skip_ws();
            if self.chars.next_if_eq(&')').is_some() {
                break;
            }
            if !dims.is_empty() && !trailing_comma {
                return Err("expected ',' or ')' in 'shape'".into());
            }
            if self.chars.peek() == Some(&'-') {
                return Err("'shape' has a negative dimension".into());
            }
            let digits = self.word();
            let digits = match digits.strip_suffix('L') {
                Some(d) if allow_long => d.to_string(),
                _ => digits,
            };
            if digits.is_empty()
                || !digits.bytes().all(|b| b.is_ascii_digit())
                || (digits.len() > 1 && digits.starts_with('0'))
            {
                return Err(format!("'shape' must hold non-negative integers, found {digits:?}"));
            }
            dims.push(digits.parse::<usize>().map_err(|_| format!("dimension {digits} of 'shape' is too large"))?);
            self.skip_ws();
            trailing_comma = self.chars.next_if_eq(&',').is_some();
        }
        // `(3)` is the integer 3 in Python, not a tuple.
        if dims.len() == 1 && !trailing_comma {
            return Err("'shape' must be a tuple: a single dimension is written (n,)".into());
        }
        Ok(dims)
    }
}

/// Parses the header dict exactly as NumPy's `read_array_header` accepts it: the keys `'descr'`,
/// `'fortran_order'` and `'shape'`, each once (NumPy's `literal_eval` would silently keep the last
/// of a duplicated key; a duplicate is refused here as ambiguous), `fortran_order` a bool and
/// `shape` a tuple of integers; nothing but whitespace after the closing brace.
fn parse_header_dict(path: &Path, dict: &str, data_offset: usize, allow_long: bool) -> Result<AnyHeader> {
    let bad = |m: String| Error::format(path, format!("not a valid .npy header: {m}: {:?}", clip_dict(dict)));
    let mut p = DictParser { chars: dict.chars().peekable() };
    let (mut descr, mut fortran_order, mut shape): (Option<String>, Option<bool>, Option<Vec<usize>>) =
        (None, None, None);
    p.expect('{', "'{'").map_err(bad)?;
    loop {
        p.skip_ws();
        if p.chars.next_if_eq(&'}').is_some() {
            break;
        }
        let key = p.string("a key").map_err(bad)?;
        p.expect(':', "':'").map_err(bad)?;
        let twice = || bad(format!("'{key}' appears twice"));
        match key.as_str() {
            "descr" => {
                p.skip_ws();
                if p.chars.peek() == Some(&'[') {
                    // A structured dtype is a list of fields; refuse it by name.
                    return Err(Error::format(
                        path,
                        "structured dtype (a list of fields): expected a plain numeric array",
                    ));
                }
                let v = p.string("'descr'").map_err(bad)?;
                if descr.replace(v).is_some() {
                    return Err(twice());
                }
            }
            "fortran_order" => {
                let v = match p.word().as_str() {
                    "True" => true,
                    "False" => false,
                    w => return Err(bad(format!("'fortran_order' must be True or False, found {w:?}"))),
                };
                if fortran_order.replace(v).is_some() {
                    return Err(twice());
                }
            }
            "shape" => {
                let v = p.shape(allow_long).map_err(bad)?;
                if shape.replace(v).is_some() {
                    return Err(twice());
                }
            }
            other => {
                return Err(bad(format!(
                    "unknown key '{other}' (a .npy header holds exactly 'descr', 'fortran_order' and 'shape')"
                )))
            }
        }
        p.skip_ws();
        match p.chars.next() {
            Some(',') => {}
            Some('}') => break,
            Some(c) => return Err(bad(format!("expected ',' or '}}' after '{key}', found {c:?}"))),
            None => return Err(bad("the header dict is not closed".into())),
        }
    }
    p.skip_ws();
    if p.chars.peek().is_some() {
        return Err(bad("unexpected text after the header dict".into()));
    }
    let descr = descr.ok_or_else(|| bad("no 'descr'".into()))?;
    let fortran_order = fortran_order.ok_or_else(|| bad("no 'fortran_order'".into()))?;
    let shape = shape.ok_or_else(|| bad("no 'shape'".into()))?;
    if descr.contains('O') {
        if descr == "|O" && shape.len() == 1 {
            return Ok(AnyHeader::Object { shape, fortran_order, data_offset });
        }
        return Err(object_refused(path));
    }
    let dtype = DType::parse(&descr).ok_or_else(|| {
        Error::format(path, format!("unsupported dtype {descr:?} (expected e.g. '<f4', '<f8', '<u2')"))
    })?;
    shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .and_then(|n| n.checked_mul(dtype.size()))
        .ok_or_else(|| bad(format!("shape {shape:?} is too large")))?;
    Ok(AnyHeader::Numeric(NpyHeader { dtype, fortran_order, shape, data_offset }))
}

fn object_refused(path: &Path) -> Error {
    Error::format(
        path,
        "object array (dtype |O): its data is a Python pickle, which kitti-eval never loads as an array. \
         Re-save it as plain numeric arrays (monodepth2's gt_depths.npz itself is read by `kitti-eval eval --gt \
         gt_depths.npz` and `kitti-eval convert-gt`, with a restricted reader that executes nothing)",
    )
}

/// A `.npy` header of either kind: numeric data, or a 1-D object array (`|O`) whose data is a
/// Python pickle (read only by [`crate::pickle`], never executed).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum AnyHeader {
    /// Plain numeric data.
    Numeric(NpyHeader),
    /// A 1-D object array.
    Object {
        /// Array shape (one dimension).
        shape: Vec<usize>,
        /// Fortran element order (meaningless for 1-D, recorded as stored).
        fortran_order: bool,
        /// Byte offset of the pickle from the start of the file.
        data_offset: usize,
    },
}

/// Reads and parses the header of an open `.npy` stream; object arrays are refused by name.
pub fn read_header(path: &Path, reader: &mut impl Read) -> Result<NpyHeader> {
    match read_any_header(path, reader)? {
        AnyHeader::Numeric(h) => Ok(h),
        AnyHeader::Object { .. } => Err(object_refused(path)),
    }
}

/// Reads and parses the header of an open `.npy` stream, numeric or a 1-D object array.
pub(crate) fn read_any_header(path: &Path, reader: &mut impl Read) -> Result<AnyHeader> {
    let io = |e: std::io::Error| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            Error::format(path, "truncated .npy file (header cut short)")
        } else {
            Error::io(path, e)
        }
    };
    let mut pre = [0u8; 8];
    reader.read_exact(&mut pre).map_err(io)?;
    if &pre[..6] != MAGIC {
        return Err(Error::format(path, "not a .npy file (missing the \\x93NUMPY magic)"));
    }
    if !matches!((pre[6], pre[7]), (1..=3, 0)) {
        return Err(Error::format(
            path,
            format!(
                "unsupported .npy format version {}.{} (NumPy reads and writes versions 1.0, 2.0 and 3.0)",
                pre[6], pre[7]
            ),
        ));
    }
    let (hlen, prefix) = if pre[6] == 1 {
        let mut b = [0u8; 2];
        reader.read_exact(&mut b).map_err(io)?;
        (u16::from_le_bytes(b) as usize, 10)
    } else {
        let mut b = [0u8; 4];
        reader.read_exact(&mut b).map_err(io)?;
        (u32::from_le_bytes(b) as usize, 12)
    };
    if hlen > MAX_HEADER_BYTES {
        return Err(Error::format(path, format!(".npy header of {hlen} bytes is implausibly large")));
    }
    let mut hbuf = vec![0u8; hlen];
    reader.read_exact(&mut hbuf).map_err(io)?;
    // NumPy decodes version 3.0 headers as UTF-8 and older ones as Latin-1.
    let dict: String = if pre[6] == 3 {
        std::str::from_utf8(&hbuf)
            .map_err(|_| Error::format(path, ".npy header (version 3.0) is not UTF-8 text"))?
            .to_string()
    } else {
        hbuf.iter().map(|&b| b as char).collect()
    };
    parse_header_dict(path, &dict, prefix + hlen, pre[6] < 3)
}

/// An array read from a `.npy` file, converted to `f32` in C order.
#[derive(Debug, Clone, PartialEq)]
pub struct ArrayF32 {
    /// Shape as stored.
    pub shape: Vec<usize>,
    /// Elements in C (row-major) order.
    pub data: Vec<f32>,
}

/// Raw little-endian IEEE floats of `bytes_per_element` 2, 4 or 8 (`<f2`, `<f4`, `<f8`) as `f32` in
/// C order; `fortran_order` data of `shape` is transposed. `bytes` must hold whole elements.
pub(crate) fn f32_from_le_floats(
    bytes_per_element: usize,
    bytes: &[u8],
    shape: &[usize],
    fortran_order: bool,
) -> Vec<f32> {
    assert!(matches!(bytes_per_element, 2 | 4 | 8), "float element size {bytes_per_element}");
    let mut data = vec![0f32; bytes.len() / bytes_per_element];
    convert_chunk(DType::Float { bytes: bytes_per_element, little: true }, bytes, &mut data);
    if fortran_order {
        transpose_fortran(shape, data)
    } else {
        data
    }
}

/// Converts `bytes` (whole elements of `dtype`) into `out` (one f32 per element).
fn convert_chunk(dtype: DType, bytes: &[u8], out: &mut [f32]) {
    macro_rules! conv {
        ($t:ty, $n:expr, $little:expr) => {
            for (o, c) in out.iter_mut().zip(bytes.chunks_exact($n)) {
                let arr: [u8; $n] = c.try_into().expect("chunk size");
                let v = if $little { <$t>::from_le_bytes(arr) } else { <$t>::from_be_bytes(arr) };
                *o = v as f32;
            }
        };
    }
    match dtype {
        DType::Float { bytes: 4, little } => conv!(f32, 4, little),
        DType::Float { bytes: 8, little } => conv!(f64, 8, little),
        DType::Float { little, .. } => {
            for (o, c) in out.iter_mut().zip(bytes.chunks_exact(2)) {
                let h = if little { u16::from_le_bytes([c[0], c[1]]) } else { u16::from_be_bytes([c[0], c[1]]) };
                *o = f16_to_f32(h);
            }
        }
        DType::UInt { bytes: 1, .. } | DType::Bool => {
            for (o, &b) in out.iter_mut().zip(bytes) {
                *o = b as f32;
            }
        }
        DType::UInt { bytes: 2, little } => conv!(u16, 2, little),
        DType::UInt { bytes: 4, little } => conv!(u32, 4, little),
        DType::UInt { little, .. } => conv!(u64, 8, little),
        DType::Int { bytes: 1, .. } => {
            for (o, &b) in out.iter_mut().zip(bytes) {
                *o = b as i8 as f32;
            }
        }
        DType::Int { bytes: 2, little } => conv!(i16, 2, little),
        DType::Int { bytes: 4, little } => conv!(i32, 4, little),
        DType::Int { little, .. } => conv!(i64, 8, little),
    }
}

fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let mant = (h & 0x3ff) as u32;
    let bits = match (exp, mant) {
        (0, 0) => sign,
        (0, m) => {
            // Subnormal half: value = m * 2^-24.
            let v = m as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -v } else { v };
        }
        (0x1f, m) => sign | 0x7f80_0000 | (m << 13),
        (e, m) => sign | ((e + 112) << 23) | (m << 13),
    };
    f32::from_bits(bits)
}

fn transpose_fortran(shape: &[usize], data: Vec<f32>) -> Vec<f32> {
    if shape.len() < 2 {
        return data;
    }
    let n = data.len();
    let mut out = vec![0f32; n];
    // C strides of the output.
    let nd = shape.len();
    let mut idx = vec![0usize; nd];
    for (f_pos, &v) in data.iter().enumerate() {
        // Fortran order: the first index varies fastest.
        let mut c_pos = 0usize;
        for d in 0..nd {
            c_pos = c_pos * shape[d] + idx[d];
        }
        out[c_pos] = v;
        let _ = f_pos;
        for d in 0..nd {
            idx[d] += 1;
            if idx[d] < shape[d] {
                break;
            }
            idx[d] = 0;
        }
    }
    out
}

/// Reads a whole `.npy` file as `f32` (C order). Integer and half/double types are converted.
pub(crate) fn read_f32(path: &Path) -> Result<ArrayF32> {
    let file = crate::input::open(path)?;
    let file_len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut reader = std::io::BufReader::with_capacity(1 << 16, file);
    read_f32_from(path, &mut reader, file_len)
}

/// Parses `.npy` bytes held in memory; `path` only names the source in errors.
pub fn parse_f32(path: &Path, bytes: &[u8]) -> Result<ArrayF32> {
    read_f32_from(path, &mut std::io::Cursor::new(bytes), bytes.len() as u64)
}

/// Reads an `.npy` stream of `total_len` bytes as `f32`, converting in 1 MiB chunks.
pub(crate) fn read_f32_from(path: &Path, reader: &mut impl Read, total_len: u64) -> Result<ArrayF32> {
    let header = read_header(path, reader)?;
    if header.dtype == DType::Bool {
        return Err(Error::format(
            path,
            "boolean array (dtype '|b1'): a depth or disparity map must hold numbers, not a mask \
             (if the values really are depths, save arr.astype(np.float32))",
        ));
    }
    let n = header.len();
    let need = (n as u64).saturating_mul(header.dtype.size() as u64);
    let have = total_len.saturating_sub(header.data_offset as u64);
    if have < need {
        return Err(Error::format(
            path,
            format!("truncated .npy file: shape {:?} needs {need} data bytes, the file has {have}", header.shape),
        ));
    }
    let mut data = vec![0f32; n];
    let esize = header.dtype.size();
    // 256 KiB chunks stay in cache between the read and the conversion.
    let chunk_elems = (1 << 18) / esize;
    let mut buf = vec![0u8; chunk_elems.min(n.max(1)) * esize];
    let mut done = 0;
    while done < n {
        let k = (n - done).min(chunk_elems);
        let b = &mut buf[..k * esize];
        reader.read_exact(b).map_err(|e| {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                Error::format(path, "truncated .npy file (data cut short)")
            } else {
                Error::io(path, e)
            }
        })?;
        convert_chunk(header.dtype, b, &mut data[done..done + k]);
        done += k;
    }
    let data = if header.fortran_order { transpose_fortran(&header.shape, data) } else { data };
    if !header.dtype.is_float() {
        // Integers convert exactly below 2^24; larger values would silently lose precision.
        if data.iter().any(|v| v.abs() > 16_777_216.0) {
            return Err(Error::format(path, "integer values above 2^24 cannot be represented exactly as float32"));
        }
    }
    Ok(ArrayF32 { shape: header.shape, data })
}

/// Reads a 1-D or n-D `.npy` of integers as `i64` (for index arrays).
pub(crate) fn read_i64(path: &Path) -> Result<(Vec<usize>, Vec<i64>)> {
    let bytes = crate::input::read(path)?;
    parse_i64(path, &bytes)
}

/// Reads a 1-D `<u4` `.npy` (the flat pixel indices of an `export-gt` folder).
pub(crate) fn read_u32(path: &Path) -> Result<Vec<u32>> {
    let bytes = crate::input::read(path)?;
    parse_u32(path, &bytes)
}

/// `read_u32` of bytes in memory; `path` only names the source in errors.
pub fn parse_u32(path: &Path, bytes: &[u8]) -> Result<Vec<u32>> {
    let h = read_header(path, &mut &bytes[..])?;
    if h.dtype != (DType::UInt { bytes: 4, little: true }) || h.shape.len() != 1 {
        return Err(Error::format(path, "expected a 1-D <u4 array"));
    }
    let body = bytes.get(h.data_offset..).unwrap_or(&[]);
    if body.len() < h.len() * 4 {
        return Err(Error::format(path, format!("truncated .npy file: shape {:?}", h.shape)));
    }
    Ok(body[..h.len() * 4].chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
}

/// `read_i64` of bytes in memory; `path` only names the source in errors.
pub fn parse_i64(path: &Path, bytes: &[u8]) -> Result<(Vec<usize>, Vec<i64>)> {
    let mut cur = std::io::Cursor::new(bytes);
    let header = read_header(path, &mut cur)?;
    let (size, little, signed) = match header.dtype {
        DType::Int { bytes, little } => (bytes, little, true),
        DType::UInt { bytes, little } => (bytes, little, false),
        _ => return Err(Error::format(path, "expected an integer array")),
    };
    let n = header.len();
    let body = bytes.get(header.data_offset..).unwrap_or(&[]);
    if body.len() < n * size {
        return Err(Error::format(path, format!("truncated .npy file: shape {:?}", header.shape)));
    }
    let mut out = Vec::with_capacity(n);
    for c in body[..n * size].chunks_exact(size) {
        let mut v: u64 = 0;
        for i in 0..size {
            let b = if little { c[size - 1 - i] } else { c[i] };
            v = (v << 8) | b as u64;
        }
        let val = if signed && size < 8 && (v >> (size * 8 - 1)) & 1 == 1 {
            (v | (!0u64 << (size * 8))) as i64
        } else {
            v as i64
        };
        if !signed && val < 0 {
            return Err(Error::format(path, "unsigned value too large"));
        }
        out.push(val);
    }
    if header.fortran_order && header.shape.len() > 1 {
        return Err(Error::format(path, "Fortran-ordered index arrays are not supported"));
    }
    Ok((header.shape, out))
}

/// Bytes of a v1.0 header for `descr` and `shape`, padded so the data starts at a multiple of 64.
pub fn header_bytes(descr: &str, shape: &[usize]) -> Vec<u8> {
    let shape_txt = match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!("({})", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_txt}, }}");
    let total = 10 + dict.len() + 1;
    let pad = (64 - total % 64) % 64;
    dict.push_str(&" ".repeat(pad));
    dict.push('\n');
    let mut out = Vec::with_capacity(10 + dict.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// Plain element types this crate writes.
pub trait NpyElement: Copy {
    /// NumPy `descr`.
    const DESCR: &'static str;
    /// Appends the little-endian bytes.
    fn put(self, out: &mut Vec<u8>);
}
impl NpyElement for f32 {
    const DESCR: &'static str = "<f4";
    fn put(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}
impl NpyElement for u32 {
    const DESCR: &'static str = "<u4";
    fn put(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}
impl NpyElement for i64 {
    const DESCR: &'static str = "<i8";
    fn put(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}

/// Serialises an array to `.npy` bytes.
pub fn to_bytes<T: NpyElement>(shape: &[usize], data: &[T]) -> Vec<u8> {
    let mut out = header_bytes(T::DESCR, shape);
    out.reserve(data.len() * 8);
    for &v in data {
        v.put(&mut out);
    }
    out
}

/// Streams the `.npy` bytes of the concatenation of `parts`, an array of `shape`, into `w`.
fn write_npy_parts<'a, T: NpyElement + 'a>(
    w: &mut dyn Write,
    shape: &[usize],
    parts: impl IntoIterator<Item = &'a [T]>,
) -> std::io::Result<()> {
    let n: usize = shape.iter().product();
    w.write_all(&header_bytes(T::DESCR, shape))?;
    let mut buf = Vec::with_capacity(1 << 16);
    let mut written = 0usize;
    for part in parts {
        written += part.len();
        for chunk in part.chunks(1 << 13) {
            buf.clear();
            for &v in chunk {
                v.put(&mut buf);
            }
            w.write_all(&buf)?;
        }
    }
    if written != n {
        return Err(std::io::Error::other(format!("{written} values for an array of shape {shape:?}")));
    }
    Ok(())
}

/// Writes an array as a `.npy` file (atomically, see `crate::output_files`).
pub fn write<T: NpyElement>(path: &Path, shape: &[usize], data: &[T]) -> Result<()> {
    write_parts(path, shape, [data])
}

/// Writes the concatenation of `parts` as one `.npy` array of `shape` (atomically, see
/// [`crate::output_files`]), streaming: no concatenated copy in memory.
pub(crate) fn write_parts<'a, T: NpyElement + 'a>(
    path: &Path,
    shape: &[usize],
    parts: impl IntoIterator<Item = &'a [T]>,
) -> Result<()> {
    stage_parts(path, shape, parts)?.commit()
}

/// [`write_parts`] staged, not yet in place ([`crate::output_files::stage`]): `export-gt` stages every
/// file of its folder before committing any.
pub(crate) fn stage_parts<'a, T: NpyElement + 'a>(
    path: &Path,
    shape: &[usize],
    parts: impl IntoIterator<Item = &'a [T]>,
) -> Result<crate::output_files::Staged> {
    crate::output_files::stage(path, |w| write_npy_parts(w, shape, parts))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_header_is_64_aligned() {
        // NumPy >= 1.?? aligns the data to 64 bytes; our writer does the same so np.load can mmap it.
        let b = to_bytes(&[2, 3], &[1f32, 2., 3., 4., 5., 6.]);
        let h = read_header(Path::new("x"), &mut &b[..]).unwrap();
        assert_eq!(h.data_offset % 64, 0);
        assert_eq!(h.shape, vec![2, 3]);
        assert_eq!(b.len(), h.data_offset + 24);
    }

    #[test]
    fn f16_conversion_matches_known_values() {
        // 0x3c00 = 1.0, 0xc000 = -2.0, 0x0001 = 2^-24 (smallest subnormal), 0x7bff = 65504 (max half).
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
        assert_eq!(f16_to_f32(0x7bff), 65504.0);
    }

    #[test]
    fn fortran_order_is_transposed() {
        // Column-major [[1,2,3],[4,5,6]] is stored 1,4,2,5,3,6.
        let out = transpose_fortran(&[2, 3], vec![1., 4., 2., 5., 3., 6.]);
        assert_eq!(out, vec![1., 2., 3., 4., 5., 6.]);
    }
}

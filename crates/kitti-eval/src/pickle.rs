//! A restricted reader of the Python pickles NumPy writes for object arrays of ndarrays (the
//! payload of monodepth2's ragged `gt_depths.npz`, spec §4.3). Nothing is executed: the reader
//! knows the handful of opcodes such pickles use (protocols 2 to 5, as Python 2 and 3 write
//! them) and four Python callables, which it *interprets* rather than calls:
//!
//! * `numpy.core.multiarray._reconstruct` / `numpy._core.multiarray._reconstruct` (an empty
//!   array, filled by `BUILD` with `(1, shape, dtype, is_fortran, data)`);
//! * `numpy.dtype` (`dtype('f4', False, True)`, then `BUILD` with its byte order);
//! * `numpy.ndarray` (only as the first argument of `_reconstruct`);
//! * `_codecs.encode(text, 'latin1')`, how protocol 2 under Python 3 spells `bytes`.
//!
//! Any other global (`os.system`, `builtins.eval`, …), any other opcode, a structured or flexible
//! dtype, or data whose length does not match its shape is a named [`Error::Format`]: the reader
//! refuses rather than skips. Lengths are checked against the bytes actually read (a length
//! prefix never allocates by itself) and against the caller's byte budget, and each numeric array
//! is handed to the caller's converter as soon as it is built, so its raw bytes are freed before
//! the next one is read.
//!
//! Nothing recurses on the pickle's structure: containers nest at most [`MAX_NESTING`] levels,
//! and values are dropped by an explicit work list ([`Value`]'s `Drop`), so a 1 KB pickle of a
//! million nested tuples is a named error, not a stack overflow.

use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::io::Read;
use std::path::Path;
use std::rc::Rc;

use crate::error::{Error, Result};

/// Longest line of a text `GLOBAL` opcode (module or name); real ones are under 40 bytes.
const MAX_GLOBAL_LINE: usize = 256;
/// Largest dimension count of an array in the pickle (NumPy's own limit is 64).
const MAX_DIMS: usize = 64;
/// Deepest nesting of tuples, lists and object arrays accepted. A numpy object array of maps
/// nests 4 levels (the array, its list of elements, each element's state tuple, its shape
/// tuple); 32 leaves room for any numpy writer and none for a pickle built to exhaust the stack.
pub(crate) const MAX_NESTING: usize = 32;

/// A numeric array found in the pickle, as stored: `descr` is NumPy's type string (`"<f4"`).
#[derive(Debug, Clone, PartialEq)]
pub struct RawArray {
    /// Shape.
    pub shape: Vec<usize>,
    /// Byte order and type code, e.g. `"<f4"`, `"<i8"`, `"|b1"`.
    pub descr: String,
    /// Column-major element order.
    pub fortran_order: bool,
    /// The elements' bytes (exactly `product(shape) · itemsize`).
    pub data: Vec<u8>,
}

/// The Python callables a NumPy array pickle may name; nothing else is accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Global {
    Reconstruct,
    Ndarray,
    Dtype,
    CodecsEncode,
}

impl Global {
    fn lookup(module: &str, name: &str) -> Option<Global> {
        match (module, name) {
            ("numpy.core.multiarray" | "numpy._core.multiarray", "_reconstruct") => Some(Global::Reconstruct),
            ("numpy", "ndarray") => Some(Global::Ndarray),
            ("numpy", "dtype") => Some(Global::Dtype),
            ("_codecs", "encode") => Some(Global::CodecsEncode),
            _ => None,
        }
    }
}

/// A dtype: its code from `dtype(code, ...)`, its byte order once `BUILD` has set it.
#[derive(Debug)]
struct Dtype {
    code: String,
    byteorder: Option<String>,
}

/// An ndarray from `_reconstruct`, before and after its `BUILD`.
#[derive(Debug)]
enum Array {
    Unbuilt,
    /// A numeric array, converted: its index among the converter's results.
    Converted(usize),
    /// An object array: its shape, elements and nesting depth.
    Objects {
        shape: Vec<usize>,
        items: Vec<Value>,
        depth: usize,
    },
}

/// A list's elements and its nesting depth (1 + the deepest element's).
#[derive(Debug, Default)]
struct List {
    items: RefCell<Vec<Value>>,
    depth: Cell<usize>,
}

/// A raw-data buffer; `None` once an array has taken it (using it again is refused).
type BytesCell = RefCell<Option<Vec<u8>>>;

#[derive(Debug, Clone)]
enum Value {
    None,
    Bool(bool),
    Int(i64),
    Bytes(Rc<BytesCell>),
    Str(Rc<str>),
    /// Elements and nesting depth.
    Tuple(Rc<[Value]>, usize),
    List(Rc<List>),
    Global(Global),
    Dtype(Rc<RefCell<Dtype>>),
    Array(Rc<RefCell<Array>>),
}

impl Value {
    fn kind(&self) -> &'static str {
        match self {
            Value::None => "None",
            Value::Bool(_) => "a bool",
            Value::Int(_) => "an int",
            Value::Bytes(_) => "bytes",
            Value::Str(_) => "a str",
            Value::Tuple(..) => "a tuple",
            Value::List(_) => "a list",
            Value::Global(_) => "a numpy callable",
            Value::Dtype(_) => "a dtype",
            Value::Array(_) => "an ndarray",
        }
    }

    /// Nesting depth: 0 for a scalar, 1 + the deepest element's for a container.
    fn depth(&self) -> usize {
        match self {
            Value::Tuple(_, d) => *d,
            Value::List(l) => l.depth.get(),
            Value::Array(a) => match a.try_borrow().as_deref() {
                Ok(Array::Objects { depth, .. }) => *depth,
                Ok(_) => 0,
                Err(_) => usize::MAX,
            },
            _ => 0,
        }
    }

    /// Moves the elements of a container that nothing else references into `out`.
    fn take_children(&mut self, out: &mut Vec<Value>) {
        match self {
            Value::Tuple(items, _) => {
                if let Some(items) = Rc::get_mut(items) {
                    out.extend(items.iter_mut().map(|v| std::mem::replace(v, Value::None)));
                }
            }
            Value::List(l) => {
                if let Some(l) = Rc::get_mut(l) {
                    out.append(l.items.get_mut());
                }
            }
            Value::Array(a) => {
                if let Some(a) = Rc::get_mut(a) {
                    if let Array::Objects { items, .. } = a.get_mut() {
                        out.append(items);
                    }
                }
            }
            _ => {}
        }
    }

    fn bytes(data: Vec<u8>) -> Value {
        Value::Bytes(Rc::new(RefCell::new(Some(data))))
    }

    /// Text from a `str`, or from Python 2 `str` (pickled as bytes) when it is ASCII.
    fn text(&self) -> Option<String> {
        match self {
            Value::Str(s) => Some(s.to_string()),
            Value::Bytes(b) => {
                b.borrow().as_ref().filter(|b| b.is_ascii()).map(|b| b.iter().map(|&c| c as char).collect())
            }
            _ => None,
        }
    }
}

impl Drop for Value {
    /// Drops nested containers from a work list instead of the recursive drop glue, whose depth
    /// would be the pickle's (a container is emptied here before it is freed).
    fn drop(&mut self) {
        let mut work = Vec::new();
        self.take_children(&mut work);
        while let Some(mut v) = work.pop() {
            v.take_children(&mut work);
        }
    }
}

/// Name of an opcode byte, for the message that refuses it.
fn opcode_name(op: u8) -> &'static str {
    match op {
        b'(' => "MARK",
        b'.' => "STOP",
        b'0' => "POP",
        b'1' => "POP_MARK",
        b'2' => "DUP",
        b'F' => "FLOAT",
        b'I' => "INT",
        b'J' => "BININT",
        b'K' => "BININT1",
        b'L' => "LONG",
        b'M' => "BININT2",
        b'N' => "NONE",
        b'P' => "PERSID",
        b'Q' => "BINPERSID",
        b'R' => "REDUCE",
        b'S' => "STRING",
        b'T' => "BINSTRING",
        b'U' => "SHORT_BINSTRING",
        b'V' => "UNICODE",
        b'X' => "BINUNICODE",
        b'a' => "APPEND",
        b'b' => "BUILD",
        b'c' => "GLOBAL",
        b'd' => "DICT",
        b'}' => "EMPTY_DICT",
        b'e' => "APPENDS",
        b'g' => "GET",
        b'h' => "BINGET",
        b'i' => "INST",
        b'j' => "LONG_BINGET",
        b'l' => "LIST",
        b']' => "EMPTY_LIST",
        b'o' => "OBJ",
        b'p' => "PUT",
        b'q' => "BINPUT",
        b'r' => "LONG_BINPUT",
        b's' => "SETITEM",
        b't' => "TUPLE",
        b')' => "EMPTY_TUPLE",
        b'u' => "SETITEMS",
        b'G' => "BINFLOAT",
        b'B' => "BINBYTES",
        b'C' => "SHORT_BINBYTES",
        0x80 => "PROTO",
        0x81 => "NEWOBJ",
        0x82 => "EXT1",
        0x83 => "EXT2",
        0x84 => "EXT4",
        0x85 => "TUPLE1",
        0x86 => "TUPLE2",
        0x87 => "TUPLE3",
        0x88 => "NEWTRUE",
        0x89 => "NEWFALSE",
        0x8a => "LONG1",
        0x8b => "LONG4",
        0x8c => "SHORT_BINUNICODE",
        0x8d => "BINUNICODE8",
        0x8e => "BINBYTES8",
        0x8f => "EMPTY_SET",
        0x90 => "ADDITEMS",
        0x91 => "FROZENSET",
        0x92 => "NEWOBJ_EX",
        0x93 => "STACK_GLOBAL",
        0x94 => "MEMOIZE",
        0x95 => "FRAME",
        0x96 => "BYTEARRAY8",
        0x97 => "NEXT_BUFFER",
        0x98 => "READONLY_BUFFER",
        _ => "unknown",
    }
}

/// The interpreter state. `convert` turns each numeric array into the caller's type.
struct Unpickler<'p, R, T, F> {
    path: &'p Path,
    reader: R,
    /// Bytes consumed so far (for messages).
    pos: u64,
    stack: Vec<Value>,
    marks: Vec<usize>,
    memo: HashMap<u32, Value>,
    convert: F,
    results: Vec<T>,
    /// Bytes that string payloads may still take (the caller's bound for the whole pickle).
    budget: u64,
}

impl<'p, R: Read, T, F: FnMut(usize, RawArray) -> Result<T>> Unpickler<'p, R, T, F> {
    fn err(&self, message: impl std::fmt::Display) -> Error {
        Error::format(self.path, format!("pickle (byte {}): {message}", self.pos))
    }

    fn read_exact(&mut self, buf: &mut [u8]) -> Result<()> {
        self.reader.read_exact(buf).map_err(|e| self.io_err(e))?;
        self.pos += buf.len() as u64;
        Ok(())
    }

    fn io_err(&self, e: std::io::Error) -> Error {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            self.err("truncated: the pickle ends before its STOP opcode")
        } else {
            Error::format(self.path, format!("cannot read the pickle: {e}"))
        }
    }

    fn byte(&mut self) -> Result<u8> {
        let mut b = [0u8; 1];
        self.read_exact(&mut b)?;
        Ok(b[0])
    }

    fn le<const N: usize>(&mut self) -> Result<[u8; N]> {
        let mut b = [0u8; N];
        self.read_exact(&mut b)?;
        Ok(b)
    }

    /// `n` bytes, read as they arrive: a length prefix larger than the data allocates nothing, and
    /// one beyond the remaining byte budget is refused before anything is read.
    fn payload(&mut self, n: u64) -> Result<Vec<u8>> {
        if n > self.budget {
            return Err(self.err(format!(
                "a {n}-byte string is beyond what the array's header allows ({} bytes left of the bound); \
                 refused before inflating it",
                self.budget
            )));
        }
        self.budget -= n;
        let mut out = Vec::new();
        let got = (&mut self.reader).take(n).read_to_end(&mut out).map_err(|e| self.io_err(e))?;
        self.pos += got as u64;
        if (got as u64) < n {
            return Err(self.err(format!("truncated: a {n}-byte string has only {got} bytes")));
        }
        Ok(out)
    }

    fn text_payload(&mut self, n: u64) -> Result<Value> {
        let bytes = self.payload(n)?;
        let s = String::from_utf8(bytes).map_err(|_| self.err("a str is not valid UTF-8"))?;
        Ok(Value::Str(s.into()))
    }

    /// A `\n`-terminated line of a text `GLOBAL`.
    fn line(&mut self) -> Result<String> {
        let mut out = Vec::new();
        loop {
            let b = self.byte()?;
            if b == b'\n' {
                break;
            }
            if out.len() == MAX_GLOBAL_LINE {
                return Err(self.err("a GLOBAL name is implausibly long"));
            }
            out.push(b);
        }
        String::from_utf8(out).map_err(|_| self.err("a GLOBAL name is not UTF-8"))
    }

    fn pop(&mut self) -> Result<Value> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.err("stack underflow (malformed pickle)"));
        }
        Ok(self.stack.pop().expect("checked"))
    }

    fn pop_mark(&mut self) -> Result<Vec<Value>> {
        let Some(m) = self.marks.pop() else { return Err(self.err("no MARK to pop to (malformed pickle)")) };
        Ok(self.stack.split_off(m))
    }

    fn top(&self) -> Result<&Value> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.err("stack underflow (malformed pickle)"));
        }
        Ok(self.stack.last().expect("checked"))
    }

    fn global(&self, module: &str, name: &str) -> Result<Value> {
        Global::lookup(module, name).map(Value::Global).ok_or_else(|| {
            self.err(format!(
                "refused the Python global '{module}.{name}': this reader accepts only numpy arrays and dtypes \
                 (numpy.core.multiarray._reconstruct, numpy.ndarray, numpy.dtype, _codecs.encode); \
                 nothing in the file was executed"
            ))
        })
    }

    fn memo_get(&self, key: u32) -> Result<Value> {
        self.memo.get(&key).cloned().ok_or_else(|| self.err(format!("memo key {key} was never stored")))
    }

    fn memo_put(&mut self, key: u32) -> Result<()> {
        let v = self.top()?.clone();
        self.memo.insert(key, v);
        Ok(())
    }

    /// `1 + ` the deepest of `items`, refused beyond [`MAX_NESTING`].
    fn nest(&self, items: &[Value]) -> Result<usize> {
        let depth = items.iter().map(Value::depth).max().unwrap_or(0).saturating_add(1);
        if depth > MAX_NESTING {
            return Err(
                self.err(format!("containers nested deeper than {MAX_NESTING} levels; a numpy array pickle nests 4"))
            );
        }
        Ok(depth)
    }

    fn tuple(&self, items: Vec<Value>) -> Result<Value> {
        let depth = self.nest(&items)?;
        Ok(Value::Tuple(items.into(), depth))
    }

    fn list(&self, items: Vec<Value>) -> Result<Value> {
        let depth = self.nest(&items)?;
        Ok(Value::List(Rc::new(List { items: RefCell::new(items), depth: Cell::new(depth) })))
    }

    fn list_extend(&mut self, items: Vec<Value>) -> Result<()> {
        let depth = self.nest(&items)?;
        match self.top()? {
            Value::List(l) => {
                l.items.borrow_mut().extend(items);
                l.depth.set(l.depth.get().max(depth));
                Ok(())
            }
            v => Err(self.err(format!("APPEND to {}, not a list", v.kind()))),
        }
    }

    fn dims(&self, v: &Value, what: &str) -> Result<Vec<usize>> {
        let Value::Tuple(t, _) = v else { return Err(self.err(format!("{what} is {}, not a tuple", v.kind()))) };
        if t.len() > MAX_DIMS {
            return Err(self.err(format!("{what} has {} dimensions", t.len())));
        }
        t.iter()
            .map(|d| match d {
                Value::Int(i) => {
                    usize::try_from(*i).map_err(|_| self.err(format!("{what} has a negative dimension {i}")))
                }
                v => Err(self.err(format!("{what} holds {}, not an int", v.kind()))),
            })
            .collect()
    }

    fn reduce(&mut self, func: Value, args: Value) -> Result<Value> {
        let Value::Global(g) = func else {
            return Err(self.err(format!("REDUCE calls {}, not a numpy callable", func.kind())));
        };
        let Value::Tuple(args, _) = &args else { return Err(self.err("REDUCE arguments are not a tuple")) };
        match (g, &args[..]) {
            (Global::Reconstruct, [Value::Global(Global::Ndarray), shape, typecode]) => {
                self.dims(shape, "the _reconstruct shape")?;
                if typecode.text().is_none() {
                    return Err(self.err(format!("the _reconstruct type code is {}", typecode.kind())));
                }
                Ok(Value::Array(Rc::new(RefCell::new(Array::Unbuilt))))
            }
            (Global::Dtype, [code, Value::Bool(_) | Value::Int(_), Value::Bool(_) | Value::Int(_)]) => {
                let code = code.text().ok_or_else(|| self.err(format!("dtype code is {}", code.kind())))?;
                Ok(Value::Dtype(Rc::new(RefCell::new(Dtype { code, byteorder: None }))))
            }
            (Global::CodecsEncode, [Value::Str(s), enc])
                if matches!(enc.text().as_deref(), Some("latin1" | "latin-1")) =>
            {
                let bytes: Option<Vec<u8>> = s.chars().map(|c| u8::try_from(u32::from(c)).ok()).collect();
                let bytes = bytes.ok_or_else(|| self.err("_codecs.encode of a str that is not Latin-1"))?;
                Ok(Value::bytes(bytes))
            }
            (g, a) => Err(self.err(format!(
                "{} called with {} argument(s) ({}), which numpy never writes",
                match g {
                    Global::Reconstruct => "numpy.core.multiarray._reconstruct",
                    Global::Ndarray => "numpy.ndarray",
                    Global::Dtype => "numpy.dtype",
                    Global::CodecsEncode => "_codecs.encode",
                },
                a.len(),
                a.iter().map(Value::kind).collect::<Vec<_>>().join(", ")
            ))),
        }
    }

    fn build_dtype(&self, dt: &RefCell<Dtype>, state: &Value) -> Result<()> {
        let Value::Tuple(t, _) = state else { return Err(self.err("dtype state is not a tuple")) };
        // (version, byteorder, subarray, names, fields, elsize, alignment, flags[, metadata])
        let plain = matches!(t.len(), 8 | 9)
            && matches!(t[0], Value::Int(3 | 4))
            && matches!((&t[2], &t[3], &t[4]), (Value::None, Value::None, Value::None))
            && matches!((&t[5], &t[6]), (Value::Int(-1), Value::Int(-1)))
            && matches!(t[7], Value::Int(_))
            && matches!(t.get(8), None | Some(Value::None));
        let code = dt.borrow().code.clone();
        if !plain {
            return Err(self.err(format!(
                "dtype '{code}' is structured, a sub-array, flexible or has metadata; expected a plain number type"
            )));
        }
        let order = t[1].text().ok_or_else(|| self.err("dtype byte order is not text"))?;
        dt.borrow_mut().byteorder = Some(order);
        Ok(())
    }

    fn build_array(&mut self, arr: &RefCell<Array>, state: &Value) -> Result<()> {
        if !matches!(*arr.borrow(), Array::Unbuilt) {
            return Err(self.err("an ndarray is BUILT twice"));
        }
        let Value::Tuple(t, _) = state else { return Err(self.err("ndarray state is not a tuple")) };
        let [Value::Int(1), shape, Value::Dtype(dt), Value::Bool(fortran_order), data] = &t[..] else {
            return Err(self.err(format!(
                "ndarray state is ({}), not (1, shape, dtype, is_fortran, data)",
                t.iter().map(Value::kind).collect::<Vec<_>>().join(", ")
            )));
        };
        let shape = self.dims(shape, "the array shape")?;
        let (code, order) = {
            let d = dt.borrow();
            let Some(order) = d.byteorder.clone() else { return Err(self.err("an array's dtype was never BUILT")) };
            (d.code.clone(), order)
        };
        let n = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        let Some(n) = n else { return Err(self.err(format!("shape {shape:?} is too large"))) };
        if code.starts_with('O') {
            let Value::List(list) = data else { return Err(self.err("object array data is not a list")) };
            let items = list.items.borrow().clone();
            if items.len() != n {
                return Err(self.err(format!("object array of shape {shape:?} holds {} elements", items.len())));
            }
            let depth = self.nest(&items)?;
            *arr.borrow_mut() = Array::Objects { shape, items, depth };
            return Ok(());
        }
        let itemsize = code
            .get(1..)
            .filter(|s| matches!(code.as_bytes()[0], b'b' | b'i' | b'u' | b'f' | b'c') && !s.is_empty())
            .and_then(|s| s.parse::<usize>().ok())
            .ok_or_else(|| self.err(format!("dtype '{order}{code}' is not a number type")))?;
        let Value::Bytes(cell) = data else {
            return Err(self.err(format!("array data is {}, not bytes", data.kind())));
        };
        let Some(bytes) = cell.borrow_mut().take() else {
            return Err(self.err("the same raw data is used by two arrays (numpy never writes that)"));
        };
        if Some(bytes.len()) != n.checked_mul(itemsize) {
            return Err(self.err(format!(
                "array of shape {shape:?} and dtype '{order}{code}' needs {n}·{itemsize} bytes, the pickle holds {}",
                bytes.len()
            )));
        }
        let raw = RawArray { shape, descr: format!("{order}{code}"), fortran_order: *fortran_order, data: bytes };
        let index = self.results.len();
        let converted = (self.convert)(index, raw)?;
        self.results.push(converted);
        *arr.borrow_mut() = Array::Converted(index);
        Ok(())
    }

    /// Runs to `STOP` and returns the top-level value.
    fn run(&mut self) -> Result<Value> {
        loop {
            let at = self.pos;
            let op = self.byte()?;
            match op {
                0x80 => {
                    let v = self.byte()?;
                    if !(2..=5).contains(&v) {
                        return Err(self.err(format!("pickle protocol {v}; numpy writes protocols 2 to 5")));
                    }
                }
                0x95 => {
                    self.le::<8>()?;
                }
                b'.' => {
                    let v = self.pop()?;
                    if !self.stack.is_empty() || !self.marks.is_empty() {
                        return Err(self.err("values left on the stack at STOP (malformed pickle)"));
                    }
                    return Ok(v);
                }
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    let g = self.global(&module, &name)?;
                    self.stack.push(g);
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    let (Value::Str(m), Value::Str(n)) = (&module, &name) else {
                        return Err(self.err("STACK_GLOBAL of values that are not str"));
                    };
                    let g = self.global(m, n)?;
                    self.stack.push(g);
                }
                0x94 => {
                    let key = u32::try_from(self.memo.len()).map_err(|_| self.err("memo overflow"))?;
                    self.memo_put(key)?;
                }
                b'q' => {
                    let k = self.byte()?;
                    self.memo_put(k as u32)?;
                }
                b'r' => {
                    let k = u32::from_le_bytes(self.le()?);
                    self.memo_put(k)?;
                }
                b'h' => {
                    let k = self.byte()?;
                    let v = self.memo_get(k as u32)?;
                    self.stack.push(v);
                }
                b'j' => {
                    let k = u32::from_le_bytes(self.le()?);
                    let v = self.memo_get(k)?;
                    self.stack.push(v);
                }
                b'(' => self.marks.push(self.stack.len()),
                b't' => {
                    let items = self.pop_mark()?;
                    let v = self.tuple(items)?;
                    self.stack.push(v);
                }
                b')' => self.stack.push(Value::Tuple(Rc::from(Vec::new()), 1)),
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    let v = self.tuple(items)?;
                    self.stack.push(v);
                }
                b']' => {
                    let v = self.list(Vec::new())?;
                    self.stack.push(v);
                }
                b'l' => {
                    let items = self.pop_mark()?;
                    let v = self.list(items)?;
                    self.stack.push(v);
                }
                b'a' => {
                    let v = self.pop()?;
                    self.list_extend(vec![v])?;
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    self.list_extend(items)?;
                }
                b'J' => {
                    let v = i32::from_le_bytes(self.le()?);
                    self.stack.push(Value::Int(v as i64));
                }
                b'K' => {
                    let v = self.byte()?;
                    self.stack.push(Value::Int(v as i64));
                }
                b'M' => {
                    let v = u16::from_le_bytes(self.le()?);
                    self.stack.push(Value::Int(v as i64));
                }
                0x8a => {
                    let n = self.byte()? as usize;
                    if n > 8 {
                        return Err(self.err(format!("LONG1 of {n} bytes: an integer beyond 64 bits")));
                    }
                    let mut b = [0u8; 8];
                    self.read_exact(&mut b[..n])?;
                    if n > 0 && b[n - 1] & 0x80 != 0 {
                        b[n..].fill(0xff);
                    }
                    self.stack.push(Value::Int(i64::from_le_bytes(b)));
                }
                b'C' | b'U' => {
                    let n = self.byte()?;
                    let v = self.payload(n as u64)?;
                    self.stack.push(Value::bytes(v));
                }
                b'B' => {
                    let n = u32::from_le_bytes(self.le()?);
                    let v = self.payload(n as u64)?;
                    self.stack.push(Value::bytes(v));
                }
                b'T' => {
                    let n = i32::from_le_bytes(self.le()?);
                    let n = u64::try_from(n).map_err(|_| self.err("BINSTRING of negative length"))?;
                    let v = self.payload(n)?;
                    self.stack.push(Value::bytes(v));
                }
                0x8e => {
                    let n = u64::from_le_bytes(self.le()?);
                    let v = self.payload(n)?;
                    self.stack.push(Value::bytes(v));
                }
                0x8c => {
                    let n = self.byte()?;
                    let v = self.text_payload(n as u64)?;
                    self.stack.push(v);
                }
                b'X' => {
                    let n = u32::from_le_bytes(self.le()?);
                    let v = self.text_payload(n as u64)?;
                    self.stack.push(v);
                }
                0x8d => {
                    let n = u64::from_le_bytes(self.le()?);
                    let v = self.text_payload(n)?;
                    self.stack.push(v);
                }
                b'N' => self.stack.push(Value::None),
                0x88 => self.stack.push(Value::Bool(true)),
                0x89 => self.stack.push(Value::Bool(false)),
                b'R' => {
                    let args = self.pop()?;
                    let func = self.pop()?;
                    let v = self.reduce(func, args)?;
                    self.stack.push(v);
                }
                b'b' => {
                    let state = self.pop()?;
                    let target = self.top()?.clone();
                    match &target {
                        Value::Dtype(d) => self.build_dtype(d, &state)?,
                        Value::Array(a) => self.build_array(a, &state)?,
                        v => return Err(self.err(format!("BUILD of {}, not an ndarray or dtype", v.kind()))),
                    }
                }
                _ => {
                    self.pos = at;
                    return Err(self.err(format!(
                        "opcode 0x{op:02x} ({}) is not part of a numpy array pickle; refused, nothing was executed",
                        opcode_name(op)
                    )));
                }
            }
        }
    }
}

/// Reads a pickled 1-D NumPy object array of numeric ndarrays from `reader` (the payload of an
/// `|O` `.npy`, up to and including `STOP`), converting each numeric array with `convert(i, array)`
/// as it is read (`i` counts arrays in pickle order, which for numpy's pickles is element order).
/// Returns the converted elements in the object array's order. `path` names the file in errors.
/// `max_bytes` bounds the strings the pickle may hold in all (the raw data of its arrays): a
/// larger length is refused before its bytes are inflated.
pub fn read_object_array<T: Clone>(
    path: &Path,
    reader: impl Read,
    max_bytes: u64,
    convert: impl FnMut(usize, RawArray) -> Result<T>,
) -> Result<Vec<T>> {
    let mut u = Unpickler {
        path,
        reader,
        pos: 0,
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
        convert,
        results: Vec::new(),
        budget: max_bytes,
    };
    let top = u.run()?;
    let Value::Array(arr) = &top else {
        return Err(u.err(format!("the pickle holds {}, not an ndarray", top.kind())));
    };
    let arr = arr.borrow();
    let items = match &*arr {
        Array::Objects { shape, items, .. } if shape.len() == 1 => items,
        Array::Objects { shape, .. } => {
            return Err(u.err(format!("object array of shape {shape:?}; expected one dimension (a list of maps)")))
        }
        Array::Converted(_) => return Err(u.err("the pickle holds a numeric array, not an object array of maps")),
        Array::Unbuilt => return Err(u.err("the top-level ndarray was never BUILT")),
    };
    items
        .iter()
        .enumerate()
        .map(|(i, v)| match v {
            Value::Array(a) => match &*a.borrow() {
                Array::Converted(k) => Ok(u.results[*k].clone()),
                Array::Objects { .. } => Err(u.err(format!("element {i} is itself an object array"))),
                Array::Unbuilt => Err(u.err(format!("element {i} is an ndarray that was never BUILT"))),
            },
            v => Err(u.err(format!("element {i} is {}, not an ndarray", v.kind()))),
        })
        .collect()
}

//! The JSON kitti-eval writes and reads, through `serde_json`, in the layout its files have always
//! had: Python's `json.dumps` separators (`", "`, `": "`), one line per field of a multi-line
//! top-level object, one line per object inside an array, everything else inline:
//!
//! ```text
//! {
//!   "abs_rel": 0.1,
//!   "protocol": {"preset": "monodepth2", "ground_truth": {"type": "export-gt"}},
//!   "per_image": [
//!     {"index": 0, "abs_rel": 0.1},
//!     {"index": 1, "abs_rel": 0.1}
//!   ],
//!   "snippet_ate": [0.5, 0.25]
//! }
//! ```
//!
//! Floats are written shortest-round-trip (`serde_json`), non-finite ones as `null`.

use std::io::{self, Write};

use serde::de::{Deserializer, MapAccess, Visitor};
use serde::Serialize;
use serde_json::ser::Formatter;
use serde_json::Value;

/// One open container of [`Layout`].
enum Open {
    /// An object; `multiline`: one field a line (the top-level object, when asked for).
    Object { multiline: bool },
    /// An array; `of_objects`: it holds objects, each on a line of its own.
    Array { of_objects: bool },
}

/// The `serde_json` formatter of the layout in the module docs.
struct Layout {
    open: Vec<Open>,
    /// Whether the top-level object goes one field a line.
    multiline_top: bool,
}

fn newline<W: ?Sized + Write>(w: &mut W, depth: usize) -> io::Result<()> {
    w.write_all(b"\n")?;
    (0..depth).try_for_each(|_| w.write_all(b"  "))
}

impl Formatter for Layout {
    fn begin_array<W: ?Sized + Write>(&mut self, w: &mut W) -> io::Result<()> {
        self.open.push(Open::Array { of_objects: false });
        w.write_all(b"[")
    }

    fn end_array<W: ?Sized + Write>(&mut self, w: &mut W) -> io::Result<()> {
        if let Some(Open::Array { of_objects: true }) = self.open.pop() {
            newline(w, self.open.len())?;
        }
        w.write_all(b"]")
    }

    fn begin_array_value<W: ?Sized + Write>(&mut self, w: &mut W, first: bool) -> io::Result<()> {
        match (first, self.open.last()) {
            (true, _) => Ok(()),
            // The next object starts a line of its own (`begin_object`).
            (false, Some(Open::Array { of_objects: true })) => w.write_all(b","),
            (false, _) => w.write_all(b", "),
        }
    }

    fn begin_object<W: ?Sized + Write>(&mut self, w: &mut W) -> io::Result<()> {
        let depth = self.open.len();
        if let Some(Open::Array { of_objects }) = self.open.last_mut() {
            *of_objects = true;
            newline(w, depth)?;
        }
        self.open.push(Open::Object { multiline: depth == 0 && self.multiline_top });
        w.write_all(b"{")
    }

    fn end_object<W: ?Sized + Write>(&mut self, w: &mut W) -> io::Result<()> {
        if let Some(Open::Object { multiline: true }) = self.open.pop() {
            newline(w, self.open.len())?;
        }
        w.write_all(b"}")
    }

    fn begin_object_key<W: ?Sized + Write>(&mut self, w: &mut W, first: bool) -> io::Result<()> {
        if !first {
            w.write_all(b",")?;
        }
        match self.open.last() {
            Some(Open::Object { multiline: true }) => newline(w, self.open.len()),
            _ if first => Ok(()),
            _ => w.write_all(b" "),
        }
    }

    fn begin_object_value<W: ?Sized + Write>(&mut self, w: &mut W) -> io::Result<()> {
        w.write_all(b": ")
    }
}

/// `value` as JSON text in the layout of the module docs, with a final newline; `multiline`: the
/// top-level object one field a line (else all on one line).
pub(crate) fn to_text<T: Serialize + ?Sized>(value: &T, multiline: bool) -> String {
    let mut out = Vec::new();
    let mut ser =
        serde_json::Serializer::with_formatter(&mut out, Layout { open: Vec::new(), multiline_top: multiline });
    // Writing to a Vec cannot fail, and the documents are plain structs with string keys.
    value.serialize(&mut ser).expect("a kitti-eval JSON document serializes");
    out.push(b'\n');
    String::from_utf8(out).expect("serde_json writes UTF-8")
}

/// The fields of the JSON object `text`, in file order and with duplicates kept (for the caller
/// to refuse them, which a map would hide). Any other JSON value, or text after it, is an error.
pub(crate) fn object_fields(text: &str) -> Result<Vec<(String, Value)>, serde_json::Error> {
    struct Fields;

    impl<'de> Visitor<'de> for Fields {
        type Value = Vec<(String, Value)>;

        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("a JSON object")
        }

        fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
            let mut fields = Vec::new();
            while let Some(field) = map.next_entry()? {
                fields.push(field);
            }
            Ok(fields)
        }
    }

    let mut de = serde_json::Deserializer::from_str(text);
    let fields = (&mut de).deserialize_map(Fields)?;
    de.end()?;
    Ok(fields)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize)]
    struct Doc {
        a: f64,
        inner: Inner,
        rows: Vec<Inner>,
        list: Vec<f64>,
        empty: Vec<Inner>,
    }

    #[derive(Serialize)]
    struct Inner {
        x: Option<f64>,
        s: &'static str,
    }

    #[test]
    fn layout_is_the_files_one() {
        let doc = Doc {
            a: 1.0,
            inner: Inner { x: None, s: "q\"" },
            rows: vec![Inner { x: Some(0.5), s: "" }, Inner { x: Some(f64::NAN), s: "" }],
            list: vec![0.25, f64::INFINITY],
            empty: vec![],
        };
        let want = "{\n  \"a\": 1.0,\n  \"inner\": {\"x\": null, \"s\": \"q\\\"\"},\n  \"rows\": [\n    {\"x\": 0.5, \"s\": \"\"},\n    {\"x\": null, \"s\": \"\"}\n  ],\n  \"list\": [0.25, null],\n  \"empty\": []\n}\n";
        assert_eq!(to_text(&doc, true), want);
        assert_eq!(to_text(&Inner { x: Some(2.0), s: "a" }, false), "{\"x\": 2.0, \"s\": \"a\"}\n");
    }

    #[test]
    fn object_fields_keep_order_and_duplicates_and_refuse_the_rest() {
        let f = object_fields(r#" {"b": 1, "a": [2], "b": null} "#).unwrap();
        let keys: Vec<&str> = f.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(keys, ["b", "a", "b"]);
        assert!(object_fields("[1]").is_err());
        assert!(object_fields("{} x").is_err());
        assert!(object_fields("{not json").is_err());
    }
}

//! The named options (`--protocol monodepth2`, `--eval-split eigen_benchmark`, …): one table per
//! enum, written once by `choice_enum!`, that gives the names the command line accepts, the
//! reports and `kitti_gt.json` write, and the Python bindings parse. No clap here: the command
//! line (feature `cli`) builds its `clap::ValueEnum` from the same table.

use crate::error::Error;

/// A choice enum: a fixed set of values, each with a name and other accepted spellings.
pub trait Choice: Copy + Sized + 'static {
    /// Every value, in the order the command line lists them.
    const ALL: &'static [Self];
    /// The name on the command line, in reports, in `kitti_gt.json` and in Python.
    fn name(self) -> &'static str;
    /// Other spellings accepted when parsing (`eigen-benchmark`).
    fn aliases(self) -> &'static [&'static str];
    /// The value's doc comment, one entry per line (the command line's help for the value).
    fn doc(self) -> &'static [&'static str];
}

/// Parses one of a choice enum's names or aliases (`"monodepth2"`, `"eigen-benchmark"`, …), exactly
/// and case-sensitively, as the command line does; the error ([`Error::UnknownChoice`]) lists the
/// names.
pub fn parse_choice<T: Choice>(what: &str, value: &str) -> Result<T, Error> {
    T::ALL.iter().copied().find(|v| v.name() == value || v.aliases().contains(&value)).ok_or_else(|| {
        let names: Vec<String> = T::ALL.iter().map(|v| format!("'{}'", v.name())).collect();
        Error::UnknownChoice { option: what.to_string(), value: value.to_string(), choices: names.join(", ") }
    })
}

/// Defines a choice enum and its [`Choice`] table: each variant is written
/// `Variant = "name" | "alias" …`, followed by `[default]` for the `#[derive(Default)]` one.
macro_rules! choice_enum {
    (
        $(#[$meta:meta])*
        $vis:vis enum $name:ident {
            $(
                $(#[doc = $doc:literal])*
                $variant:ident = $value:literal $(| $alias:literal)* $([$default:ident])?
            ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        $vis enum $name {
            $( $(#[doc = $doc])* $(#[$default])? $variant, )+
        }

        impl $crate::choice::Choice for $name {
            const ALL: &'static [Self] = &[$($name::$variant),+];

            fn name(self) -> &'static str {
                match self { $($name::$variant => $value,)+ }
            }

            fn aliases(self) -> &'static [&'static str] {
                match self { $($name::$variant => &[$($alias),*],)+ }
            }

            fn doc(self) -> &'static [&'static str] {
                match self { $($name::$variant => &[$($doc),*],)+ }
            }
        }

        /// Written as its name (the reports' JSON).
        impl serde::Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
                s.serialize_str($crate::choice::Choice::name(*self))
            }
        }
    };
}
pub(crate) use choice_enum;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::split::EvalSplit;

    #[test]
    fn names_and_aliases_parse_back_and_others_are_refused() {
        assert_eq!(parse_choice::<EvalSplit>("eval_split", "eigen_benchmark").unwrap(), EvalSplit::EigenBenchmark);
        assert_eq!(parse_choice::<EvalSplit>("eval_split", "eigen-benchmark").unwrap(), EvalSplit::EigenBenchmark);
        // Exact and case-sensitive, like the command line.
        let e = parse_choice::<EvalSplit>("eval_split", "Eigen").unwrap_err();
        assert_eq!(e.to_string(), "eval_split must be one of 'eigen', 'eigen_benchmark', got 'Eigen'");
    }
}

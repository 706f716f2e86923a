//! The error type of every fallible warpcore function.

/// Why a warpcore call refused its input. Messages name the argument and the offending shape or
/// value, so the Python side can show them unchanged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// An array has the wrong shape, or two arrays disagree.
    #[error("{what}: expected shape {expected}, got {got}")]
    ShapeMismatch {
        /// Which argument(s) and which dimensions.
        what: String,
        /// The expected shape, e.g. `(…, 3, 128, 416)`.
        expected: String,
        /// The shape received.
        got: String,
    },
    /// A flat buffer's length does not match the shape given with it.
    #[error("{what}: buffer of {len} elements does not match shape {shape}")]
    BufferLength {
        /// Which argument or output buffer.
        what: String,
        /// Number of elements in the buffer.
        len: usize,
        /// The shape it should hold.
        shape: String,
    },
    /// An image is too small for the operation (e.g. SSIM's reflect padding needs 2 pixels).
    #[error("{what}: shape {got} is too small, {why}")]
    TooSmall {
        /// Which argument.
        what: String,
        /// The shape received.
        got: String,
        /// What the operation needs.
        why: String,
    },
    /// A scalar or matrix argument has a value outside its domain.
    #[error("{what}: invalid value {value}: {why}")]
    InvalidValue {
        /// Which argument.
        what: String,
        /// The value received, formatted.
        value: String,
        /// What is allowed.
        why: String,
    },
}

/// `Result` with warpcore's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// The option of `table` named `s` (a string switch from Python such as `tau_form`), or
/// [`Error::InvalidValue`] naming the switch `what`, the string received and every allowed name.
pub(crate) fn parse_option<T: Copy>(what: &str, s: &str, table: &[(&str, T)]) -> Result<T> {
    table.iter().find(|(name, _)| *name == s).map(|&(_, value)| value).ok_or_else(|| Error::InvalidValue {
        what: what.to_string(),
        value: format!("{s:?}"),
        why: format!("must be one of {}", table.iter().map(|(n, _)| format!("{n:?}")).collect::<Vec<_>>().join(", ")),
    })
}

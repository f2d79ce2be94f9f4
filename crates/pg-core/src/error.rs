//! The core's one error type. Every variant names the argument or stage at
//! fault so the Python layer can pass the message through unchanged
//! (`pg-py/src/errors.rs` maps variants to exception classes).

/// Result alias used throughout the core.
pub type Result<T> = std::result::Result<T, PgError>;

/// Everything that can go wrong in the core. No function panics on input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PgError {
    /// A parameter is out of its domain (negative voxel, NaN intrinsics...).
    #[error("invalid argument `{arg}`: {msg}")]
    InvalidArgument { arg: &'static str, msg: String },
    /// An array has the wrong length or shape.
    #[error("invalid shape for `{arg}`: expected {expected}, got {got}")]
    Shape {
        arg: &'static str,
        expected: String,
        got: String,
    },
    /// Fewer points than the algorithm needs.
    #[error("{stage}: too few points ({got}; need at least {need})")]
    TooFewPoints {
        stage: &'static str,
        got: usize,
        need: usize,
    },
    /// The input is geometrically degenerate (all identical, collinear...).
    #[error("{stage}: degenerate input: {msg}")]
    Degenerate { stage: &'static str, msg: String },
    /// A model search (RANSAC, fitting) found nothing acceptable.
    #[error("{stage}: no model found: {msg}")]
    NotFound { stage: &'static str, msg: String },
    /// The caller asked a long computation to stop (its cancel flag), and
    /// it did, returning nothing.
    #[error("{stage}: cancelled")]
    Cancelled { stage: &'static str },
    /// A buffer sized by the input could not be allocated (an infallible
    /// allocation would abort the process instead).
    #[error("cannot allocate {bytes} bytes for {what}")]
    OutOfMemory { what: &'static str, bytes: usize },
}

impl PgError {
    pub(crate) fn invalid(arg: &'static str, msg: impl Into<String>) -> Self {
        Self::InvalidArgument {
            arg,
            msg: msg.into(),
        }
    }
    pub(crate) fn shape(
        arg: &'static str,
        expected: impl Into<String>,
        got: impl std::fmt::Display,
    ) -> Self {
        Self::Shape {
            arg,
            expected: expected.into(),
            got: got.to_string(),
        }
    }
    pub(crate) fn too_few(stage: &'static str, got: usize, need: usize) -> Self {
        Self::TooFewPoints { stage, got, need }
    }
    pub(crate) fn degenerate(stage: &'static str, msg: impl Into<String>) -> Self {
        Self::Degenerate {
            stage,
            msg: msg.into(),
        }
    }
    /// An empty `Vec` with room for `len` elements, or [`PgError::OutOfMemory`]
    /// naming `what` the buffer holds.
    pub(crate) fn try_vec<T>(len: usize, what: &'static str) -> Result<Vec<T>> {
        let mut v = Vec::new();
        v.try_reserve_exact(len).map_err(|_| Self::OutOfMemory {
            what,
            bytes: len.saturating_mul(std::mem::size_of::<T>()),
        })?;
        Ok(v)
    }
    /// Room in `v` for `additional` more elements (amortised growth, as
    /// `push` would), or [`PgError::OutOfMemory`] naming `what`.
    pub(crate) fn try_reserve<T>(
        v: &mut Vec<T>,
        additional: usize,
        what: &'static str,
    ) -> Result<()> {
        v.try_reserve(additional).map_err(|_| Self::OutOfMemory {
            what,
            bytes: (v.len().saturating_add(additional)).saturating_mul(std::mem::size_of::<T>()),
        })
    }
    /// The items of `items` (as many as it says it has), or
    /// [`PgError::OutOfMemory`] naming `what`.
    pub(crate) fn try_collect<T>(
        items: impl ExactSizeIterator<Item = T>,
        what: &'static str,
    ) -> Result<Vec<T>> {
        let mut v = Self::try_vec(items.len(), what)?;
        v.extend(items);
        Ok(v)
    }
    /// `len` copies of `value`, or [`PgError::OutOfMemory`].
    pub(crate) fn try_filled<T: Clone>(len: usize, value: T, what: &'static str) -> Result<Vec<T>> {
        let mut v = Self::try_vec(len, what)?;
        v.resize(len, value);
        Ok(v)
    }
    pub(crate) fn not_found(stage: &'static str, msg: impl Into<String>) -> Self {
        Self::NotFound {
            stage,
            msg: msg.into(),
        }
    }
}

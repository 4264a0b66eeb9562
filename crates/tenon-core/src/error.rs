//! The error type of `tenon-core`: every way a descriptor or a conversion can be refused.

use thiserror::Error;

/// Errors raised when a descriptor or value fails validation.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CoreError {
    /// A numeric field is outside its allowed range (or not finite).
    #[error("{field} = {} is invalid: {reason}", crate::check::num(*.value))]
    OutOfRange {
        /// The field's name, with its unit (`hole.radius_mm`).
        field: String,
        /// The offending value, in the field's unit.
        value: f64,
        /// What the field must satisfy.
        reason: String,
    },
    /// The peg does not fit the hole: the clearance is zero or negative.
    #[error(
        "the peg does not fit the hole: clearance {clearance_mm:.4} mm along {axis} (must be > 0)"
    )]
    NoClearance {
        /// Signed clearance (hole minus peg, per side), millimetres.
        clearance_mm: f64,
        /// Which dimension (`radius`, `x`, `y`).
        axis: &'static str,
    },
    /// A round peg was paired with a rectangular hole or the other way round.
    #[error("peg shape {peg} does not match hole shape {hole}")]
    ShapeMismatch {
        /// The peg's shape name.
        peg: &'static str,
        /// The hole's shape name.
        hole: &'static str,
    },
    /// An action index outside `0..33`.
    #[error("action index {0} is out of range 0..33")]
    BadActionIndex(usize),
}

/// Checks that a part dimension is finite, strictly positive and at most a metre (the
/// simulator samples edges at fixed spacing, so a kilometre-wide peg would exhaust memory).
pub(crate) fn positive(field: &str, value: f64) -> Result<f64, CoreError> {
    crate::check::Limit::above(
        0.0,
        1.0,
        "m",
        "a part dimension, tenon models parts up to 1 m",
    )
    .check(field, value)
    .map_err(|e| CoreError::OutOfRange {
        field: e.field,
        value: e.value,
        reason: format!("must be in {}: {}", e.allowed, e.why),
    })
}

/// An error caused by another, kept as its source: what failed (`context`, its kind first,
/// as `checkpoint: metadata`) and why. The crates' error types carry it as their `Because`
/// variant.
#[derive(Debug, Error)]
#[error("{context}")]
pub struct Because {
    context: String,
    #[source]
    source: Box<dyn std::error::Error + Send + Sync>,
}

impl Because {
    /// `source` with what failed.
    pub fn new(
        context: impl Into<String>,
        source: impl Into<Box<dyn std::error::Error + Send + Sync>>,
    ) -> Self {
        Self {
            context: context.into(),
            source: source.into(),
        }
    }
}

/// An error and its causes as one line, `outer: cause: its cause`, each said once. tenon's
/// errors keep their cause as [`std::error::Error::source`] and do not print it themselves,
/// so a line that shows an error to a person (the CLI, the Python package, a log) goes through
/// here; a cause whose text the line already holds (an error from another crate that prints
/// its source and returns it too) is not said again.
pub fn chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut out = String::new();
    let mut next = Some(e);
    while let Some(cause) = next {
        let text = cause.to_string();
        let text = text.trim();
        if !text.is_empty() && !out.contains(text) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(text);
        }
        next = cause.source();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cause kept as a source and not printed.
    #[derive(Debug, Error)]
    #[error("reading {0}")]
    struct Reading(&'static str, #[source] std::io::Error);

    /// A cause printed and returned as a source, as some crates do.
    #[derive(Debug, Error)]
    #[error("parsing: {0}")]
    struct Both(#[source] std::io::Error);

    #[test]
    fn a_chain_says_every_cause_once() {
        let io = || std::io::Error::other("Is a directory");
        assert_eq!(
            chain(&Reading("a.toml", io())),
            "reading a.toml: Is a directory"
        );
        assert_eq!(chain(&Both(io())), "parsing: Is a directory");
        let range = CoreError::BadActionIndex(40);
        assert_eq!(chain(&range), range.to_string());
        let because = Because::new("checkpoint: metadata", io());
        assert_eq!(because.to_string(), "checkpoint: metadata");
        assert_eq!(chain(&because), "checkpoint: metadata: Is a directory");
    }
}

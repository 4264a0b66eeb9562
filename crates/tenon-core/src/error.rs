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

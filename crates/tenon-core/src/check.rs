//! The one range checker behind every configuration and wire value in tenon.
//!
//! A setting's allowed values are a [`Limit`]: an interval with open or closed ends, the unit it
//! is written in, and the reason for the bounds. A config's `validate` is a table of
//! `(field, value, limit)` rows given to [`check_all`], so each bound reads next to the field it
//! guards, and every refusal names the field, the value, the interval and the reason in the same
//! words ("motion.speed_mm_s = 1e-300 is outside [0.1, 1000] mm/s: slower never arrives").
//!
//! Every limit refuses NaN and the infinities. Integers are checked through `f64`, exact up to
//! 2^53, far beyond any bound here (a count that large is refused anyway).

use std::fmt;

use thiserror::Error;

/// An allowed interval for one numeric setting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limit {
    /// Lower end.
    pub min: f64,
    /// Upper end.
    pub max: f64,
    /// Whether `min` itself is refused.
    pub min_open: bool,
    /// Whether `max` itself is refused.
    pub max_open: bool,
    /// The unit the value is written in (`"mm/s"`, `""` for a count).
    pub unit: &'static str,
    /// Why these are the bounds, for the error message.
    pub why: &'static str,
}

impl Limit {
    /// `[min, max]`.
    pub const fn closed(min: f64, max: f64, unit: &'static str, why: &'static str) -> Self {
        Self {
            min,
            max,
            min_open: false,
            max_open: false,
            unit,
            why,
        }
    }

    /// `(min, max]`: typically `(0, max]` for a positive quantity.
    pub const fn above(min: f64, max: f64, unit: &'static str, why: &'static str) -> Self {
        Self {
            min,
            max,
            min_open: true,
            max_open: false,
            unit,
            why,
        }
    }

    /// Any finite value (coordinates, offsets that the caller bounds elsewhere).
    pub const fn finite(unit: &'static str) -> Self {
        Self::closed(f64::MIN, f64::MAX, unit, "must be a finite number")
    }

    /// Whether `v` lies inside.
    pub fn contains(&self, v: f64) -> bool {
        v.is_finite()
            && (if self.min_open {
                v > self.min
            } else {
                v >= self.min
            })
            && (if self.max_open {
                v < self.max
            } else {
                v <= self.max
            })
    }

    /// `Ok(v)` inside, else the error naming `field`.
    pub fn check(&self, field: &str, v: f64) -> Result<f64, RangeError> {
        if self.contains(v) {
            Ok(v)
        } else {
            Err(RangeError {
                field: field.to_owned(),
                value: v,
                allowed: self.to_string(),
                why: self.why.to_owned(),
            })
        }
    }
}

impl fmt::Display for Limit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.min == f64::MIN && self.max == f64::MAX {
            return write!(f, "finite numbers");
        }
        let (l, r) = (
            if self.min_open { '(' } else { '[' },
            if self.max_open { ')' } else { ']' },
        );
        write!(f, "{l}{}, {}{r}", num(self.min), num(self.max))?;
        if !self.unit.is_empty() {
            write!(f, " {}", self.unit)?;
        }
        Ok(())
    }
}

/// A value outside its [`Limit`].
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{field} = {} is outside {allowed}: {why}", num(*.value))]
pub struct RangeError {
    /// The field, as written in the file or on the wire (`motion.speed_mm_s`).
    pub field: String,
    /// The refused value.
    pub value: f64,
    /// The interval with its unit, as text.
    pub allowed: String,
    /// Why the bounds are what they are.
    pub why: String,
}

/// A number as a person reads it: `1e-300`, not three hundred zeros.
pub fn num(v: f64) -> String {
    if v != 0.0 && v.is_finite() && !(1e-4..1e9).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// Checks every row of a validation table; the first failure is the error.
pub fn check_all(rows: &[(&str, f64, Limit)]) -> Result<(), RangeError> {
    for (field, v, limit) in rows {
        limit.check(field, *v)?;
    }
    Ok(())
}

/// Checks every component of a vector setting against one limit (`field[k]` in the error).
pub fn check_each(field: &str, values: &[f64], limit: Limit) -> Result<(), RangeError> {
    for (k, v) in values.iter().enumerate() {
        limit.check(&format!("{field}[{k}]"), *v)?;
    }
    Ok(())
}

/// Checks a list setting's length: at most `max` entries (`len(field)` in the error), so that
/// no list a configuration gives makes an episode or a check loop or allocate without bound.
pub fn check_len(field: &str, len: usize, max: usize, why: &'static str) -> Result<(), RangeError> {
    Limit::closed(0.0, max as f64, "entries", why)
        .check(&format!("len({field})"), len as f64)
        .map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn open_and_closed_ends_and_non_finite_values() {
        let l = Limit::above(0.0, 10.0, "mm", "test");
        assert!(!l.contains(0.0));
        assert!(l.contains(1e-300));
        assert!(l.contains(10.0));
        assert!(!l.contains(10.000001));
        for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert!(!l.contains(v));
            assert!(!Limit::finite("").contains(v));
        }
        assert!(Limit::finite("").contains(-1e300));
        assert!(Limit::closed(0.0, 1.0, "", "x").contains(0.0));
    }

    #[test]
    fn the_error_names_field_value_interval_unit_and_reason() {
        let e = check_all(&[
            ("a_mm", 1.0, Limit::closed(0.0, 2.0, "mm", "fine")),
            (
                "motion.speed_mm_s",
                1e-300,
                Limit::closed(0.1, 1000.0, "mm/s", "slower never arrives"),
            ),
        ])
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "motion.speed_mm_s = 1e-300 is outside [0.1, 1000] mm/s: slower never arrives"
        );
        let e = check_len("env.aasm_angles_deg", 10_000, 16, "a view per wrist angle").unwrap_err();
        assert_eq!(
            e.to_string(),
            "len(env.aasm_angles_deg) = 10000 is outside [0, 16] entries: a view per wrist angle"
        );
        assert!(check_len("x", 16, 16, "").is_ok());
        let e = check_each("p", &[0.0, f64::NAN], Limit::finite("mm")).unwrap_err();
        assert_eq!(e.field, "p[1]");
        assert!(e.to_string().contains("finite numbers"));
    }
}

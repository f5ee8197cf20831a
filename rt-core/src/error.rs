//! Typed errors for everything a caller can get wrong.
//!
//! Every check names the field (as the HTTP API spells it, e.g. `gains.alpha`) and the
//! allowed range, so the server can turn a [`ParamError`] straight into a 422 with a field
//! path, and a script author reading the message knows what to change.

use std::fmt;

/// A parameter outside what the rig or the model accepts.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct ParamError {
    /// Field path, e.g. `payload.mass_kg`.
    pub field: String,
    /// Human-readable reason naming the allowed range.
    pub reason: String,
}

impl ParamError {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self { field: field.into(), reason: reason.into() }
    }
}

/// An inclusive or exclusive bound, for messages like `must be in (0, 0.1]`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Range {
    pub lo: f64,
    pub lo_open: bool,
    pub hi: f64,
    pub hi_open: bool,
    pub unit: &'static str,
}

impl fmt::Display for Range {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let l = if self.lo_open { '(' } else { '[' };
        let r = if self.hi_open { ')' } else { ']' };
        write!(f, "{l}{}, {}{r}", self.lo, self.hi)?;
        if !self.unit.is_empty() {
            write!(f, " {}", self.unit)?;
        }
        Ok(())
    }
}

impl Range {
    pub const fn closed(lo: f64, hi: f64, unit: &'static str) -> Self {
        Self { lo, lo_open: false, hi, hi_open: false, unit }
    }
    pub const fn open_closed(lo: f64, hi: f64, unit: &'static str) -> Self {
        Self { lo, lo_open: true, hi, hi_open: false, unit }
    }

    /// Checks `v` (NaN and infinities always fail).
    pub fn check(&self, field: &str, v: f64) -> Result<f64, ParamError> {
        let lo_ok = if self.lo_open { v > self.lo } else { v >= self.lo };
        let hi_ok = if self.hi_open { v < self.hi } else { v <= self.hi };
        if v.is_finite() && lo_ok && hi_ok {
            Ok(v)
        } else {
            Err(ParamError::new(field, format!("must be a number in {self}, got {v}")))
        }
    }
}

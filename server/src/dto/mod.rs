//! Wire types of the HTTP API (serde + OpenAPI schemas), one file per resource, and their
//! conversion to and from rt-core's types. The store sits below them: it speaks the domain's
//! types (`crate::domain`) and rt-core's, and imports nothing from here.
//!
//! Every request field but `rig` has the paper's default, so `{"rig": "sim"}` is the
//! paper's experiment. Unknown fields are refused. Each default is stated once: the function
//! that serde calls is also the one the schema reads (`#[schema(default = ...)]`).

mod analysis;
mod bookings;
pub mod defaults;
mod experiment;
mod health;
mod records;
mod rigs;
mod samples;
mod workflow;

pub use analysis::*;
pub use bookings::*;
pub use experiment::*;
pub use health::*;
pub use records::*;
pub use rigs::*;
pub use samples::*;
pub use workflow::*;

pub use crate::domain::{RunMode, Status};

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// An error, as RFC 9457 `application/problem+json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Problem {
    /// A URI naming the problem kind (`.../problems/validation`, `.../not-found`, ...).
    #[serde(rename = "type")]
    pub kind: String,
    /// The status code's reason phrase.
    pub title: String,
    /// The HTTP status code.
    pub status: u16,
    /// What went wrong and what to change.
    pub detail: String,
    /// For validation errors: the field path, e.g. `gains.alpha`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

/// Integer fields that also take a JSON number with no fractional part (`6.0`), as JSON
/// Schema's `integer` does; anything else is refused with the field's path.
pub(crate) mod integer {
    use serde::de::{Deserializer, Error};
    use serde::Deserialize;

    fn integral<'de, D: Deserializer<'de>, T: TryFrom<u64>>(n: serde_json::Number) -> Result<T, D::Error> {
        let v = match (n.as_u64(), n.as_f64()) {
            (Some(v), _) => v,
            // `u64::MAX as f64` is 2^64 itself, which does not fit: strictly below it.
            (None, Some(f)) if f >= 0.0 && f.fract() == 0.0 && f < u64::MAX as f64 => f as u64,
            _ => return Err(D::Error::custom(format!("must be a non-negative integer, got {n}"))),
        };
        T::try_from(v).map_err(|_| D::Error::custom(format!("{v} is out of range")))
    }

    pub fn de<'de, D: Deserializer<'de>, T: TryFrom<u64>>(d: D) -> Result<T, D::Error> {
        integral::<D, T>(serde_json::Number::deserialize(d)?)
    }

    pub fn de_opt<'de, D: Deserializer<'de>, T: TryFrom<u64>>(d: D) -> Result<Option<T>, D::Error> {
        match Option::<serde_json::Number>::deserialize(d)? {
            None => Ok(None),
            Some(n) => integral::<D, T>(n).map(Some),
        }
    }
}

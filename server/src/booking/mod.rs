//! Bookings of a rig: slots held by one user, maintenance blocks, the policy they follow,
//! each rig's lease epoch, and the iCalendar feed of a user's slots.
//!
//! [`db`] keeps them in SQLite, where two live bookings of a rig can never overlap (a trigger
//! refuses it inside the inserting transaction); [`policy`] is the configurable rule set;
//! [`ics`] renders RFC 5545. Who holds a rig *now*, and what that means for experiments, is the
//! lease in `jobs/lease.rs`: this room only stores and checks.

pub mod db;
pub mod error;
pub mod ics;
pub mod policy;

pub use db::Bookings;
pub use error::BookingError;
pub use policy::Policy;

/// What a booking is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// A user's slot: during it only the holder (and instructors) drive the rig.
    Slot,
    /// An instructor's block: nobody but instructors and admins drives the rig.
    Maintenance,
}

impl Kind {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Slot => "slot",
            Self::Maintenance => "maintenance",
        }
    }
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "slot" => Some(Self::Slot),
            "maintenance" => Some(Self::Maintenance),
            _ => None,
        }
    }
}

/// A stored booking.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Booking {
    pub id: i64,
    pub rig: String,
    pub holder: String,
    pub kind: Kind,
    /// Unix milliseconds, UTC.
    pub start_ms: i64,
    pub end_ms: i64,
    pub note: Option<String>,
    pub created_by: String,
    pub created_at: String,
    pub cancelled_at: Option<String>,
}

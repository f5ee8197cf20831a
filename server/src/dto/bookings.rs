//! `/api/v1/bookings` and the calendar key.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// `POST /api/v1/bookings`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BookingRequest {
    /// A rig id from `GET /api/v1/rigs`.
    pub rig: String,
    /// RFC 3339, any offset: `2026-12-14T09:00:00Z`.
    #[schema(format = DateTime)]
    pub start: String,
    #[schema(format = DateTime)]
    pub end: String,
    /// Instructors and admins book for another user (default: the caller).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub user: Option<String>,
    /// "slot" (default) or "maintenance" (instructors and admins: blocks the rig).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kind: Option<crate::booking::Kind>,
    /// Up to 200 characters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(max_length = 200)]
    pub note: Option<String>,
    /// The course this slot is for (its rigs and booking policy apply). A student in one
    /// course may leave it out; one in several must name it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub course: Option<i64>,
}

/// `POST /api/v1/bookings/{id}/extend`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExtendRequest {
    /// The new end, RFC 3339; the time up to it must be free.
    #[schema(format = DateTime)]
    pub end: String,
}

/// A booking. Other users' bookings show only when the rig is taken.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BookingView {
    pub id: i64,
    pub rig: String,
    pub kind: crate::booking::Kind,
    pub start: String,
    pub end: String,
    /// "upcoming", "active", "ended" or "cancelled".
    pub status: String,
    /// The caller holds it.
    pub yours: bool,
    /// The holder (shown to the holder and to staff; a maintenance block's always).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub user: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub created_by: Option<String>,
    #[serde(rename = "self")]
    pub this: String,
}

/// `GET /api/v1/bookings`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BookingPage {
    pub items: Vec<BookingView>,
    pub from: String,
    pub to: String,
}

/// `POST /api/v1/auth/calendar-key`: the calendar feed's address, shown once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CalendarKeyDto {
    /// Subscribe to this in a calendar app; it shows the caller's bookings. Making a new
    /// one turns the old one off.
    pub url: String,
}

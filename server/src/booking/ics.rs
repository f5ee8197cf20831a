//! A user's bookings as an iCalendar feed (RFC 5545), for calendar apps: one `VEVENT` per
//! booking, cancelled ones with `STATUS:CANCELLED` so a subscribed calendar removes them.

use super::{Booking, Kind};

/// `20261214T090000Z`.
fn stamp(ms: i64) -> String {
    match jiff::Timestamp::from_millisecond(ms) {
        Ok(t) => t.strftime("%Y%m%dT%H%M%SZ").to_string(),
        Err(_) => "19700101T000000Z".into(),
    }
}

/// Escapes a TEXT value (RFC 5545 3.3.11).
fn text(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '\\' => o.push_str("\\\\"),
            ';' => o.push_str("\\;"),
            ',' => o.push_str("\\,"),
            '\n' => o.push_str("\\n"),
            '\r' => {}
            c if c.is_control() => {}
            c => o.push(c),
        }
    }
    o
}

/// Folds a content line at 75 octets (RFC 5545 3.1), on character boundaries.
fn fold(line: &str, out: &mut String) {
    let mut n = 0;
    for c in line.chars() {
        let w = c.len_utf8();
        if n + w > 75 {
            out.push_str("\r\n ");
            n = 1;
        }
        out.push(c);
        n += w;
    }
    out.push_str("\r\n");
}

/// The calendar of `bookings`; `host` names the gateway in the events' UIDs.
pub fn calendar(bookings: &[Booking], host: &str, now_ms: i64) -> String {
    let mut out = String::new();
    for l in [
        "BEGIN:VCALENDAR",
        "VERSION:2.0",
        "PRODID:-//rig-gateway//bookings//EN",
        "CALSCALE:GREGORIAN",
        "METHOD:PUBLISH",
    ] {
        fold(l, &mut out);
    }
    fold("X-WR-CALNAME:Rig bookings", &mut out);
    for b in bookings {
        let what = match b.kind {
            Kind::Slot => format!("Rig {} booked for {}", b.rig, b.holder),
            Kind::Maintenance => format!("Rig {} maintenance", b.rig),
        };
        fold("BEGIN:VEVENT", &mut out);
        fold(&format!("UID:booking-{}@{}", b.id, text(host)), &mut out);
        fold(&format!("DTSTAMP:{}", stamp(now_ms)), &mut out);
        fold(&format!("DTSTART:{}", stamp(b.start_ms)), &mut out);
        fold(&format!("DTEND:{}", stamp(b.end_ms)), &mut out);
        fold(&format!("SUMMARY:{}", text(&what)), &mut out);
        if let Some(n) = &b.note {
            fold(&format!("DESCRIPTION:{}", text(n)), &mut out);
        }
        fold(&format!("LOCATION:{}", text(&format!("rig {}", b.rig))), &mut out);
        let status = if b.cancelled_at.is_some() { "CANCELLED" } else { "CONFIRMED" };
        fold(&format!("STATUS:{status}"), &mut out);
        fold("END:VEVENT", &mut out);
    }
    fold("END:VCALENDAR", &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_are_escaped_folded_and_cancellations_say_so() {
        let b = Booking {
            id: 7,
            rig: "sim".into(),
            holder: "ada".into(),
            kind: Kind::Slot,
            start_ms: 1_797_238_800_000,
            end_ms: 1_797_242_400_000,
            note: Some(format!("lab 3; bring notes, {}", "x".repeat(80))),
            created_by: "ada".into(),
            created_at: String::new(),
            cancelled_at: None,
        };
        let mut c = b.clone();
        c.id = 8;
        c.cancelled_at = Some("2026-12-14T00:00:00.000Z".into());
        let ics = calendar(&[b, c], "lab.example", 1_797_238_800_000);
        assert!(ics.starts_with("BEGIN:VCALENDAR\r\nVERSION:2.0\r\n"), "{ics}");
        assert!(ics.contains("DTSTART:20261214T090000Z\r\n") && ics.contains("DTEND:20261214T100000Z\r\n"), "{ics}");
        assert!(ics.contains("UID:booking-7@lab.example\r\n"));
        assert!(ics.contains("DESCRIPTION:lab 3\\; bring notes\\, xxx"));
        assert!(ics.contains("STATUS:CONFIRMED") && ics.contains("STATUS:CANCELLED"));
        assert!(ics.split("\r\n").all(|l| l.len() <= 75), "every line folded");
        assert!(ics.ends_with("END:VCALENDAR\r\n"));
    }
}

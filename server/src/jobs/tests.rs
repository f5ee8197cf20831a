//! The lease on the bookings' clock, stepped by hand ([`crate::time::Clock::advance`]): a
//! slot a minute ahead begins, warns its holder at each threshold and ends, stopping the run
//! on the arm, without the test waiting for any of it. The binary's tests (`lease.rs`) see
//! the same on the system clock with slots long enough for a busy machine.

use std::time::Duration;

use axum::http::{Method, StatusCode};
use serde_json::{json, Value};

use crate::testing::{call, gateway_with, get, post, until};
use crate::time::rfc3339;

#[tokio::test(flavor = "multi_thread")]
async fn a_slot_begins_warns_and_ends_on_the_bookings_clock() {
    let gw = gateway_with("lease-clock", |c| c.bookings.warn_before_s = vec![5, 2]).await;
    let (state, ana, admin) = (gw.state.clone(), gw.student.clone(), gw.admin.clone());
    let mut events = state.live.events.subscribe();
    let leases = state.jobs.leases().clone();
    let clock = leases.clock.clone();
    let lease = |token: String| {
        let state = state.clone();
        async move {
            let (s, _, rigs) = call(&state, get("/api/v1/rigs", Some(&token))).await;
            assert_eq!(s, StatusCode::OK, "{rigs}");
            rigs[0]["lease"].clone()
        }
    };
    // Polls the rig's lease until its state is `want`.
    let lease_becomes = |want: &'static str, what: &'static str| {
        let lease = &lease;
        let ana = ana.clone();
        async move {
            until(what, 10, || {
                let l = lease(ana.clone());
                async move {
                    let l = l.await;
                    (l["state"] == want).then_some(l)
                }
            })
            .await
        }
    };
    let walk_up = lease(ana.clone()).await;
    assert_eq!(walk_up["state"], "walk-up", "{walk_up}");

    // A slot for ana from a minute ahead, for a minute.
    let start = clock.now_ms() + 60_000;
    let end = start + 60_000;
    let body = json!({"rig": "sim", "user": "ana", "start": rfc3339(start), "end": rfc3339(end)});
    let (s, _, b) = call(&state, post("/api/v1/bookings", &admin, body)).await;
    assert_eq!(s, StatusCode::CREATED, "{b}");
    assert_eq!(lease(ana.clone()).await["state"], "walk-up", "not yet");

    // The clock reaches its start: the lease is ana's, at a new epoch.
    clock.advance(60_000);
    leases.poke();
    let held = lease_becomes("booked", "the slot to begin").await;
    assert_eq!((held["yours"].as_bool(), &held["booking"]), (Some(true), &b["id"]), "{held}");
    let epoch = held["epoch"].as_u64().unwrap();
    assert!(epoch > walk_up["epoch"].as_u64().unwrap());
    // She runs on the arm in her slot, for longer than it has left.
    let mut req = post("/api/v1/experiments", &ana, json!({"rig": "sim", "pacing": "realtime", "duration_s": 300}));
    req.headers_mut().insert("lease-epoch", epoch.into());
    let (s, _, v) = call(&state, req).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    let id = v["id"].as_i64().unwrap();
    let record = |id: i64| {
        let (state, ana) = (state.clone(), ana.clone());
        async move { call(&state, get(&format!("/api/v1/experiments/{id}"), Some(&ana))).await.2 }
    };
    until("her run to start", 20, || {
        let r = record(id);
        async move { (r.await["status"] == "running").then_some(()) }
    })
    .await;

    // Each threshold before the end is announced once, to her, as the clock crosses it.
    let mut warned = Vec::new();
    for (to, threshold) in [(end - 5_000, 5), (end - 2_000, 2)] {
        // None before its time: no warning is waiting when the clock is moved to it.
        while let Ok(e) = events.try_recv() {
            assert!(!e.json.as_str().contains("booking-ending"), "early: {}", e.json.as_str());
        }
        clock.advance(to - clock.now_ms());
        leases.poke();
        let e: Value = tokio::time::timeout(Duration::from_secs(10), async {
            loop {
                let e = events.recv().await.expect("events");
                let v: Value = serde_json::from_str(e.json.as_str()).expect("json");
                if v["event"] == "booking-ending" {
                    let to = e.audience.as_ref().map(|a| (a.owner.as_str(), a.shared.is_empty()));
                    assert_eq!(to, Some(("ana", true)), "to ana only: {v}");
                    return v;
                }
            }
        })
        .await
        .expect("a warning");
        assert_eq!(e["detail"]["booking"], b["id"], "{e}");
        assert_eq!(e["detail"]["seconds_left"].as_f64(), Some(threshold as f64), "{e}");
        warned.push(e["detail"]["warning_s"].as_u64().unwrap());
        assert_eq!(warned.last(), Some(&threshold), "{e}");
    }
    assert_eq!(warned, [5, 2]);

    // The end: the run stops safely, recorded as such; the rig is walk-up again, at a new
    // epoch, and the old epoch is refused.
    clock.advance(end - clock.now_ms());
    leases.poke();
    let done = until("the run to stop", 20, || {
        let r = record(id);
        async move {
            let r = r.await;
            (r["status"] == "aborted").then_some(r)
        }
    })
    .await;
    assert_eq!(done["error"], crate::jobs::scheduler::BOOKING_ENDED, "{done}");
    let after = lease_becomes("walk-up", "walk-up again").await;
    assert!(after["epoch"].as_u64().unwrap() > epoch, "{after}");
    let mut stale = post("/api/v1/rigs/sim/payload", &ana, json!({"mass_kg": 0.1}));
    *stale.method_mut() = Method::PUT;
    stale.headers_mut().insert("lease-epoch", epoch.into());
    let (s, _, v) = call(&state, stale).await;
    assert_eq!(s, StatusCode::CONFLICT, "the old epoch is refused: {v}");
}

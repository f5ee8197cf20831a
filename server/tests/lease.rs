//! Bookings and the rig lease against the real binary, with the 500 Hz loop running: the
//! database keeps 100 racing bookings from overlapping, the policy names its rule, a slot's
//! holder drives the rig while others are refused, the slot's end stops a running
//! experiment safely (recorded `booking ended`), a stale lease epoch is refused, walk-up
//! runs wait for booked slots, and the live streams keep a student's run private.

use std::time::Duration;

use crate::common::*;
use futures::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::Message;

fn at(offset_ms: i64) -> String {
    (jiff::Timestamp::now() + jiff::SignedDuration::from_millis(offset_ms)).to_string()
}

fn ms(rfc: &str) -> i64 {
    rfc.parse::<jiff::Timestamp>().unwrap().as_millisecond()
}

async fn send(c: &reqwest::Client, method: &str, url: &str, body: Option<Value>, epoch: Option<u64>) -> (u16, Value) {
    let mut r = match method {
        "POST" => c.post(url),
        "PUT" => c.put(url),
        "DELETE" => c.delete(url),
        _ => c.get(url),
    };
    if let Some(b) = body {
        r = r.json(&b);
    }
    if let Some(e) = epoch {
        r = r.header("lease-epoch", e.to_string());
    }
    let r = r.send().await.unwrap();
    let s = r.status().as_u16();
    (s, r.json().await.unwrap_or(Value::Null))
}

async fn rig(c: &reqwest::Client, base: &str) -> Value {
    let (_, v) = get(c, &format!("{base}/api/v1/rigs")).await;
    v[0].clone()
}

/// Collects a WebSocket's JSON messages until `stop` fires.
fn watch(
    req: tokio_tungstenite::tungstenite::handshake::client::Request,
) -> (tokio::task::JoinHandle<Vec<Value>>, tokio::sync::oneshot::Sender<()>) {
    let (tx, mut rx) = tokio::sync::oneshot::channel::<()>();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let h = tokio::spawn(async move {
        let (mut ws, _) = tokio_tungstenite::connect_async(req).await.unwrap();
        let sub = json!({"op": "subscribe", "rig": "sim", "rate_hz": 500, "events": true});
        ws.send(Message::Text(sub.to_string().into())).await.unwrap();
        let mut out = Vec::new();
        loop {
            tokio::select! {
                _ = &mut rx => break,
                m = ws.next() => match m {
                    Some(Ok(Message::Text(t))) => {
                        let v: Value = serde_json::from_str(&t).unwrap();
                        if v["type"] == "subscribed" {
                            let _ = ready_tx.send(());
                        }
                        out.push(v);
                    }
                    Some(Ok(_)) => {}
                    _ => break,
                }
            }
        }
        out
    });
    ready_rx.recv_timeout(Duration::from_secs(20)).expect("subscribed");
    (h, tx)
}

fn events<'a>(msgs: &'a [Value], kind: &'a str) -> impl Iterator<Item = &'a Value> + 'a {
    msgs.iter().filter(move |m| m["type"] == "event" && m["event"] == kind)
}

fn samples_of(msgs: &[Value], id: i64) -> usize {
    msgs.iter()
        .filter(|m| m["type"] == "samples")
        .flat_map(|m| m["samples"].as_array().cloned().unwrap_or_default())
        .filter(|s| s["experiment"] == id)
        .count()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_hundred_racing_bookings_one_wins_and_the_policy_names_its_rule() {
    let dir = temp_dir("bookings");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off"]);
    let u = |p: &str| format!("{}{p}", gw.url);
    user_add(&dir, "ada", "student");
    user_add(&dir, "bob", "student");
    user_add(&dir, "iris", "instructor");
    let (ada, bob, iris) = (
        client_with(&token_for(&dir, "ada")),
        client_with(&token_for(&dir, "bob")),
        client_with(&token_for(&dir, "iris")),
    );

    // 100 requests at once, 50 from each student, every one overlapping every other.
    let t0 = 3_600_000;
    let mut tasks = Vec::new();
    for i in 0..100i64 {
        let c = if i % 2 == 0 { ada.clone() } else { bob.clone() };
        let url = u("/api/v1/bookings");
        let body = json!({"rig": "sim", "start": at(t0 + i * 1000), "end": at(t0 + 1_800_000 + i * 1000)});
        tasks.push(tokio::spawn(async move { send(&c, "POST", &url, Some(body), None).await }));
    }
    let mut codes = std::collections::BTreeMap::new();
    let mut winner = Value::Null;
    for t in tasks {
        let (s, v) = t.await.unwrap();
        *codes.entry(s).or_insert(0) += 1;
        if s == 201 {
            winner = v;
        } else {
            assert!(v["detail"].as_str().unwrap().contains("already booked"), "{v}");
        }
    }
    assert_eq!(codes.get(&201), Some(&1), "exactly one wins: {codes:?}");
    assert_eq!(codes.get(&409), Some(&99), "the rest are told it is taken: {codes:?}");
    let (_, page) = get(&iris, &u("/api/v1/bookings?rig=sim")).await;
    assert_eq!(page["items"].as_array().unwrap().len(), 1, "{page}");
    let holder = winner["user"].as_str().unwrap().to_string();
    let (loser, winner_client) = if holder == "ada" { (&bob, &ada) } else { (&ada, &bob) };
    // The other student sees the slot is taken, not by whom.
    let (_, page) = get(loser, &u("/api/v1/bookings")).await;
    let seen = &page["items"][0];
    assert_eq!((seen["yours"].as_bool(), seen["user"].is_null()), (Some(false), true), "{seen}");

    // The policy: each rule is a 422 naming the field.
    for (body, field, words) in [
        (json!({"rig": "sim", "start": at(t0 * 5), "end": at(t0 * 5 + 30_000)}), "end", "1 min to 2 h"),
        (json!({"rig": "sim", "start": at(t0 * 5), "end": at(t0 * 5 + 3 * 3_600_000)}), "end", "1 min to 2 h"),
        (json!({"rig": "sim", "start": at(15 * 86_400_000), "end": at(15 * 86_400_000 + 600_000)}), "start", "14 days"),
        (json!({"rig": "sim", "start": at(-600_000), "end": at(600_000)}), "start", "past"),
        (json!({"rig": "sim", "start": at(t0 * 5 + 60_000), "end": at(t0 * 5)}), "end", "after start"),
        (json!({"rig": "nope", "start": at(t0 * 5), "end": at(t0 * 5 + 600_000)}), "rig", "must be one of"),
        (json!({"rig": "sim", "start": "tomorrow", "end": at(t0 * 5)}), "start", "RFC 3339"),
    ] {
        let (s, v) = send(&ada, "POST", &u("/api/v1/bookings"), Some(body.clone()), None).await;
        assert_eq!((s, v["field"].as_str()), (422, Some(field)), "{body}: {v}");
        assert!(v["detail"].as_str().unwrap().contains(words), "{v}");
    }
    // Students book for themselves; only staff block a rig.
    let later = |h: i64| json!({"rig": "sim", "start": at(t0 * h), "end": at(t0 * h + 600_000)});
    let mut b = later(10);
    b["user"] = "bob".into();
    assert_eq!(send(&ada, "POST", &u("/api/v1/bookings"), Some(b.clone()), None).await.0, 403);
    let (s, v) = send(&iris, "POST", &u("/api/v1/bookings"), Some(b), None).await;
    assert_eq!((s, v["user"].as_str()), (201, Some("bob")), "an instructor books for a student: {v}");
    let mut m = later(20);
    m["kind"] = "maintenance".into();
    assert_eq!(send(&ada, "POST", &u("/api/v1/bookings"), Some(m.clone()), None).await.0, 403);
    let (s, block) = send(&iris, "POST", &u("/api/v1/bookings"), Some(m), None).await;
    assert_eq!((s, block["kind"].as_str()), (201, Some("maintenance")), "{block}");
    // At most 10 upcoming slots per student.
    let mut n = 0;
    loop {
        let (s, v) = send(&ada, "POST", &u("/api/v1/bookings"), Some(later(30 + n)), None).await;
        if s != 201 {
            assert_eq!((s, v["field"].as_str()), (422, Some("start")), "{v}");
            assert!(v["detail"].as_str().unwrap().contains("at most 10 upcoming"), "{v}");
            break;
        }
        n += 1;
        assert!(n <= 10, "the 11th upcoming slot must be refused");
    }
    let (_, mine) = get(&ada, &u(&format!("/api/v1/bookings?mine=true&to={}", at(200 * t0)))).await;
    assert_eq!(mine["items"].as_array().unwrap().len(), 10, "{mine}");

    // Extend: when the time after is free; not into the next booking; not by another student.
    let id = winner["id"].as_i64().unwrap();
    let end = ms(winner["end"].as_str().unwrap());
    let ext = |e: i64| json!({"end": jiff::Timestamp::from_millisecond(e).unwrap().to_string()});
    let (s, v) =
        send(winner_client, "POST", &u(&format!("/api/v1/bookings/{id}/extend")), Some(ext(end + 600_000)), None).await;
    assert_eq!((s, ms(v["end"].as_str().unwrap_or("1970-01-01T00:00:00Z"))), (200, end + 600_000), "{v}");
    assert_eq!(
        send(loser, "POST", &u(&format!("/api/v1/bookings/{id}/extend")), Some(ext(end + 700_000)), None).await.0,
        403
    );
    let (s, _) = send(
        &iris,
        "POST",
        &u("/api/v1/bookings"),
        Some(json!({"rig": "sim",
        "start": jiff::Timestamp::from_millisecond(end + 900_000).unwrap().to_string(),
        "end": jiff::Timestamp::from_millisecond(end + 1_800_000).unwrap().to_string(), "user": "iris"})),
        None,
    )
    .await;
    assert_eq!(s, 201);
    let (s, v) =
        send(winner_client, "POST", &u(&format!("/api/v1/bookings/{id}/extend")), Some(ext(end + 1_000_000)), None)
            .await;
    assert_eq!(s, 409, "the next slot is booked: {v}");

    // The calendar feed: with the credential, or by its key from a calendar app.
    let ics = winner_client.get(u("/api/v1/calendar.ics")).send().await.unwrap();
    assert!(ics.headers()["content-type"].to_str().unwrap().starts_with("text/calendar"));
    let ics = ics.text().await.unwrap();
    assert!(ics.starts_with("BEGIN:VCALENDAR\r\n") && ics.contains(&format!("UID:booking-{id}@")), "{ics}");
    let (s, k) = send(winner_client, "POST", &u("/api/v1/auth/calendar-key"), None, None).await;
    assert_eq!(s, 201);
    let feed = anonymous().get(k["url"].as_str().unwrap()).send().await.unwrap();
    assert_eq!(feed.status(), 200);
    assert!(feed.text().await.unwrap().contains(&format!("UID:booking-{id}@")));
    let wrong = anonymous().get(u("/api/v1/calendar.ics?key=0123")).send().await.unwrap();
    assert_eq!(wrong.status(), 401);
    assert_eq!(anonymous().get(u("/api/v1/calendar.ics")).send().await.unwrap().status(), 401);

    // Cancel: not someone else's; then the time is free again, and the feed says so.
    assert_eq!(send(loser, "DELETE", &u(&format!("/api/v1/bookings/{id}")), None, None).await.0, 403);
    assert_eq!(send(winner_client, "DELETE", &u(&format!("/api/v1/bookings/{id}")), None, None).await.0, 204);
    let ics = winner_client.get(u("/api/v1/calendar.ics")).send().await.unwrap().text().await.unwrap();
    assert!(ics.contains("STATUS:CANCELLED"), "{ics}");
    // (Booked by the instructor: ada may hold her 10 upcoming slots already.)
    let loser_name = if holder == "ada" { "bob" } else { "ada" };
    let (s, v) = send(
        &iris,
        "POST",
        &u("/api/v1/bookings"),
        Some(json!({"rig": "sim", "start": at(t0), "end": at(t0 + 600_000), "user": loser_name})),
        None,
    )
    .await;
    assert_eq!(s, 201, "a cancelled slot is free: {v}");
    // Every change is in the audit log.
    let (_, log) = get(&gw.client(), &u("/api/v1/audit?limit=500")).await;
    let actions: Vec<&str> = log.as_array().unwrap().iter().map(|e| e["action"].as_str().unwrap()).collect();
    for a in ["booking.create", "booking.extend", "booking.cancel", "calendar.key"] {
        assert!(actions.contains(&a), "{a} in {actions:?}");
    }
    assert!(gw.stop().success());
}

#[tokio::test(flavor = "multi_thread")]
async fn the_slot_holder_drives_the_rig_and_the_slot_end_stops_the_run() {
    let dir = temp_dir("lease");
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("gw.toml");
    std::fs::write(&cfg, "[bookings]\nwarn_before_s = [5, 2]\n").unwrap();
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off", "--config", cfg.to_str().unwrap()]);
    let u = |p: &str| format!("{}{p}", gw.url);
    user_add(&dir, "ada", "student");
    user_add(&dir, "bob", "student");
    user_add(&dir, "iris", "instructor");
    let (ada_t, bob_t) = (token_for(&dir, "ada"), token_for(&dir, "bob"));
    let (ada, bob, iris) = (client_with(&ada_t), client_with(&bob_t), client_with(&token_for(&dir, "iris")));
    let walk_up = rig(&ada, &gw.url).await["lease"].clone();
    assert_eq!((walk_up["state"].as_str(), walk_up["yours"].as_bool()), (Some("walk-up"), Some(true)));

    let (ada_ws, ada_stop) = watch(gw.ws_request_with(&ada_t));
    let (bob_ws, bob_stop) = watch(gw.ws_request_with(&bob_t));
    // An instructor books ada a 20 s slot from now (shorter than students may book; long
    // enough that no poll below can outlast it on a busy machine). The exact thresholds and
    // the end on a stepped clock are `jobs::tests` (a unit test); this is the binary on the
    // system clock.
    let (s, slot) = send(
        &iris,
        "POST",
        &u("/api/v1/bookings"),
        Some(json!({"rig": "sim", "start": at(0), "end": at(20_000), "user": "ada"})),
        None,
    )
    .await;
    assert_eq!(s, 201, "{slot}");
    let booking = slot["id"].as_i64().unwrap();
    let lease = poll("the slot to begin", 10, || async {
        let l = rig(&ada, &gw.url).await["lease"].clone();
        (l["state"] == "booked").then_some(l)
    })
    .await;
    assert_eq!((lease["yours"].as_bool(), lease["booking"].as_i64()), (Some(true), Some(booking)), "{lease}");
    let epoch = lease["epoch"].as_u64().unwrap();
    assert!(epoch > walk_up["epoch"].as_u64().unwrap(), "the epoch moves when the lease changes hands");
    let theirs = rig(&bob, &gw.url).await["lease"].clone();
    assert_eq!((theirs["yours"].as_bool(), theirs["holder"].is_null()), (Some(false), true), "{theirs}");

    // Others are refused with the reason; batch runs stay open to them.
    let rt = json!({"rig": "sim", "pacing": "realtime", "duration_s": 30});
    let (s, v) = send(&bob, "POST", &u("/api/v1/experiments"), Some(rt.clone()), None).await;
    assert_eq!(s, 403, "{v}");
    let why = v["detail"].as_str().unwrap();
    assert!(why.contains("booked by another user") && why.contains(&format!("booking {booking}")), "{why}");
    assert_eq!(send(&bob, "PUT", &u("/api/v1/rigs/sim/payload"), Some(json!({"mass_kg": 0.1})), None).await.0, 403);
    assert_eq!(send(&bob, "POST", &u("/api/v1/rigs/sim/clear-fault"), None, None).await.0, 403);
    let (s, v) =
        send(&bob, "POST", &u("/api/v1/experiments"), Some(json!({"rig": "sim", "duration_s": 1})), None).await;
    assert_eq!(s, 202, "batch runs need no booking: {v}");
    // A stale epoch is refused; the current one is taken.
    let (s, v) = send(&ada, "POST", &u("/api/v1/experiments"), Some(rt.clone()), Some(epoch - 1)).await;
    assert_eq!(s, 409, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("stale"), "{v}");
    let (s, v) = send(&ada, "POST", &u("/api/v1/experiments"), Some(rt.clone()), Some(epoch)).await;
    assert_eq!((s, v["lease_epoch"].as_u64()), (202, Some(epoch)), "{v}");
    let id = v["id"].as_i64().unwrap();
    poll("ada's run to start", 10, || async {
        let (_, e) = get(&ada, &u(&format!("/api/v1/experiments/{id}"))).await;
        (e["status"] == "running").then_some(())
    })
    .await;

    // The slot ends: the run stops safely and says why.
    let done = wait_done(&ada, &gw.url, id).await;
    assert_eq!((done["status"].as_str(), done["error"].as_str()), (Some("aborted"), Some("booking ended")), "{done}");
    // Stopped part-way, at the slot's end: no more samples than the 20 s slot holds (the
    // 30 s run would have 15 000), and finished within 5 s of the end (the lease loop wakes
    // at the boundary; the rest is a busy machine's slack).
    let n = done["sample_count"].as_u64().unwrap();
    assert!(n > 0 && n <= 10_000, "stopped part-way: {n} samples");
    let ended = ms(slot["end"].as_str().unwrap());
    let fin = ms(done["finished_at"].as_str().unwrap());
    assert!(fin >= ended && fin - ended < 5_000, "stopped {} ms after the slot's end", fin - ended);
    let after = poll("the lease to be walk-up again", 10, || async {
        let r = rig(&ada, &gw.url).await;
        (r["lease"]["state"] == "walk-up" && r["state"] == "idle").then_some(r)
    })
    .await;
    assert!(after["lease"]["epoch"].as_u64().unwrap() > epoch);
    // The old epoch is stale now.
    let (s, v) = send(&ada, "PUT", &u("/api/v1/rigs/sim/payload"), Some(json!({"mass_kg": 0.0})), Some(epoch)).await;
    assert_eq!(s, 409, "{v}");

    ada_stop.send(()).unwrap();
    bob_stop.send(()).unwrap();
    let (ada_msgs, bob_msgs) = (ada_ws.await.unwrap(), bob_ws.await.unwrap());
    // Warnings before the end, to the holder only: each threshold once, largest first. A
    // gateway woken late past both announces only the nearest (the rule `jobs::lease::step`
    // has), so on the system clock [2] is right too; the last is always the 2 s one. The
    // exact [5, 2] on a clock stepped by hand: `jobs::tests`.
    let warned: Vec<u64> =
        events(&ada_msgs, "booking-ending").map(|e| e["detail"]["warning_s"].as_u64().unwrap()).collect();
    assert!(warned == [5, 2] || warned == [2], "{:?}", events(&ada_msgs, "booking-ending").collect::<Vec<_>>());
    assert_eq!(events(&bob_msgs, "booking-ending").count(), 0);
    assert!(events(&ada_msgs, "lease").count() >= 2, "the slot's start and end");
    // The run's samples and events went to ada, not to bob (who was told they are private).
    assert!(samples_of(&ada_msgs, id) > 500, "ada watched her run");
    assert_eq!(samples_of(&bob_msgs, id), 0, "bob saw none of it");
    assert!(bob_msgs.iter().any(|m| m["type"] == "hidden"), "bob is told why the stream paused");
    assert!(bob_msgs.iter().all(|m| m["experiment"] != id), "no event of ada's run reached bob");
    assert!(events(&ada_msgs, "finished").any(|e| e["experiment"] == id));
    assert!(gw.stop().success());
}

#[tokio::test(flavor = "multi_thread")]
async fn walk_up_runs_queue_around_booked_slots_and_quotas_say_when_to_retry() {
    let dir = temp_dir("walkup");
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("gw.toml");
    std::fs::write(&cfg, "[quotas]\nmax_live_jobs = 2\njobs_per_hour = 4\n").unwrap();
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off", "--config", cfg.to_str().unwrap()]);
    let u = |p: &str| format!("{}{p}", gw.url);
    user_add(&dir, "ada", "student");
    user_add(&dir, "bob", "student");
    user_add(&dir, "iris", "instructor");
    let (ada, bob, iris) = (
        client_with(&token_for(&dir, "ada")),
        client_with(&token_for(&dir, "bob")),
        client_with(&token_for(&dir, "iris")),
    );
    // ada's slot starts in 10 s and lasts 2 s; bob's 12 s walk-up run does not fit before it
    // (nor would it if this machine took seconds to get there: it would then be inside it).
    let (s, slot) = send(
        &iris,
        "POST",
        &u("/api/v1/bookings"),
        Some(json!({"rig": "sim", "start": at(10_000), "end": at(12_000), "user": "ada"})),
        None,
    )
    .await;
    assert_eq!(s, 201);
    // The lease loop knows of the slot (it is the rig's next booking) before bob asks.
    poll("the slot to be the next booking", 10, || async {
        let l = rig(&bob, &gw.url).await["lease"].clone();
        (l["next_booking_at"].as_str().map(ms) == Some(ms(slot["start"].as_str().unwrap()))).then_some(())
    })
    .await;
    let before = jiff::Timestamp::now().as_millisecond();
    let (s, v) = send(
        &bob,
        "POST",
        &u("/api/v1/experiments"),
        Some(json!({"rig": "sim", "pacing": "realtime", "duration_s": 12})),
        None,
    )
    .await;
    let after = jiff::Timestamp::now().as_millisecond();
    assert_eq!(s, 202, "{v}");
    let id = v["id"].as_i64().unwrap();
    // The ETA counts the slot in the way: the wait until its end, plus the run, as of the
    // moment the gateway answered (somewhere between `before` and `after`).
    let eta = v["eta_s"].as_f64().unwrap();
    let end = ms(slot["end"].as_str().unwrap());
    let (lo, hi) = ((end - after) as f64 / 1000.0 + 12.0, (end - before) as f64 / 1000.0 + 12.0);
    assert!(eta >= lo - 0.01 && eta <= hi + 0.01, "ETA {eta} s, not in [{lo}, {hi}]");
    let (_, e) = get(&bob, &u(&format!("/api/v1/experiments/{id}"))).await;
    assert_eq!((e["status"].as_str(), e["queue_position"].as_u64()), (Some("queued"), Some(0)), "{e}");
    let r = rig(&bob, &gw.url).await;
    assert_eq!(
        (r["queue"][0]["yours"].as_bool(), r["queue"][0]["lease"].as_str()),
        (Some(true), Some("walk-up")),
        "{r}"
    );
    assert!(r["queue"][0]["eta_s"].as_f64().unwrap() > 0.0);
    assert_eq!(r["queue"][0]["experiment"].as_i64(), Some(id));
    assert!(rig(&ada, &gw.url).await["queue"][0]["experiment"].is_null(), "others see the queue, not whose");
    // It runs after the slot, and completes.
    let done = wait_done(&bob, &gw.url, id).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    assert!(ms(done["started_at"].as_str().unwrap()) >= ms(slot["end"].as_str().unwrap()), "after the slot: {done}");

    // Quotas: bob has used 1 of 4 submissions this hour; 2 at once at most.
    let long = json!({"rig": "sim", "pacing": "realtime", "duration_s": 20});
    assert_eq!(send(&bob, "POST", &u("/api/v1/experiments"), Some(long.clone()), None).await.0, 202);
    assert_eq!(send(&bob, "POST", &u("/api/v1/experiments"), Some(long.clone()), None).await.0, 202);
    let r = bob.post(u("/api/v1/experiments")).json(&long).send().await.unwrap();
    assert_eq!(r.status(), 429);
    assert!(r.headers()["retry-after"].to_str().unwrap().parse::<u64>().unwrap() > 0);
    let v: Value = r.json().await.unwrap();
    assert!(v["detail"].as_str().unwrap().contains("max_live_jobs"), "{v}");
    // Cancel both: the hourly quota still counts them.
    let (_, page) = get(&bob, &u("/api/v1/experiments?status=queued")).await;
    let (_, running) = get(&bob, &u("/api/v1/experiments?status=running")).await;
    for e in page["items"].as_array().unwrap().iter().chain(running["items"].as_array().unwrap()) {
        let id = e["id"].as_i64().unwrap();
        send(&bob, "POST", &u(&format!("/api/v1/experiments/{id}/cancel")), None, None).await;
    }
    let batch = json!({"rig": "sim", "duration_s": 0.5});
    assert_eq!(send(&bob, "POST", &u("/api/v1/experiments"), Some(batch.clone()), None).await.0, 202);
    let r = bob.post(u("/api/v1/experiments")).json(&batch).send().await.unwrap();
    assert_eq!(r.status(), 429);
    let retry: u64 = r.headers()["retry-after"].to_str().unwrap().parse().unwrap();
    assert!((3000..=3600).contains(&retry), "retry when the oldest submission leaves the hour: {retry}");
    let v: Value = r.json().await.unwrap();
    assert!(v["detail"].as_str().unwrap().contains("jobs_per_hour"), "{v}");
    // Not ada's quota, and not the instructor's.
    assert_eq!(send(&ada, "POST", &u("/api/v1/experiments"), Some(batch.clone()), None).await.0, 202);
    for _ in 0..5 {
        assert_eq!(send(&iris, "POST", &u("/api/v1/experiments"), Some(batch.clone()), None).await.0, 202);
    }
    assert!(gw.stop().success());
}

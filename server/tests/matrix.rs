//! The authorisation matrix: every route of the OpenAPI document, called by each kind of
//! caller, against the real binary. A route added without a row here fails the test.
//!
//! Callers: anonymous, a bad token, an expired token, a revoked token, a disabled user's
//! token, a student (who owns the experiments and bookings used), another student, an
//! instructor, an admin. Each cell is the status that caller must get.

use std::collections::BTreeSet;
use std::time::Duration;

use crate::common::*;
use serde_json::{json, Value};

const WHO: [&str; 9] = [
    "anonymous",
    "bad token",
    "expired token",
    "revoked token",
    "disabled user",
    "student (owner)",
    "other student",
    "instructor",
    "admin",
];
/// The first known caller in `WHO`.
const KNOWN: usize = 5;

/// The five that have no good credential get 401; the rest as given.
fn known(student: u16, other: u16, instructor: u16, admin: u16) -> [u16; 9] {
    [401, 401, 401, 401, 401, student, other, instructor, admin]
}

fn all(s: u16) -> [u16; 9] {
    [s; 9]
}

/// Waits before a cell (the rig must be in a state for the request to mean something).
#[derive(Clone, Copy, PartialEq)]
enum Before {
    Nothing,
    Faulted,
    Idle,
}

struct Row {
    op: &'static str,
    url: Box<dyn Fn(usize) -> String>,
    body: Option<Box<dyn Fn(usize) -> Value>>,
    expect: [u16; 9],
    before: Before,
}

fn row(op: &'static str, url: impl Fn(usize) -> String + 'static, expect: [u16; 9]) -> Row {
    Row { op, url: Box::new(url), body: None, expect, before: Before::Nothing }
}

fn with_body(mut r: Row, body: impl Fn(usize) -> Value + 'static) -> Row {
    r.body = Some(Box::new(body));
    r
}

async fn expire(dir: &std::path::Path, token: &str) {
    use sqlx::Connection;
    let mut c =
        sqlx::SqliteConnection::connect(&format!("sqlite://{}", dir.join("gateway.sqlite").display())).await.unwrap();
    sqlx::query("UPDATE tokens SET expires_at = '2000-01-01T00:00:00.000Z' WHERE prefix = ?")
        .bind(&token[4..12])
        .execute(&mut c)
        .await
        .unwrap();
    c.close().await.unwrap();
}

fn at_ms(ms: i64) -> String {
    jiff::Timestamp::from_millisecond(ms).unwrap().to_string()
}

#[tokio::test(flavor = "multi_thread")]
async fn every_route_for_every_kind_of_caller() {
    let dir = temp_dir("matrix");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off"]);
    let base = gw.url.clone();
    let u = |p: &str| format!("{base}{p}");
    let ada_pw = user_add(&dir, "ada", "student");
    user_add(&dir, "bob", "student");
    user_add(&dir, "iris", "instructor");
    user_add(&dir, "dave", "student");
    // The users routes' targets: zed is changed and reset, doomed removed.
    user_add(&dir, "zed", "student");
    user_add(&dir, "doomed", "student");
    let expired = token_for(&dir, "ada");
    expire(&dir, &expired).await;
    let revoked = token_for(&dir, "ada");
    cli(&["token", "revoke", &revoked[4..12]], &dir);
    let disabled = token_for(&dir, "dave");
    cli(&["user", "disable", "dave"], &dir);
    let clients = [
        anonymous(),
        client_with("rgw_00000000_0000000000000000000000000000000000000000000000000000000000000000"),
        client_with(&expired),
        client_with(&revoked),
        client_with(&disabled),
        client_with(&token_for(&dir, "ada")),
        client_with(&token_for(&dir, "bob")),
        client_with(&token_for(&dir, "iris")),
        gw.client(),
    ];
    let (ada, iris) = (&clients[5], &clients[7]);

    // What the cells act on: ada's experiments and bookings.
    let batch = json!({"rig": "sim", "duration_s": 0.5});
    let a = submit(ada, &base, &batch).await;
    wait_done(ada, &base, a).await;
    let mut doomed = Vec::new();
    for _ in 0..9 {
        let id = submit(ada, &base, &batch).await;
        wait_done(ada, &base, id).await;
        doomed.push(id);
    }
    // A noise record, and a model identified from it, for the workflow's rows.
    let noise = json!({"rig": "sim", "controller": "pd", "duration_s": 30,
        "trajectory": {"kind": "noise", "rms_rad": 0.02, "f_lo_hz": 0.3, "f_hi_hz": 25}});
    let nz = submit(ada, &base, &noise).await;
    wait_done(ada, &base, nz).await;
    let (st, model) = post(ada, &u("/api/v1/analysis/identify"), &json!({"experiment": nz})).await;
    assert_eq!(st, 201, "{model}");
    let model = model["id"].as_i64().unwrap();
    let day = 86_400_000i64;
    let now = jiff::Timestamp::now().as_millisecond();
    let (_, b) = post(
        ada,
        &u("/api/v1/bookings"),
        &json!({"rig": "sim", "start": at_ms(now + day), "end": at_ms(now + day + 600_000)}),
    )
    .await;
    let (b_id, b_end) = (b["id"].as_i64().unwrap(), now + day + 600_000);
    let mut doomed_bookings = Vec::new();
    // One per known caller (the others are refused before they reach it).
    for k in 0..4 {
        let s = now + 2 * day + k * 3_600_000;
        let (st, v) = post(
            iris,
            &u("/api/v1/bookings"),
            &json!({"rig": "sim", "start": at_ms(s), "end": at_ms(s + 600_000), "user": "ada"}),
        )
        .await;
        assert_eq!(st, 201, "{v}");
        doomed_bookings.push(v["id"].as_i64().unwrap());
    }

    // A course iris teaches and ada is in (bob is not), with an assignment; a registered LMS.
    let (st, course) = post(iris, &u("/api/v1/courses"), &json!({"title": "Matrix course"})).await;
    assert_eq!(st, 201, "{course}");
    let course = course["id"].as_i64().unwrap();
    let r = iris
        .put(u(&format!("/api/v1/courses/{course}/members/ada")))
        .json(&json!({"role": "student"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    let task = json!({"title": "Matrix task", "task": {"rig": "sim", "duration_s": 0.5},
        "criteria": [{"metric": "overshoot_pct", "max": 100, "points": 10}]});
    let (st, asg) = post(iris, &u(&format!("/api/v1/courses/{course}/assignments")), &task).await;
    assert_eq!(st, 201, "{asg}");
    let asg = asg["id"].as_i64().unwrap();
    let lms = |k: usize| {
        json!({"name": "LMS", "issuer": "https://lms.example.edu", "client_id": format!("c{k}"), "deployments": ["1"],
            "auth_login_url": "https://lms.example.edu/auth", "auth_token_url": "https://lms.example.edu/token",
            "jwks_url": "https://lms.example.edu/jwks"})
    };
    let (st, pl) = post(&clients[8], &u("/api/v1/lti/platforms"), &lms(99)).await;
    assert_eq!(st, 201, "{pl}");
    let platform = pl["id"].as_i64().unwrap();

    let rows = vec![
        row("GET /api/v1/courses", |_| "/api/v1/courses".into(), known(200, 200, 200, 200)),
        with_body(
            row("POST /api/v1/courses", |_| "/api/v1/courses".into(), known(403, 403, 201, 201)),
            |k| json!({"title": format!("Course {k}")}),
        ),
        row("GET /api/v1/courses/{id}", move |_| format!("/api/v1/courses/{course}"), known(200, 403, 200, 200)),
        row(
            "GET /api/v1/courses/{id}/members",
            move |_| format!("/api/v1/courses/{course}/members"),
            known(403, 403, 200, 200),
        ),
        with_body(
            row(
                "PUT /api/v1/courses/{id}/members/{name}",
                move |_| format!("/api/v1/courses/{course}/members/zed"),
                known(403, 403, 204, 204),
            ),
            |_| json!({"role": "student"}),
        ),
        row(
            "DELETE /api/v1/courses/{id}/members/{name}",
            move |_| format!("/api/v1/courses/{course}/members/zed"),
            known(403, 403, 204, 204),
        ),
        // Not from an LMS: past the checks, there is no roster to bring (409).
        row(
            "POST /api/v1/courses/{id}/roster/sync",
            move |_| format!("/api/v1/courses/{course}/roster/sync"),
            known(403, 403, 409, 409),
        ),
        with_body(
            row(
                "POST /api/v1/courses/{id}/assignments",
                move |_| format!("/api/v1/courses/{course}/assignments"),
                known(403, 403, 201, 201),
            ),
            move |_| task.clone(),
        ),
        row("GET /api/v1/assignments/{id}", move |_| format!("/api/v1/assignments/{asg}"), known(200, 403, 200, 200)),
        with_body(
            row(
                "POST /api/v1/assignments/{id}/runs",
                move |_| format!("/api/v1/assignments/{asg}/runs"),
                known(202, 403, 202, 202),
            ),
            |_| json!({}),
        ),
        row(
            "GET /api/v1/assignments/{id}/scores",
            move |_| format!("/api/v1/assignments/{asg}/scores"),
            known(403, 403, 200, 200),
        ),
        row("GET /api/v1/lti/tool", |_| "/api/v1/lti/tool".into(), known(200, 200, 200, 200)),
        row("GET /api/v1/lti/jwks", |_| "/api/v1/lti/jwks".into(), all(200)),
        // The LMS's entry points are anyone's; an unknown issuer, a form that is not one.
        row(
            "GET /api/v1/lti/login",
            |_| "/api/v1/lti/login?iss=https://nope.example&login_hint=x&target_link_uri=x".into(),
            all(403),
        ),
        row("POST /api/v1/lti/login", |_| "/api/v1/lti/login".into(), all(415)),
        row("POST /api/v1/lti/launch", |_| "/api/v1/lti/launch".into(), all(415)),
        row("GET /api/v1/lti/deep-links/{id}", |_| "/api/v1/lti/deep-links/unknown".into(), known(404, 404, 404, 404)),
        row("POST /api/v1/lti/deep-links/{id}", |_| "/api/v1/lti/deep-links/unknown".into(), known(415, 415, 415, 415)),
        row("GET /api/v1/lti/platforms", |_| "/api/v1/lti/platforms".into(), known(403, 403, 403, 200)),
        with_body(
            row("POST /api/v1/lti/platforms", |_| "/api/v1/lti/platforms".into(), known(403, 403, 403, 201)),
            lms,
        ),
        row(
            "DELETE /api/v1/lti/platforms/{id}",
            move |_| format!("/api/v1/lti/platforms/{platform}"),
            known(403, 403, 403, 204),
        ),
        row("GET /api/v1/auth/methods", |_| "/api/v1/auth/methods".into(), all(200)),
        // No [sso] here.
        row("GET /api/v1/auth/sso/login", |_| "/api/v1/auth/sso/login".into(), all(404)),
        row("GET /api/v1/auth/sso/callback", |_| "/api/v1/auth/sso/callback".into(), all(404)),
        row("GET /api/v1/openapi.json", |_| "/api/v1/openapi.json".into(), all(200)),
        row("GET /api/v1/health", |_| "/api/v1/health".into(), all(200)),
        with_body(
            row("POST /api/v1/auth/login", |_| "/api/v1/auth/login".into(), all(200)),
            move |_| json!({"username": "ada", "password": ada_pw}),
        ),
        row("GET /api/v1/auth/once", |_| "/api/v1/auth/once?code=0123".into(), all(401)),
        row("GET /api/v1/auth/me", |_| "/api/v1/auth/me".into(), known(200, 200, 200, 200)),
        row("GET /api/v1/audit", |_| "/api/v1/audit".into(), known(403, 403, 403, 200)),
        // A password is changed in a browser session, never with a token.
        with_body(
            row("PUT /api/v1/auth/password", |_| "/api/v1/auth/password".into(), known(403, 403, 403, 403)),
            |_| json!({"current": "whatever", "new": "whatever else"}),
        ),
        row("GET /api/v1/users", |_| "/api/v1/users".into(), known(403, 403, 200, 200)),
        with_body(
            row("POST /api/v1/users", |_| "/api/v1/users".into(), known(403, 403, 403, 201)),
            |k| json!({"name": format!("new{k}"), "role": "student"}),
        ),
        with_body(
            row("PATCH /api/v1/users/{name}", |_| "/api/v1/users/zed".into(), known(403, 403, 403, 204)),
            |_| json!({"email": "zed@uni.example"}),
        ),
        row("POST /api/v1/users/{name}/reset", |_| "/api/v1/users/zed/reset".into(), known(403, 403, 403, 201)),
        row("DELETE /api/v1/users/{name}", |_| "/api/v1/users/doomed?anonymise=true".into(), known(403, 403, 403, 200)),
        row("GET /metrics", |_| "/metrics".into(), known(403, 403, 200, 200)),
        row("GET /api/v1/storage", |_| "/api/v1/storage".into(), known(403, 403, 200, 200)),
        // Not an upgrade: past authentication, the handshake is refused (400).
        row("GET /api/v1/ws", |_| "/api/v1/ws".into(), known(400, 400, 400, 400)),
        row("GET /api/v1/foxglove", |_| "/api/v1/foxglove".into(), known(400, 400, 400, 400)),
        row("GET /api/v1/model", |_| "/api/v1/model".into(), known(200, 200, 200, 200)),
        with_body(
            row("POST /api/v1/zenoh/capabilities", |_| "/api/v1/zenoh/capabilities".into(), known(201, 403, 201, 201)),
            move |_| json!({"experiment": a}),
        ),
        with_body(
            row("POST /api/v1/analysis/stability", |_| "/api/v1/analysis/stability".into(), known(200, 200, 200, 200)),
            |_| json!({}),
        ),
        with_body(
            row("POST /api/v1/analysis/frf", |_| "/api/v1/analysis/frf".into(), known(200, 200, 200, 200)),
            |_| json!({}),
        ),
        with_body(
            row(
                "POST /api/v1/analysis/trajectory",
                |_| "/api/v1/analysis/trajectory".into(),
                known(200, 200, 200, 200),
            ),
            |_| json!({}),
        ),
        row("GET /api/v1/experiments", |_| "/api/v1/experiments".into(), known(200, 200, 200, 200)),
        with_body(
            row("POST /api/v1/experiments", |_| "/api/v1/experiments".into(), known(202, 202, 202, 202)),
            move |_| batch.clone(),
        ),
        row("GET /api/v1/experiments/{id}", move |_| format!("/api/v1/experiments/{a}"), known(200, 403, 200, 200)),
        row(
            "GET /api/v1/experiments/{id}/samples",
            move |_| format!("/api/v1/experiments/{a}/samples"),
            known(200, 403, 200, 200),
        ),
        row(
            "GET /api/v1/experiments/{id}/video",
            move |_| format!("/api/v1/experiments/{a}/video"),
            known(200, 403, 200, 200),
        ),
        // A batch run has no video: past the checks, no such frame.
        row(
            "GET /api/v1/experiments/{id}/video/{n}",
            move |_| format!("/api/v1/experiments/{a}/video/0"),
            known(404, 403, 404, 404),
        ),
        row("GET /api/v1/rigs/{id}/camera", |_| "/api/v1/rigs/sim/camera?fps=1".into(), known(200, 200, 200, 200)),
        row(
            "GET /api/v1/rigs/{id}/camera/frame",
            |_| "/api/v1/rigs/sim/camera/frame".into(),
            known(200, 200, 200, 200),
        ),
        with_body(
            row(
                "POST /api/v1/experiments/{id}/shares",
                move |_| format!("/api/v1/experiments/{a}/shares"),
                known(200, 403, 200, 200),
            ),
            |_| json!({"user": "iris"}),
        ),
        row(
            "DELETE /api/v1/experiments/{id}/shares/{user}",
            move |_| format!("/api/v1/experiments/{a}/shares/iris"),
            known(204, 403, 204, 204),
        ),
        // Already ended: past the checks, the answer is 409.
        row(
            "POST /api/v1/experiments/{id}/cancel",
            move |_| format!("/api/v1/experiments/{a}/cancel"),
            known(409, 403, 409, 409),
        ),
        row(
            "GET /api/v1/experiments/{id}/frf",
            move |_| format!("/api/v1/experiments/{nz}/frf"),
            known(200, 403, 200, 200),
        ),
        with_body(
            row("POST /api/v1/analysis/tune", |_| "/api/v1/analysis/tune".into(), known(200, 200, 200, 200)),
            |_| json!({"points": 12}),
        ),
        with_body(
            row("POST /api/v1/analysis/identify", |_| "/api/v1/analysis/identify".into(), known(201, 403, 201, 201)),
            move |_| json!({"experiment": nz}),
        ),
        with_body(
            row(
                "POST /api/v1/analysis/identification-design",
                |_| "/api/v1/analysis/identification-design".into(),
                known(200, 200, 200, 200),
            ),
            |_| json!({"quality": "quick"}),
        ),
        row(
            "POST /api/v1/experiments/{id}/replay",
            move |_| format!("/api/v1/experiments/{a}/replay"),
            known(200, 403, 200, 200),
        ),
        row("GET /api/v1/models/{id}", move |_| format!("/api/v1/models/{model}"), known(200, 403, 200, 200)),
        // A simulated rig's record has no twin: past the checks, the answer is 409.
        row(
            "POST /api/v1/experiments/{id}/twin",
            move |_| format!("/api/v1/experiments/{a}/twin"),
            known(409, 403, 409, 409),
        ),
        {
            let d = doomed.clone();
            row(
                "DELETE /api/v1/experiments/{id}",
                move |k| format!("/api/v1/experiments/{}", d[k]),
                known(204, 403, 204, 204),
            )
        },
        row("GET /api/v1/bookings", |_| "/api/v1/bookings".into(), known(200, 200, 200, 200)),
        with_body(row("POST /api/v1/bookings", |_| "/api/v1/bookings".into(), known(201, 201, 201, 201)), move |k| {
            let s = now + 3 * day + k as i64 * 3_600_000;
            json!({"rig": "sim", "start": at_ms(s), "end": at_ms(s + 600_000)})
        }),
        row("GET /api/v1/bookings/{id}", move |_| format!("/api/v1/bookings/{b_id}"), known(200, 200, 200, 200)),
        row(
            "GET /api/v1/bookings/{id}/samples",
            move |_| format!("/api/v1/bookings/{b_id}/samples"),
            known(200, 403, 200, 200),
        ),
        with_body(
            row(
                "POST /api/v1/bookings/{id}/extend",
                move |_| format!("/api/v1/bookings/{b_id}/extend"),
                known(200, 403, 200, 200),
            ),
            move |k| json!({"end": at_ms(b_end + k as i64 * 60_000)}),
        ),
        {
            let d = doomed_bookings.clone();
            row(
                "DELETE /api/v1/bookings/{id}",
                move |k| format!("/api/v1/bookings/{}", d[k.saturating_sub(KNOWN)]),
                known(204, 403, 204, 204),
            )
        },
        row("POST /api/v1/auth/calendar-key", |_| "/api/v1/auth/calendar-key".into(), known(201, 201, 201, 201)),
        row("GET /api/v1/calendar.ics", |_| "/api/v1/calendar.ics".into(), known(200, 200, 200, 200)),
        row("GET /api/v1/rigs", |_| "/api/v1/rigs".into(), known(200, 200, 200, 200)),
        // Walk-up (no slot): every known caller may drive the rig; e-stop is open to all.
        row("POST /api/v1/rigs/{id}/estop", |_| "/api/v1/rigs/sim/estop".into(), known(202, 202, 202, 202)),
        Row {
            before: Before::Faulted,
            ..row(
                "POST /api/v1/rigs/{id}/clear-fault",
                |_| "/api/v1/rigs/sim/clear-fault".into(),
                known(200, 200, 200, 200),
            )
        },
        Row {
            before: Before::Idle,
            ..with_body(
                row("PUT /api/v1/rigs/{id}/payload", |_| "/api/v1/rigs/sim/payload".into(), known(200, 200, 200, 200)),
                |_| json!({"mass_kg": 0.0}),
            )
        },
        row("POST /api/v1/auth/logout", |_| "/api/v1/auth/logout".into(), known(204, 204, 204, 204)),
    ];

    // Every operation of the document has a row, and every row is an operation.
    let (_, doc) = get(&anonymous(), &u("/api/v1/openapi.json")).await;
    let mut documented: BTreeSet<String> = BTreeSet::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for method in item.as_object().unwrap().keys() {
            documented.insert(format!("{} {path}", method.to_uppercase()));
        }
    }
    documented.insert("GET /api/v1/openapi.json".into());
    let tested: BTreeSet<String> = rows.iter().map(|r| r.op.to_string()).collect();
    assert_eq!(documented, tested, "the matrix must cover exactly the documented routes");

    let mut wrong = Vec::new();
    let mut cells = 0;
    for (k, c) in clients.iter().enumerate() {
        for r in &rows {
            if k >= KNOWN && r.before != Before::Nothing {
                let want = if r.before == Before::Faulted { "faulted" } else { "idle" };
                poll(&format!("rig {want}"), 20, || async {
                    let (_, v) = get(&clients[8], &u("/api/v1/rigs")).await;
                    (v[0]["state"] == want).then_some(())
                })
                .await;
            }
            let method = r.op.split(' ').next().unwrap();
            let url = u(&(r.url)(k));
            let mut req = match method {
                "GET" => c.get(&url),
                "POST" => c.post(&url),
                "PUT" => c.put(&url),
                "DELETE" => c.delete(&url),
                "PATCH" => c.patch(&url),
                m => panic!("{m}"),
            };
            if let Some(b) = &r.body {
                req = req.json(&b(k));
            }
            let resp = req.timeout(Duration::from_secs(30)).send().await.unwrap();
            let got = resp.status().as_u16();
            cells += 1;
            if got != r.expect[k] {
                let text = resp.text().await.unwrap_or_default();
                wrong.push(format!("{} as {}: got {got}, want {} ({text})", r.op, WHO[k], r.expect[k]));
            } else if got == 401 || got == 403 {
                // Refusals are problem+json with a reason.
                let ct = resp.headers().get("content-type").map(|v| v.to_str().unwrap().to_string());
                assert_eq!(ct.as_deref(), Some("application/problem+json"), "{} as {}", r.op, WHO[k]);
            }
        }
    }
    assert!(wrong.is_empty(), "{} of {cells} cells wrong:\n{}", wrong.len(), wrong.join("\n"));
    assert_eq!(cells, 9 * rows.len());
    assert!(gw.stop().success());
}

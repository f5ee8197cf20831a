//! Accounts, tokens, sessions and who may do what, against the real binary: users and tokens
//! made with the `user` and `token` commands while the gateway runs, every credential kind
//! tried on the routes that matter.

use crate::common::*;
use serde_json::{json, Value};

async fn status(c: &reqwest::Client, method: &str, url: &str, body: Option<Value>) -> u16 {
    let mut r = match method {
        "GET" => c.get(url),
        "POST" => c.post(url),
        "PUT" => c.put(url),
        "DELETE" => c.delete(url),
        _ => unreachable!(),
    };
    if let Some(b) = body {
        r = r.json(&b);
    }
    r.send().await.unwrap().status().as_u16()
}

/// Pretends a token expired yesterday (the shortest expiry the CLI makes is a day).
async fn expire(dir: &std::path::Path, token: &str) {
    use sqlx::Connection;
    let prefix = &token[4..12];
    let mut c =
        sqlx::SqliteConnection::connect(&format!("sqlite://{}", dir.join("gateway.sqlite").display())).await.unwrap();
    sqlx::query("UPDATE tokens SET expires_at = '2000-01-01T00:00:00.000Z' WHERE prefix = ?")
        .bind(prefix)
        .execute(&mut c)
        .await
        .unwrap();
    c.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn credentials_roles_and_ownership_on_every_kind_of_route() {
    let dir = temp_dir("auth");
    let gw = Gateway::start(&dir);
    let u = |p: &str| format!("{}{p}", gw.url);
    user_add(&dir, "ada", "student");
    user_add(&dir, "bob", "student");
    user_add(&dir, "iris", "instructor");
    let ada = client_with(&token_for(&dir, "ada"));
    let bob = client_with(&token_for(&dir, "bob"));
    let iris = client_with(&token_for(&dir, "iris"));
    let admin = gw.client();
    let anon = anonymous();
    let bad = client_with("rgw_00000000_0000000000000000000000000000000000000000000000000000000000000000");
    let expired_token = token_for(&dir, "ada");
    expire(&dir, &expired_token).await;
    let expired = client_with(&expired_token);
    let revoked_token = token_for(&dir, "ada");
    cli(&["token", "revoke", &revoked_token[4..12]], &dir);
    let revoked = client_with(&revoked_token);
    let read_only =
        client_with(cli(&["token", "create", "--user", "ada", "--scopes", "experiments:read"], &dir).trim());

    // Anonymous: health and the API document only.
    assert_eq!(status(&anon, "GET", &u("/api/v1/health"), None).await, 200);
    assert_eq!(status(&anon, "GET", &u("/api/v1/openapi.json"), None).await, 200);
    let r = anon.get(u("/api/v1/experiments")).send().await.unwrap();
    assert_eq!(r.status(), 401);
    assert!(r.headers()["www-authenticate"].to_str().unwrap().starts_with("Bearer"));
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    let exp = json!({"rig": "sim", "duration_s": 1});
    for c in [&anon, &bad, &expired, &revoked] {
        for (m, p, b) in [
            ("GET", "/api/v1/experiments", None),
            ("POST", "/api/v1/experiments", Some(exp.clone())),
            ("GET", "/api/v1/rigs", None),
            ("POST", "/api/v1/rigs/sim/estop", None),
            ("GET", "/metrics", None),
            ("GET", "/api/v1/storage", None),
            ("GET", "/api/v1/model", None),
            ("GET", "/api/v1/ws", None),
        ] {
            assert_eq!(status(c, m, &u(p), b).await, 401, "{m} {p}");
        }
    }
    let r = expired.get(u("/api/v1/auth/me")).send().await.unwrap();
    assert!(r.text().await.unwrap().contains("expired"));
    let r = revoked.get(u("/api/v1/auth/me")).send().await.unwrap();
    assert!(r.text().await.unwrap().contains("revoked"));

    // Who am I.
    let me: Value = ada.get(u("/api/v1/auth/me")).send().await.unwrap().json().await.unwrap();
    assert_eq!(
        (me["name"].as_str(), me["role"].as_str(), me["via"].as_str()),
        (Some("ada"), Some("student"), Some("token"))
    );

    // Students own what they submit, see only that; instructors see everyone's.
    let (s, a) = post(&ada, &u("/api/v1/experiments"), &exp).await;
    assert_eq!(s, 202, "{a}");
    let a_id = a["id"].as_i64().unwrap();
    let (s, v) = post(&ada, &u("/api/v1/experiments"), &json!({"rig": "sim", "owner": "bob"})).await;
    assert_eq!(s, 403, "a student submits as themselves: {v}");
    let b_id = submit(&bob, &gw.url, &exp).await;
    assert_eq!(wait_done(&ada, &gw.url, a_id).await["owner"], "ada");
    assert_eq!(wait_done(&bob, &gw.url, b_id).await["owner"], "bob");
    for (m, p) in [
        ("GET", format!("/api/v1/experiments/{b_id}")),
        ("GET", format!("/api/v1/experiments/{b_id}/samples")),
        ("POST", format!("/api/v1/experiments/{b_id}/cancel")),
        ("DELETE", format!("/api/v1/experiments/{b_id}")),
    ] {
        assert_eq!(status(&ada, m, &u(&p), None).await, 403, "ada: {m} {p}");
    }
    let (_, page) = get(&ada, &u("/api/v1/experiments?owner=bob")).await;
    assert_eq!(page["items"].as_array().unwrap().len(), 0, "bob shared nothing with ada: {page}");
    let (_, page) = get(&ada, &u("/api/v1/experiments")).await;
    let owners: Vec<&str> = page["items"].as_array().unwrap().iter().map(|e| e["owner"].as_str().unwrap()).collect();
    assert_eq!(owners, ["ada"]);
    let (_, page) = get(&iris, &u("/api/v1/experiments")).await;
    assert_eq!(page["items"].as_array().unwrap().len(), 2, "instructors see everyone's");
    assert_eq!(status(&iris, "GET", &u(&format!("/api/v1/experiments/{a_id}/samples")), None).await, 200);
    let (s, v) = post(&iris, &u("/api/v1/experiments"), &json!({"rig": "sim", "owner": "ada", "duration_s": 1})).await;
    assert_eq!(s, 202, "an instructor may submit for a student: {v}");

    // Scopes: a read-only token reads and cannot write.
    assert_eq!(status(&read_only, "GET", &u(&format!("/api/v1/experiments/{a_id}")), None).await, 200);
    assert_eq!(status(&read_only, "POST", &u("/api/v1/experiments"), Some(exp.clone())).await, 403);
    assert_eq!(status(&read_only, "POST", &u("/api/v1/rigs/sim/clear-fault"), None).await, 403);

    // Staff pages and the audit log.
    assert_eq!(status(&ada, "GET", &u("/metrics"), None).await, 403);
    assert_eq!(status(&ada, "GET", &u("/api/v1/storage"), None).await, 403);
    assert_eq!(status(&iris, "GET", &u("/metrics"), None).await, 200);
    assert_eq!(status(&iris, "GET", &u("/api/v1/audit"), None).await, 403);
    let (s, log) = get(&admin, &u("/api/v1/audit")).await;
    assert_eq!(s, 200);
    let actions: Vec<(String, String)> = log
        .as_array()
        .unwrap()
        .iter()
        .map(|e| (e["actor"].as_str().unwrap().to_string(), e["action"].as_str().unwrap().to_string()))
        .collect();
    for want in [("ada", "experiment.submit"), ("cli", "user.add"), ("cli", "token.revoke")] {
        assert!(actions.iter().any(|(a, b)| a == want.0 && b == want.1), "{want:?} not in {actions:?}");
    }
    let m = iris.get(u("/metrics")).send().await.unwrap().text().await.unwrap();
    assert!(!m.contains("rgw_"), "no token in /metrics");

    // E-stop is open to every authenticated caller.
    assert_eq!(status(&ada, "POST", &u("/api/v1/rigs/sim/estop"), None).await, 202);

    // A disabled user's tokens stop at once.
    cli(&["user", "disable", "bob"], &dir);
    assert_eq!(status(&bob, "GET", &u("/api/v1/auth/me"), None).await, 401);
    let list = cli(&["user", "list"], &dir);
    assert!(list.contains("bob") && list.contains("disabled") && list.contains("instructor"), "{list}");
    assert!(gw.stop().success());
}

#[tokio::test(flavor = "multi_thread")]
async fn browser_sessions_by_cookie_and_the_origin_check() {
    let dir = temp_dir("auth-cookie");
    let gw = Gateway::start(&dir);
    let u = |p: &str| format!("{}{p}", gw.url);
    // CORS is closed by default: no origin gets the headers a cross-site page would need.
    let r = anonymous()
        .request(reqwest::Method::OPTIONS, u("/api/v1/experiments"))
        .header("origin", "https://lab.example.edu")
        .header("access-control-request-method", "POST")
        .send()
        .await
        .unwrap();
    assert!(r.headers().get("access-control-allow-origin").is_none());
    let password = user_add(&dir, "ada", "student");
    let browser = anonymous();
    let r = browser
        .post(u("/api/v1/auth/login"))
        .json(&json!({"username": "ada", "password": "wrong-password"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 401);
    let r = browser
        .post(u("/api/v1/auth/login"))
        .json(&json!({"username": "nobody", "password": "wrong-password"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 401);
    let r = browser
        .post(u("/api/v1/auth/login"))
        .json(&json!({"username": "ada", "password": password}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let cookie = r.headers()["set-cookie"].to_str().unwrap().to_string();
    assert!(
        cookie.contains("HttpOnly") && cookie.contains("SameSite=Lax") && cookie.starts_with("rgw_session="),
        "{cookie}"
    );
    // What a browser sends back.
    let ck = cookie.split(';').next().unwrap().to_string();
    let me: Value = browser.get(u("/api/v1/auth/me")).header("cookie", &ck).send().await.unwrap().json().await.unwrap();
    assert_eq!((me["name"].as_str(), me["via"].as_str()), (Some("ada"), Some("session")));
    // Same origin writes; a page of another site cannot.
    let body = json!({"rig": "sim", "duration_s": 1});
    let own = browser
        .post(u("/api/v1/experiments"))
        .header("cookie", &ck)
        .header("origin", &gw.url)
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(own.status(), 202);
    let foreign = browser
        .post(u("/api/v1/experiments"))
        .header("cookie", &ck)
        .header("origin", "https://evil.example")
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(foreign.status(), 403);
    assert!(foreign.text().await.unwrap().contains("Origin"));
    // A foreign page cannot open the WebSocket with the cookie either.
    let ws = browser
        .get(u("/api/v1/ws"))
        .header("cookie", &ck)
        .header("origin", "https://evil.example")
        .header("connection", "upgrade")
        .header("upgrade", "websocket")
        .header("sec-websocket-version", "13")
        .header("sec-websocket-key", "dGhlIHNhbXBsZSBub25jZQ==")
        .send()
        .await
        .unwrap();
    assert_eq!(ws.status(), 403);
    // Logout ends the session.
    let out =
        browser.post(u("/api/v1/auth/logout")).header("cookie", &ck).header("origin", &gw.url).send().await.unwrap();
    assert_eq!(out.status(), 204);
    assert_eq!(browser.get(u("/api/v1/auth/me")).header("cookie", &ck).send().await.unwrap().status(), 401);
    assert!(gw.stop().success());
}

#[tokio::test(flavor = "multi_thread")]
async fn the_first_start_creates_admin_with_a_one_time_login_link() {
    use std::io::{BufRead, BufReader};
    let dir = temp_dir("auth-first");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_rig-gateway"))
        .args(["--listen", "127.0.0.1:0", "--zenoh-listen", "off", "--data-dir"])
        .arg(&dir)
        .env("RIG_GATEWAY_LOG", "error")
        .env_remove("RIG_GATEWAY_ADMIN_PASSWORD")
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let base = lines.next().unwrap().unwrap().strip_prefix("listening on ").unwrap().to_string();
    let link = lines.next().unwrap().unwrap();
    let pw_line = lines.next().unwrap().unwrap();
    let link = link.rsplit(' ').next().unwrap().to_string();
    assert!(link.starts_with(&format!("{base}/api/v1/auth/once?code=")), "{link}");
    let password = pw_line.split_whitespace().nth(4).unwrap().to_string();
    let c = reqwest::Client::builder().redirect(reqwest::redirect::Policy::none()).build().unwrap();
    let r = c.get(&link).send().await.unwrap();
    assert_eq!(r.status(), 303);
    assert_eq!(r.headers()["location"], "/", "the link lands on the dashboard");
    assert!(r.headers()["set-cookie"].to_str().unwrap().starts_with("rgw_session="));
    assert_eq!(c.get(&link).send().await.unwrap().status(), 401, "the link works once");
    let r = c
        .post(format!("{base}/api/v1/auth/login"))
        .json(&json!({"username": "admin", "password": password}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200, "the printed password logs in");
    child.kill().unwrap();
    child.wait().unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn password_guessing_is_throttled_and_tokens_keep_working() {
    let dir = temp_dir("auth-throttle");
    let gw = Gateway::start(&dir);
    let u = |p: &str| format!("{}{p}", gw.url);
    let password = user_add(&dir, "ada", "student");
    let ada = client_with(&token_for(&dir, "ada"));
    let c = anonymous();
    let guess = json!({"username": "ada", "password": "not-her-password"});
    let mut codes = Vec::new();
    for _ in 0..7 {
        codes.push(c.post(u("/api/v1/auth/login")).json(&guess).send().await.unwrap().status().as_u16());
    }
    assert_eq!(codes, [401, 401, 401, 401, 401, 429, 429]);
    // Even the right password waits out the window; the answer says how long.
    let r =
        c.post(u("/api/v1/auth/login")).json(&json!({"username": "ada", "password": password})).send().await.unwrap();
    assert_eq!(r.status(), 429);
    let wait: u64 = r.headers()["retry-after"].to_str().unwrap().parse().unwrap();
    assert!((1..=60).contains(&wait), "{wait}");
    // Her token is not locked out, and another account is not either.
    assert_eq!(status(&ada, "GET", &u("/api/v1/auth/me"), None).await, 200);
    let other = user_add(&dir, "bob", "student");
    let r = c.post(u("/api/v1/auth/login")).json(&json!({"username": "bob", "password": other})).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert!(gw.stop().success());
}

#[tokio::test(flavor = "multi_thread")]
async fn no_secret_reaches_the_log_and_answers_carry_the_security_headers() {
    let dir = temp_dir("auth-log");
    let cfg = dir.join("gw.toml");
    // The test speaks as the TLS proxy in front of the gateway (its X-Forwarded-Proto counts).
    std::fs::write(&cfg, "cors_origins = [\"https://lab.example.edu\"]\n[http]\ntrusted_proxies = [\"127.0.0.1\"]\n")
        .unwrap();
    let log = dir.join("gateway.log");
    let gw = Gateway::start_logging(&dir, &["--config", cfg.to_str().unwrap()], "debug", &log);
    let u = |p: &str| format!("{}{p}", gw.url);
    let password = user_add(&dir, "ada", "student");
    let token = token_for(&dir, "ada");
    let ada = client_with(&token);
    // A token, a password, a session cookie, a calendar key: each used the way clients do.
    let r = ada.get(u("/api/v1/auth/me")).header("x-forwarded-proto", "https").send().await.unwrap();
    assert_eq!(r.status(), 200);
    let h = r.headers().clone();
    for (k, v) in [
        ("x-content-type-options", "nosniff"),
        ("x-frame-options", "DENY"),
        ("referrer-policy", "no-referrer"),
        ("cache-control", "no-store"),
        ("strict-transport-security", "max-age=31536000"),
    ] {
        assert_eq!(h.get(k).map(|v| v.to_str().unwrap()), Some(v), "{k}");
    }
    assert!(h["content-security-policy"].to_str().unwrap().contains("frame-ancestors 'none'"));
    let plain = ada.get(u("/api/v1/auth/me")).send().await.unwrap();
    assert!(plain.headers().get("strict-transport-security").is_none(), "HSTS only behind TLS");
    let browser = anonymous();
    let r = browser
        .post(u("/api/v1/auth/login"))
        .json(&json!({"username": "ada", "password": password}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let cookie =
        r.headers()["set-cookie"].to_str().unwrap().split(';').next().unwrap().split('=').nth(1).unwrap().to_string();
    let (_, k) = post(&ada, &u("/api/v1/auth/calendar-key"), &json!(null)).await;
    let feed = k["url"].as_str().unwrap().to_string();
    assert!(feed.starts_with(&format!("{}/api/v1/calendar.ics?key=", gw.url)), "an absolute address: {feed}");
    let key = feed.split("key=").nth(1).unwrap().to_string();
    assert_eq!(anonymous().get(&feed).send().await.unwrap().status(), 200);
    assert_eq!(
        client_with(&format!("{}x", &token[..token.len() - 1])).get(u("/api/v1/rigs")).send().await.unwrap().status(),
        401
    );
    // CORS: closed to every origin but the configured one.
    let pre = |origin: &'static str| {
        anonymous()
            .request(reqwest::Method::OPTIONS, u("/api/v1/experiments"))
            .header("origin", origin)
            .header("access-control-request-method", "POST")
            .send()
    };
    let r = pre("https://evil.example").await.unwrap();
    assert!(r.headers().get("access-control-allow-origin").is_none(), "no CORS for a foreign origin");
    let r = pre("https://lab.example.edu").await.unwrap();
    assert_eq!(r.headers()["access-control-allow-origin"], "https://lab.example.edu");
    assert_eq!(r.headers()["access-control-allow-credentials"], "true");
    let m = gw.client().get(u("/metrics")).send().await.unwrap().text().await.unwrap();
    assert!(gw.stop().success());
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.contains("/api/v1/calendar.ics"), "requests are logged (by path) at debug");
    for (what, secret) in
        [("token", &token[13..]), ("password", &password), ("cookie", &cookie), ("calendar key", &key)]
    {
        assert!(secret.len() >= 16, "{what}");
        assert!(!text.contains(secret), "the {what} is in the log");
        assert!(!m.contains(secret), "the {what} is in /metrics");
    }
}

/// What a share grants: the user it names reads the record (the record, its samples, the
/// list) and nothing more (no cancel, no delete, no share onward); a third student still
/// reads nothing; unsharing takes it all back. Each refusal has its twin: the same request by
/// the owner succeeds.
#[tokio::test(flavor = "multi_thread")]
async fn a_share_lets_one_user_read_a_record_and_nothing_more() {
    let dir = temp_dir("shares");
    let gw = Gateway::start(&dir);
    for s in ["ada", "bob", "cy"] {
        user_add(&dir, s, "student");
    }
    let u = |p: &str| format!("{}{p}", gw.url);
    let (ada, bob, cy) = (
        client_with(&token_for(&dir, "ada")),
        client_with(&token_for(&dir, "bob")),
        client_with(&token_for(&dir, "cy")),
    );
    let id = submit(&ada, &gw.url, &json!({"rig": "sim", "duration_s": 0.5, "seed": 4})).await;
    let other = submit(&ada, &gw.url, &json!({"rig": "sim", "duration_s": 0.5})).await;
    wait_done(&ada, &gw.url, id).await;
    wait_done(&ada, &gw.url, other).await;
    let rec = u(&format!("/api/v1/experiments/{id}"));
    let samples = u(&format!("/api/v1/experiments/{id}/samples?format=json"));
    let listed = |c: reqwest::Client| {
        let url = u("/api/v1/experiments?limit=100");
        async move {
            let (s, page) = get(&c, &url).await;
            assert_eq!(s, 200, "{page}");
            page["items"].as_array().unwrap().iter().map(|e| e["id"].as_i64().unwrap()).collect::<Vec<_>>()
        }
    };
    // Before: only ada reads it.
    assert_eq!(get(&bob, &rec).await.0, 403);
    assert!(!listed(bob.clone()).await.contains(&id));
    // A student may not share what is not theirs, nor share with a user who does not exist.
    let (s, v) = post(&bob, &u(&format!("/api/v1/experiments/{id}/shares")), &json!({"user": "bob"})).await;
    assert_eq!(s, 403, "{v}");
    let (s, v) = post(&ada, &u(&format!("/api/v1/experiments/{id}/shares")), &json!({"user": "nobody"})).await;
    assert_eq!((s, v["field"].as_str()), (422, Some("user")), "{v}");
    let (s, v) = post(&ada, &u(&format!("/api/v1/experiments/{id}/shares")), &json!({"user": "bob"})).await;
    assert_eq!((s, &v["users"]), (200, &json!(["bob"])), "{v}");

    // bob reads the record and its samples, exactly as ada does, and finds it in his list.
    let (s, mine) = get(&ada, &rec).await;
    let (s2, his) = get(&bob, &rec).await;
    assert_eq!((s, s2), (200, 200), "{his}");
    assert_eq!(his["id"], mine["id"]);
    assert_eq!(his["owner"], "ada", "{his}");
    let (s, mine) = get(&ada, &samples).await;
    let (s2, his) = get(&bob, &samples).await;
    assert_eq!((s, s2), (200, 200));
    assert_eq!(his, mine, "the same samples");
    assert!(listed(bob.clone()).await.contains(&id), "a shared record is in the list");
    // Only that record: ada's other one stays hers.
    assert_eq!(get(&bob, &u(&format!("/api/v1/experiments/{other}"))).await.0, 403);
    assert!(!listed(bob.clone()).await.contains(&other));
    // Reading is all: bob cannot share it onward, unshare it, cancel or delete it.
    let (s, v) = post(&bob, &u(&format!("/api/v1/experiments/{id}/shares")), &json!({"user": "cy"})).await;
    assert_eq!(s, 403, "share onward: {v}");
    assert_eq!(status(&bob, "DELETE", &u(&format!("/api/v1/experiments/{id}/shares/bob")), None).await, 403);
    assert_eq!(status(&bob, "POST", &u(&format!("/api/v1/experiments/{id}/cancel")), None).await, 403);
    assert_eq!(status(&bob, "DELETE", &rec, None).await, 403);
    assert_eq!(get(&ada, &rec).await.0, 200, "still there");
    // cy, whom nobody shared it with, reads nothing.
    assert_eq!(get(&cy, &rec).await.0, 403);
    assert_eq!(get(&cy, &samples).await.0, 403);
    assert!(!listed(cy.clone()).await.contains(&id));

    // Unshared: bob is back to nothing; unsharing again is a 404 naming the user.
    assert_eq!(status(&ada, "DELETE", &u(&format!("/api/v1/experiments/{id}/shares/bob")), None).await, 204);
    assert_eq!(get(&bob, &rec).await.0, 403);
    assert_eq!(get(&bob, &samples).await.0, 403);
    assert!(!listed(bob.clone()).await.contains(&id));
    let r = ada.delete(u(&format!("/api/v1/experiments/{id}/shares/bob"))).send().await.unwrap();
    assert_eq!(r.status(), 404);
    assert!(r.text().await.unwrap().contains("bob"));
    // The twins of bob's refused cancel and delete: ada's own cancel reaches the record (it
    // has ended: 409), her delete is taken.
    assert_eq!(status(&ada, "POST", &u(&format!("/api/v1/experiments/{id}/cancel")), None).await, 409);
    assert_eq!(status(&ada, "DELETE", &rec, None).await, 204);
    assert_eq!(get(&ada, &rec).await.0, 404);
    gw.stop();
}

//! The admin's day, against the real binary: a password set, a reset link that lands on the
//! dashboard and lets its holder choose a password, enable after disable, a removal that
//! keeps the records, a 30-student roster imported with one-time links, the users routes'
//! access, the CLI refusing a directory that holds no gateway database, and the shipped
//! example configuration used by `serve` as it is.

use std::io::Write;
use std::process::{Command, Stdio};

use crate::common::*;
use serde_json::{json, Value};

fn rig_gateway(args: &[&str], stdin: Option<&str>) -> std::process::Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rig-gateway"));
    c.args(args).env("RIG_GATEWAY_LOG", "error").stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::piped());
    let mut child = c.spawn().expect("run rig-gateway");
    if let Some(s) = stdin {
        child.stdin.take().unwrap().write_all(s.as_bytes()).unwrap();
    }
    drop(child.stdin.take());
    child.wait_with_output().unwrap()
}

async fn login(base: &str, user: &str, password: &str) -> (u16, Option<String>) {
    let r = reqwest::Client::new()
        .post(format!("{base}/api/v1/auth/login"))
        .json(&json!({"username": user, "password": password}))
        .send()
        .await
        .unwrap();
    let cookie = r.headers().get("set-cookie").map(|c| c.to_str().unwrap().split(';').next().unwrap().to_string());
    (r.status().as_u16(), cookie)
}

/// Follows a one-time link without following its redirect: (status, Location, cookie).
async fn redeem(link: &str) -> (u16, String, Option<String>) {
    let c = reqwest::Client::builder().redirect(reqwest::redirect::Policy::none()).build().unwrap();
    let r = c.get(link).send().await.unwrap();
    let loc = r.headers().get("location").map(|l| l.to_str().unwrap().to_string()).unwrap_or_default();
    let cookie = r.headers().get("set-cookie").map(|c| c.to_str().unwrap().split(';').next().unwrap().to_string());
    (r.status().as_u16(), loc, cookie)
}

fn with_cookie(cookie: &str) -> reqwest::Client {
    let mut h = reqwest::header::HeaderMap::new();
    h.insert(reqwest::header::COOKIE, cookie.parse().unwrap());
    reqwest::Client::builder().default_headers(h).build().unwrap()
}

#[tokio::test(flavor = "multi_thread")]
async fn an_admin_resets_enables_removes_and_imports_a_class() {
    let dir = temp_dir("accounts");
    let gw = Gateway::start(&dir);
    let d = dir.to_str().unwrap();
    let ada = user_add(&dir, "ada", "student");
    user_add(&dir, "bob", "student");

    // passwd: from stdin; the old one stops working.
    let out = rig_gateway(&["user", "passwd", "ada", "--password-stdin", "--data-dir", d], Some("a new secret 1\n"));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(login(&gw.url, "ada", &ada).await.0, 401);
    assert_eq!(login(&gw.url, "ada", "a new secret 1").await.0, 200);

    // reset: a link on stdout; the password stops working; the link lands on the dashboard
    // in a session that must choose a password, which it may without the old one.
    let out = rig_gateway(&["user", "reset", "ada", "--data-dir", d], None);
    let link = String::from_utf8_lossy(&out.stdout).trim().to_string();
    // Without public_url the CLI's link starts with the configured listen address (the
    // default here; this gateway listens on a port of its own).
    assert!(link.starts_with("http://127.0.0.1:8080/api/v1/auth/once?code="), "{link}");
    let link = format!("{}{}", gw.url, &link["http://127.0.0.1:8080".len()..]);
    assert_eq!(login(&gw.url, "ada", "a new secret 1").await.0, 401, "the old password is void after a reset");
    let (s, to, cookie) = redeem(&link).await;
    assert_eq!((s, to.as_str()), (303, "/"), "the link lands on the dashboard");
    assert_eq!(redeem(&link).await.0, 401, "the link works once");
    let browser = with_cookie(&cookie.unwrap());
    let (_, me) = get(&browser, &format!("{}/api/v1/auth/me", gw.url)).await;
    assert_eq!(me["must_set_password"], true, "{me}");
    assert!(
        !me["scopes"].as_array().unwrap().contains(&json!("admin")),
        "a student's session lists no admin scope: {me}"
    );
    let r =
        browser.put(format!("{}/api/v1/auth/password", gw.url)).json(&json!({"new": "short"})).send().await.unwrap();
    assert_eq!(r.status(), 422);
    let p: Value = r.json().await.unwrap();
    assert!(p["detail"].as_str().unwrap().contains("password"), "{p}");
    let r = browser
        .put(format!("{}/api/v1/auth/password", gw.url))
        .json(&json!({"new": "chosen by ada"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    let (s, cookie) = login(&gw.url, "ada", "chosen by ada").await;
    assert_eq!(s, 200, "the chosen password logs in");
    // Now the present password is needed to change it.
    let ada_browser = with_cookie(&cookie.unwrap());
    let r = ada_browser
        .put(format!("{}/api/v1/auth/password", gw.url))
        .json(&json!({"new": "another one"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 422);
    let r = ada_browser
        .put(format!("{}/api/v1/auth/password", gw.url))
        .json(&json!({"current": "chosen by ada", "new": "another one"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);

    // disable, then enable.
    cli(&["user", "disable", "bob"], &dir);
    let bob_pw = {
        let out = rig_gateway(&["user", "passwd", "bob", "--data-dir", d], None);
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        let pw = text.split_whitespace().map(|w| w.trim_end_matches(';')).find(|w| w.len() == 24);
        pw.unwrap_or_else(|| panic!("a printed password: {text}")).to_string()
    };
    assert_eq!(login(&gw.url, "bob", &bob_pw).await.0, 401, "disabled");
    cli(&["user", "enable", "bob"], &dir);
    assert_eq!(login(&gw.url, "bob", &bob_pw).await.0, 200, "enabled again");

    // remove: the records go to another user, or to an anonymous name.
    let ada_c = client_with(&token_for(&dir, "ada"));
    let bob_c = client_with(&token_for(&dir, "bob"));
    let a1 = submit(&ada_c, &gw.url, &json!({"rig": "sim", "duration_s": 0.5})).await;
    let b1 = submit(&bob_c, &gw.url, &json!({"rig": "sim", "duration_s": 0.5})).await;
    wait_done(&gw.client(), &gw.url, a1).await;
    wait_done(&gw.client(), &gw.url, b1).await;
    let out = rig_gateway(&["user", "remove", "ada", "--data-dir", d], None);
    assert!(!out.status.success(), "remove needs --records-to or --anonymise");
    let out = cli(&["user", "remove", "ada", "--records-to", "admin"], &dir);
    assert!(out.contains("1 experiments"), "{out}");
    let (_, rec) = get(&gw.client(), &format!("{}/api/v1/experiments/{a1}", gw.url)).await;
    assert_eq!(rec["owner"], "admin");
    assert_eq!(ada_c.get(format!("{}/api/v1/rigs", gw.url)).send().await.unwrap().status(), 401, "her token is gone");
    let r = gw.client().delete(format!("{}/api/v1/users/bob?anonymise=true", gw.url)).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let removed: Value = r.json().await.unwrap();
    let heir = removed["heir"].as_str().unwrap().to_string();
    assert!(heir.starts_with("removed-"), "{removed}");
    let (_, rec) = get(&gw.client(), &format!("{}/api/v1/experiments/{b1}", gw.url)).await;
    assert_eq!(rec["owner"], heir.as_str(), "the record stays, anonymised");
    let (s, p) =
        post(&gw.client(), &format!("{}/api/v1/users", gw.url), &json!({"name": "admin", "role": "student"})).await;
    assert_eq!(s, 409, "{p}");

    // A class of 30 from a roster: one-time links out, each works once, the list says who
    // has not come in yet.
    let mut roster = String::from("name,role,email\n");
    for i in 0..30 {
        roster.push_str(&format!("s{i:02},student,s{i:02}@uni.example\n"));
    }
    roster.push_str("tutor,instructor,\n");
    let path = dir.join("roster.csv");
    std::fs::write(&path, &roster).unwrap();
    let out = cli(&["user", "import", path.to_str().unwrap()], &dir);
    let rows: Vec<Vec<&str>> = out.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 31, "{out}");
    assert_eq!(rows[0][..3], ["s00", "student", "s00@uni.example"]);
    assert_eq!(rows[30][..3], ["tutor", "instructor", ""]);
    for r in &rows {
        let link = format!("{}{}", gw.url, &r[3][r[3].find("/api/v1/auth/once").unwrap()..]);
        let (s, to, _) = redeem(&link).await;
        assert_eq!((s, to.as_str()), (303, "/"), "{}", r[0]);
        if r[0] == "s01" {
            break; // the rest stay invited
        }
    }
    let (s, users) = get(&gw.client(), &format!("{}/api/v1/users", gw.url)).await;
    assert_eq!(s, 200);
    let state = |n: &str| users.as_array().unwrap().iter().find(|u| u["name"] == n).map(|u| u["state"].clone());
    assert_eq!(state("s29"), Some(json!("invited")));
    assert_eq!(state("s00"), Some(json!("invited")), "in, but no password chosen yet");
    assert_eq!(users.as_array().unwrap().iter().find(|u| u["name"] == "s05").unwrap()["email"], "s05@uni.example");
    // Importing again adds nobody; a bad row adds nobody either.
    let out = rig_gateway(&["user", "import", path.to_str().unwrap(), "--data-dir", d], None);
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 1);
    std::fs::write(&path, "name,role\nnew1,student\nnew 2,student\n").unwrap();
    let out = rig_gateway(&["user", "import", path.to_str().unwrap(), "--data-dir", d], None);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("line 3") && err.contains("name"), "{err}");
    let (_, users) = get(&gw.client(), &format!("{}/api/v1/users", gw.url)).await;
    assert!(!users.as_array().unwrap().iter().any(|u| u["name"] == "new1"), "nothing of a bad roster is added");

    // The users routes: staff read the list, only admins change it.
    let tutor_link = format!("{}{}", gw.url, &rows[30][3][rows[30][3].find("/api/v1/auth/once").unwrap()..]);
    let (_, _, tutor_cookie) = redeem(&tutor_link).await;
    let tutor = with_cookie(&tutor_cookie.unwrap());
    assert_eq!(tutor.get(format!("{}/api/v1/users", gw.url)).send().await.unwrap().status(), 200);
    let s29 = client_with(&token_for(&dir, "s29"));
    assert_eq!(s29.get(format!("{}/api/v1/users", gw.url)).send().await.unwrap().status(), 403);
    let r = tutor.post(format!("{}/api/v1/users/s29/reset", gw.url)).header("origin", &gw.url).send().await.unwrap();
    assert_eq!(r.status(), 403, "an instructor does not reset accounts");
    let (s, l) = post(&gw.client(), &format!("{}/api/v1/users/s29/reset", gw.url), &json!(null)).await;
    assert_eq!(s, 201, "{l}");
    assert!(l["login_url"].as_str().unwrap().starts_with(&format!("{}/api/v1/auth/once?code=", gw.url)), "{l}");
    let (s, _) = get(&gw.client(), &format!("{}/api/v1/nope", gw.url)).await;
    assert_eq!(s, 404);
    assert_eq!(
        anonymous().get(format!("{}/api/v1/nope", gw.url)).send().await.unwrap().status(),
        404,
        "404 before 401"
    );
    assert!(gw.stop().success());
}

/// Every command but `serve` refuses a directory without a gateway database, naming it,
/// and leaves nothing behind.
#[test]
fn commands_refuse_a_data_directory_without_a_database() {
    let dir = temp_dir("accounts-empty");
    let d = dir.to_str().unwrap();
    for args in [
        vec!["user", "list", "--data-dir", d],
        vec!["user", "add", "ada", "--role", "student", "--data-dir", d],
        vec!["token", "create", "--user", "admin", "--data-dir", d],
        vec!["prune", "--older-than-days", "30", "--data-dir", d],
        vec!["verify", "1", "--data-dir", d],
    ] {
        let out = rig_gateway(&args, None);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}");
        assert!(err.contains(&format!("no gateway database in {d}")) && err.contains("--data-dir"), "{args:?}: {err}");
    }
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0, "no database or reserve file made");
    // Asked for, it is made (a class added before the first start).
    let out = rig_gateway(&["user", "add", "ada", "--role", "student", "--init", "--data-dir", d], None);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(dir.join("gateway.sqlite").is_file());
}

/// The shipped example configuration: printed by `config example`, valid for `config
/// check`, named section by section in `serve --help`, and served as it is.
#[test]
fn the_example_config_is_shipped_checked_and_served() {
    let shipped =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/gateway.example.toml")).unwrap();
    let out = rig_gateway(&["config", "example"], None);
    assert_eq!(String::from_utf8_lossy(&out.stdout), shipped);
    let dir = temp_dir("accounts-config");
    let f = dir.join("gateway.toml");
    std::fs::write(&f, &shipped).unwrap();
    let out = rig_gateway(&["config", "check", "--config", f.to_str().unwrap()], None);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::write(&f, "public_url = \"https://x/rig\"\n").unwrap();
    let out = rig_gateway(&["config", "check", "--config", f.to_str().unwrap()], None);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("public_url"));
    let help = String::from_utf8_lossy(&rig_gateway(&["serve", "--help"], None).stdout).to_string();
    for s in [
        "[[rigs]]",
        "[limits]",
        "[storage]",
        "[bookings]",
        "[quotas]",
        "[fleet]",
        "[zenoh_security]",
        "[http]",
        "public_url",
    ] {
        assert!(help.contains(s), "serve --help names {s}");
    }
    std::fs::write(&f, &shipped).unwrap();
    let gw = Gateway::start_with(&dir.join("data"), &["--config", f.to_str().unwrap()]);
    let (s, rigs) =
        tokio::runtime::Runtime::new().unwrap().block_on(get(&gw.client(), &format!("{}/api/v1/rigs", gw.url)));
    assert_eq!(s, 200);
    assert_eq!(rigs[0]["id"], "sim");
    assert!(gw.stop().success());
}

//! Classes against real counterparts: an LTI 1.3 platform made of the published
//! `lti1p3platform` library (tests/lti/platform.py) launches the gateway, places an assignment
//! by Deep Linking, lends its roster and receives a grade; the refusals an attacker's launch
//! meets; a course's own booking policy and rigs; the university's OpenID provider
//! (`oidc-provider-mock` from PyPI) signing a student in through Chromium.

use std::process::Command;

use serde_json::{json, Value};

use crate::common::*;

#[tokio::test(flavor = "multi_thread")]
async fn an_lms_launches_places_an_assignment_lends_its_roster_and_receives_the_grade() {
    let dir = temp_dir("classes-lti");
    let gw = Gateway::start(&dir);
    let out = Command::new(venv_python())
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/lti/platform.py"))
        .args([&gw.url, &gw.token])
        .output()
        .expect("python (./test.sh makes the .venv)");
    assert!(out.status.success(), "the platform: {}", String::from_utf8_lossy(&out.stderr));
    let r: Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(r["register"], 201);
    assert_eq!(r["tool"]["jwks_url"], format!("{}/api/v1/lti/jwks", gw.url));

    // The instructor's launch signs them in as an instructor of the LMS course, made here.
    let course = r["course"].as_i64().unwrap();
    assert_eq!(r["instructor_launch"], json!([303, format!("/courses/{course}")]));
    // A student of the lab: the LMS's role is the course's (below), not the whole gateway's.
    assert_eq!(r["instructor_me"], json!(["iris", "student"]));
    assert_eq!(r["assignment_create"], 201);
    let aid = r["assignment"].as_i64().unwrap();

    // Deep Linking: the platform checked the tool's signed answer against the tool's keys
    // and made a link with its gradebook column.
    assert_eq!(r["deep_link_return"], 200);
    let placed = &r["placed"][0];
    assert_eq!(placed["type"], "ltiResourceLink");
    assert_eq!(placed["custom"]["assignment"], aid.to_string());
    assert_eq!(placed["lineItem"]["scoreMaximum"], 100.0);
    let csp = r["deep_link_csp"].as_str().unwrap();
    assert!(csp.contains("form-action http://127.0.0.1:") && csp.contains("script-src 'nonce-"), "{csp}");

    // The roster (Names and Role Provisioning): the active members, not the inactive one.
    assert_eq!(r["roster"], json!([200, {"enrolled": 3, "removed": 0}]));
    let members: Vec<(String, String)> = r["members"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| (m["name"].as_str().unwrap().to_string(), m["role"].as_str().unwrap().to_string()))
        .collect();
    assert_eq!(
        members,
        [("ada".into(), "student".into()), ("bob".into(), "student".into()), ("iris".into(), "instructor".into())]
    );

    // Ada launches the placed link: to the assignment; a field it fixes stays fixed.
    assert_eq!(r["student_launch"], json!([303, format!("/assignments/{aid}")]));
    assert_eq!(r["student_me"], "ada");
    assert_eq!(r["fixed_field"][0], 422);
    assert!(
        r["fixed_field"][1]
            .as_str()
            .unwrap()
            .starts_with("payload: is the assignment's to set, not yours (you set: gains, seed)"),
        "{}",
        r["fixed_field"]
    );
    assert_eq!(r["easier_trajectory"][0], 422, "the task cannot be changed by what it leaves out");
    assert!(
        r["easier_trajectory"][1].as_str().unwrap().starts_with("trajectory: is the assignment's"),
        "{}",
        r["easier_trajectory"]
    );
    assert_eq!(r["run"], 202);

    // The grade the platform received is the score of the run's stored metrics.
    let run = r["run_id"].as_i64().unwrap();
    let c = gw.client();
    let (_, rec) = get(&c, &format!("{}/api/v1/experiments/{run}", gw.url)).await;
    assert_eq!(rec["status"], "succeeded", "{rec}");
    assert_eq!(rec["request"]["payload"]["mass_kg"], 0.1, "the assignment's payload was run");
    let m = &rec["metrics"];
    let want = if m["overshoot_pct"].as_f64().unwrap().abs() <= 50.0 { 60.0 } else { 0.0 }
        + if m["settling_time_s"].as_f64().is_some_and(|s| s <= 0.01) { 40.0 } else { 0.0 };
    let scores = r["scores"].as_array().unwrap();
    assert_eq!(scores.len(), 1, "one score posted: {scores:?}");
    let s = &scores[0];
    assert_eq!(
        (s["userId"].as_str(), s["scoreGiven"].as_f64(), s["scoreMaximum"].as_f64()),
        (Some("stu-1"), Some(want), Some(100.0))
    );
    assert_eq!(
        (s["activityProgress"].as_str(), s["gradingProgress"].as_str()),
        (Some("Completed"), Some("FullyGraded"))
    );
    assert_eq!(s["content_type"], "application/vnd.ims.lis.v1.score+json");
    assert!(s["comment"].as_str().unwrap().contains(&format!("run {run}")));
    assert!(
        r["service_refusals"].as_array().unwrap().is_empty(),
        "the platform took every token: {}",
        r["service_refusals"]
    );

    // The student sees their run and score; the instructor the class's; the student not the class's.
    let mine = &r["student_view"];
    assert_eq!((mine["my_role"].as_str(), mine["my_best"].as_f64()), (Some("student"), Some(want)));
    assert!(mine["my_runs"][0]["posted_at"].is_string(), "{}", mine["my_runs"][0]);
    let standings = r["class_scores"]["standings"].as_array().unwrap();
    assert_eq!(standings.len(), 2);
    assert_eq!((standings[0]["user"].as_str(), standings[0]["best"].as_f64()), (Some("ada"), Some(want)));
    assert_eq!((standings[1]["user"].as_str(), standings[1]["runs"].as_u64()), (Some("bob"), Some(0)));
    assert_eq!(r["student_reads_scores"], 403);
    // The course's instructor reads the run made for it (read-only), not the student's others.
    assert_eq!((r["instructor_reads_run"].as_u64(), r["instructor_reads_private"].as_u64()), (Some(200), Some(403)));
    assert_eq!(r["instructor_deletes_run"], 403);

    // Refusals: each names its check.
    let f = &r["refusals"];
    assert_eq!(f["replayed_same_state"], 401);
    for (case, code, says) in [
        ("wrong_signature", 401, "signature does not match"),
        ("wrong_audience", 401, "another audience"),
        ("expired", 401, "expired"),
        ("unknown_deployment", 403, "d-unknown"),
        ("replayed_other_nonce", 401, "nonce"),
        ("unknown_issuer", 403, "no LMS is registered"),
    ] {
        assert_eq!(f[case][0], code, "{case}: {}", f[case]);
        assert!(f[case][1].as_str().unwrap().contains(says), "{case}: {}", f[case]);
    }
    assert_eq!(f["good_crafted"], 303, "the same crafted launch with nothing wrong is taken (the checks can tell)");
    assert_eq!(f["unknown_deployment_login"], 403);
    for case in ["cross_course_read", "cross_course_run", "cross_course_members", "student_places_assignment"] {
        assert_eq!(f[case], 403, "{case}");
    }

    // A flood of made-up launches from one address: 429 past 300 a minute, and at most 10
    // refusals a minute audited, so noise cannot push the audit log's entries out.
    let anon = anonymous();
    let mut statuses = std::collections::BTreeMap::new();
    for _ in 0..320 {
        let s = anon
            .post(format!("{}/api/v1/lti/launch", gw.url))
            .form(&[("id_token", "x"), ("state", "y")])
            .send()
            .await
            .unwrap();
        *statuses.entry(s.status().as_u16()).or_insert(0) += 1;
    }
    assert!(statuses.get(&429).is_some_and(|n| *n >= 20) && statuses.contains_key(&401), "{statuses:?}");

    // Audited: the launches and the refusals.
    let (_, audit) = get(&c, &format!("{}/api/v1/audit?limit=1000", gw.url)).await;
    let actions: Vec<&str> = audit.as_array().unwrap().iter().filter_map(|a| a["action"].as_str()).collect();
    for a in [
        "lti.platform-add",
        "lti.launch",
        "lti.launch-refused",
        "lti.deep-link",
        "course.roster-sync",
        "assignment.create",
        "grade.post",
    ] {
        assert!(actions.contains(&a), "{a} in the audit log");
    }
    let refused = actions.iter().filter(|a| **a == "lti.launch-refused").count();
    assert!(refused <= 20, "{refused} refusals audited after a flood of 320");
    gw.stop();
}

#[tokio::test(flavor = "multi_thread")]
async fn a_course_books_its_own_rigs_by_its_own_policy() {
    let dir = temp_dir("classes-policy");
    std::fs::write(
        dir.join("gw.toml"),
        "[[rigs]]\nid = \"sim\"\nkind = \"sim\"\n\n[[rigs]]\nid = \"sim2\"\nkind = \"sim\"\n",
    )
    .unwrap();
    let cfg = dir.join("gw.toml").display().to_string();
    let gw = Gateway::start_with(&dir, &["--config", &cfg]);
    for (u, role) in [("ian", "instructor"), ("sue", "student"), ("tom", "student")] {
        user_add(&dir, u, role);
    }
    let (ian, sue, tom) = (
        client_with(&token_for(&dir, "ian")),
        client_with(&token_for(&dir, "sue")),
        client_with(&token_for(&dir, "tom")),
    );
    let u = |p: &str| format!("{}{p}", gw.url);
    let (s, c) = post(
        &ian,
        &u("/api/v1/courses"),
        &json!({"title": "Lab A", "rigs": ["sim"], "policy": {"max_slot_s": 600, "max_per_week": 1}}),
    )
    .await;
    assert_eq!(s, 201, "{c}");
    let id = c["id"].as_i64().unwrap();
    let (s, e) = post(&ian, &u("/api/v1/courses"), &json!({"title": "Bad", "policy": {"max_slot_s": 0}})).await;
    assert_eq!((s, e["detail"].as_str().unwrap().starts_with("policy.max_slot_s")), (422, true), "{e}");
    let r = ian
        .put(u(&format!("/api/v1/courses/{id}/members/sue")))
        .json(&json!({"role": "student"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    let t0 = jiff::Timestamp::now() + jiff::SignedDuration::from_hours(24);
    let slot = |rig: &str, start_h: i64, mins: i64| {
        let a = t0 + jiff::SignedDuration::from_hours(start_h);
        json!({"rig": rig, "start": a.to_string(), "end": (a + jiff::SignedDuration::from_mins(mins)).to_string()})
    };
    // Sue follows the course: 10 minutes at most, one slot a week, its rig alone.
    let (s, e) = post(&sue, &u("/api/v1/bookings"), &slot("sim", 0, 20)).await;
    assert_eq!(s, 422, "{e}");
    assert!(e["detail"].as_str().unwrap().contains("10 min"), "{e}");
    let (s, e) = post(&sue, &u("/api/v1/bookings"), &slot("sim2", 0, 10)).await;
    assert_eq!(s, 422);
    assert!(e["detail"].as_str().unwrap().starts_with("rig: course"), "{e}");
    let (s, b) = post(&sue, &u("/api/v1/bookings"), &slot("sim", 0, 10)).await;
    assert_eq!(s, 201, "{b}");
    let (s, e) = post(&sue, &u("/api/v1/bookings"), &slot("sim", 1, 10)).await;
    assert_eq!(s, 422, "a second slot the same week: {e}");
    // Extending past the course's longest slot is refused too.
    let end = t0 + jiff::SignedDuration::from_mins(30);
    let r = sue
        .post(u(&format!("/api/v1/bookings/{}/extend", b["id"])))
        .json(&json!({"end": end.to_string()}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 422);
    // Tom, in no course, has the gateway's policy (2 h slots, any rig).
    let (s, e) = post(&tom, &u("/api/v1/bookings"), &slot("sim2", 2, 60)).await;
    assert_eq!(s, 201, "{e}");
    // Tom is not in Lab A: he sees nothing of it; Sue sees it, not its members.
    assert_eq!(get(&tom, &u(&format!("/api/v1/courses/{id}"))).await.0, 403);
    assert_eq!(get(&tom, &u("/api/v1/courses")).await.1, json!([]));
    assert_eq!(get(&sue, &u(&format!("/api/v1/courses/{id}"))).await.1["my_role"], "student");
    assert_eq!(get(&sue, &u(&format!("/api/v1/courses/{id}/members"))).await.0, 403);
    assert_eq!(get(&sue, &u("/api/v1/courses/999")).await.0, 404);
    gw.stop();
}

fn chromium() -> String {
    let path = std::env::var("RIG_GATEWAY_TEST_CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    assert!(std::path::Path::new(&path).exists(), "no {path}: run ./test.sh, which installs Debian's chromium");
    path
}

/// oidc-provider-mock on a free loopback port, with two users: a student and a member of
/// the `staff` group.
struct Provider(std::process::Child, String);

impl Drop for Provider {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

async fn provider() -> Provider {
    let port = free_port();
    let bin = std::path::Path::new(&venv_python()).with_file_name("oidc-provider-mock");
    let child = Command::new(bin)
        .args(["--host", "127.0.0.1", "--port", &port.to_string(), "--require-nonce", "true"])
        .args([
            "--user-claims",
            r#"{"sub": "ada", "email": "ada@uni.example", "preferred_username": "ada", "groups": ["students"]}"#,
        ])
        .args([
            "--user-claims",
            r#"{"sub": "prof", "email": "prof@uni.example", "preferred_username": "prof", "groups": ["staff"]}"#,
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("oidc-provider-mock (./test.sh puts it in the .venv)");
    let url = format!("http://127.0.0.1:{port}");
    let c = anonymous();
    let d = format!("{url}/.well-known/openid-configuration");
    poll("the OpenID provider answers", 60, || async { c.get(&d).send().await.ok().filter(|r| r.status() == 200) })
        .await;
    Provider(child, url)
}

#[tokio::test(flavor = "multi_thread")]
async fn students_sign_in_with_the_universitys_provider_in_chromium_and_passwords_are_off() {
    let idp = provider().await;
    let dir = temp_dir("classes-sso");
    std::fs::write(
        dir.join("gw.toml"),
        format!(
            "[sso]\nissuer = \"{}\"\nclient_id = \"rig-gateway\"\nclient_secret = \"s3cret\"\nname = \"University login\"\n\
             role_claim = \"groups\"\ninstructor_values = [\"staff\"]\npassword_login = false\n",
            idp.1
        ),
    )
    .unwrap();
    let cfg = dir.join("gw.toml").display().to_string();
    let gw = Gateway::start_with(&dir, &["--config", &cfg]);
    let c = anonymous();
    let u = |p: &str| format!("{}{p}", gw.url);
    let (_, m) = get(&c, &u("/api/v1/auth/methods")).await;
    assert_eq!(
        m,
        json!({"password": false, "sso": {"name": "University login", "login_url": "/api/v1/auth/sso/login"}})
    );
    // Password login is off (API tokens still work: the admin's below).
    let (s, e) = post(&c, &u("/api/v1/auth/login"), &json!({"username": "admin", "password": "whatever1"})).await;
    assert_eq!(s, 403, "{e}");

    let out = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("sso");
    let run = tokio::process::Command::new(venv_python())
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/browser/sso.py"))
        .args(["--base", &gw.url, "--chromium", &chromium(), "--user", "ada", "--user", "prof"])
        .arg("--out")
        .arg(&out)
        .output()
        .await
        .expect("run the browser script");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "sso script failed:\n{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    let seen: Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(seen["password_form"], 0, "no password form when password login is off");
    assert_eq!(seen["ada"], "ada (student)");
    assert_eq!(seen["prof"], "prof (instructor)", "the groups claim names the role");
    assert_eq!(seen["console_errors"], json!([]));
    // The dashboard's course: the score the student saw is the one stored.
    let asg = seen["assignment"].as_i64().unwrap();
    let (_, sc) = get(&gw.client(), &u(&format!("/api/v1/assignments/{asg}/scores"))).await;
    let best = sc["standings"][0]["best"].as_f64().expect("ada has a score");
    assert_eq!(sc["standings"][0]["user"], "ada");
    assert_eq!(seen["student_score"].as_str().unwrap(), format!("{best:.1}"));
    assert!(seen["class_row"].as_str().unwrap().contains(&format!("{best:.1} / 100.0")), "{}", seen["class_row"]);

    // The accounts were made at the first sign-in, with no password, from the provider's claims.
    let admin = gw.client();
    let (_, users) = get(&admin, &u("/api/v1/users")).await;
    let names: Vec<&str> = users.as_array().unwrap().iter().filter_map(|u| u["name"].as_str()).collect();
    assert!(names.contains(&"ada") && names.contains(&"prof"), "{users}");

    // A callback nobody began, or with the code of another browser's login, is refused.
    let (s, e) = get(&c, &u("/api/v1/auth/sso/callback?code=x&state=forged")).await;
    assert_eq!(s, 401, "{e}");
    let manual = reqwest::Client::builder().redirect(reqwest::redirect::Policy::none()).build().unwrap();
    let begin = manual.get(u("/api/v1/auth/sso/login")).send().await.unwrap();
    assert_eq!(begin.status(), 302);
    let to = begin.headers()["location"].to_str().unwrap().to_string();
    assert!(to.contains("code_challenge_method=S256") && to.contains("nonce="), "{to}");
    let state = to.split("state=").nth(1).unwrap().split('&').next().unwrap().to_string();
    // Without the binding cookie of the browser that began it:
    let (s, e) = get(&c, &u(&format!("/api/v1/auth/sso/callback?code=x&state={state}"))).await;
    assert_eq!(s, 401);
    assert!(e["detail"].as_str().unwrap().contains("another browser"), "{e}");
    let (_, audit) = get(&admin, &u("/api/v1/audit?limit=200")).await;
    let actions: Vec<&str> = audit.as_array().unwrap().iter().filter_map(|a| a["action"].as_str()).collect();
    assert!(actions.contains(&"sso.login") && actions.contains(&"sso.login-refused"), "{actions:?}");
    gw.stop();
}

//! The HTTP layer through `app(state)` with `oneshot`: no socket, a real gateway behind it
//! (store, rig, jobs). Each test is a contract the binary's tests also rely on, checked here
//! in milliseconds.

use axum::http::StatusCode;
use serde_json::{json, Value};

use crate::testing::{call, gateway, get, post};

#[tokio::test(flavor = "multi_thread")]
async fn health_is_anonymous_and_the_api_is_not() {
    let gw = gateway("http-anon").await;
    let (s, _, body) = call(&gw.state, get("/api/v1/health", None)).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(body["live"], true);
    let (s, ctype, body) = call(&gw.state, get("/api/v1/experiments", None)).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    assert_eq!(ctype, "application/problem+json");
    assert_eq!(body["status"], 401);
    let (s, _, _) = call(&gw.state, get("/api/v1/experiments", Some("rgw_not-a-token"))).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
}

#[tokio::test(flavor = "multi_thread")]
async fn bad_fields_are_422_naming_the_field_and_nothing_is_stored() {
    let gw = gateway("http-422").await;
    for (body, field) in [
        (json!({"rig": "sim", "duration_s": -1.0}), "duration_s"),
        (json!({"rig": "nowhere"}), "rig"),
        (json!({"rig": "sim", "gains": {"alpha": 5.0}}), "gains.alpha"),
        (json!({"rig": "sim", "colour": "red"}), "colour"),
    ] {
        let (s, ctype, p) = call(&gw.state, post("/api/v1/experiments", &gw.admin, body.clone())).await;
        assert_eq!((s, ctype.as_str()), (StatusCode::UNPROCESSABLE_ENTITY, "application/problem+json"), "{body}");
        assert!(p["detail"].as_str().unwrap_or("").contains(field), "{body}: {p}");
    }
    let (s, _, page) = call(&gw.state, get("/api/v1/experiments", Some(&gw.admin))).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(page["items"].as_array().map(Vec::len), Some(0), "a refused request left a record");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_submission_is_202_then_readable_by_its_owner_only() {
    let gw = gateway("http-202").await;
    let (s, _, a) =
        call(&gw.state, post("/api/v1/experiments", &gw.student, json!({"rig": "sim", "duration_s": 0.1}))).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{a}");
    let id = a["id"].as_i64().expect("id");
    assert_eq!(a["derived"]["from_eq14"], true);
    let (s, _, v) = call(&gw.state, get(&format!("/api/v1/experiments/{id}"), Some(&gw.student))).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["owner"], "ana");
    assert_eq!(v["request"]["pacing"], "batch");
    // Another student is refused; staff see it.
    gw.state.accounts().add_user("ben", crate::auth::Role::Student, "ben-password-1").await.expect("user");
    let ben = gw.state.accounts().create_token("ben", crate::auth::Scopes::all(), None).await.expect("token");
    let (s, _, _) = call(&gw.state, get(&format!("/api/v1/experiments/{id}"), Some(&ben))).await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    let (s, _, _) = call(&gw.state, get(&format!("/api/v1/experiments/{id}"), Some(&gw.admin))).await;
    assert_eq!(s, StatusCode::OK);
}

/// Every list filters time with `from`/`to`; the experiments list still takes its older
/// names `since`/`until` (given both, both bounds hold), and an error names the parameter the
/// client sent.
#[tokio::test(flavor = "multi_thread")]
async fn time_filters_are_from_and_to_with_the_old_names_as_aliases() {
    let gw = gateway("http-filters").await;
    let t = Some(gw.admin.as_str());
    for (q, field) in [("from=2026-13-01", "from"), ("since=2026-13-01", "since"), ("until=x", "until"), ("to=x", "to")]
    {
        let (s, _, p) = call(&gw.state, get(&format!("/api/v1/experiments?{q}"), t)).await;
        assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{q}");
        assert_eq!(p["field"], field, "{q}: {p}");
    }
    let (s, _, _) =
        call(&gw.state, post("/api/v1/experiments", &gw.admin, json!({"rig": "sim", "duration_s": 0.01}))).await;
    assert_eq!(s, StatusCode::ACCEPTED);
    let count = |v: &Value| v["items"].as_array().map(Vec::len);
    let (_, _, page) = call(&gw.state, get("/api/v1/experiments?from=2999-01-01", t)).await;
    assert_eq!(count(&page), Some(0));
    let (_, _, page) = call(&gw.state, get("/api/v1/experiments?since=2000-01-01&to=2999-01-01", t)).await;
    assert_eq!(count(&page), Some(1));
    // Both names of a bound: both hold.
    let (_, _, page) = call(&gw.state, get("/api/v1/experiments?from=2000-01-01&since=2999-01-01", t)).await;
    assert_eq!(count(&page), Some(0));
    let (_, _, page) = call(&gw.state, get("/api/v1/experiments?to=2999-01-01&until=2000-01-01", t)).await;
    assert_eq!(count(&page), Some(0));
}

/// Each default is stated once: the OpenAPI document reads the same function the handlers
/// fill a missing field with.
#[tokio::test(flavor = "multi_thread")]
async fn the_documented_defaults_are_the_ones_applied() {
    let gw = gateway("http-defaults").await;
    let (s, _, doc) = call(&gw.state, get("/api/v1/openapi.json", None)).await;
    assert_eq!(s, StatusCode::OK);
    let schemas = &doc["components"]["schemas"];
    let d = crate::dto::defaults::tune_points();
    assert_eq!(schemas["TuneRequest"]["properties"]["points"]["default"], json!(d));
    assert_eq!(schemas["GainsDto"]["properties"]["kc"]["default"], json!(crate::dto::GainsDto::default().kc));
    assert_eq!(
        schemas["StabilityRequest"]["properties"]["points"]["default"],
        json!(crate::dto::defaults::stability_points())
    );
    // The trajectory preview fills its points with the documented default.
    let (s, _, p) = call(&gw.state, post("/api/v1/analysis/trajectory", &gw.admin, json!({}))).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(p["t"].as_array().map(Vec::len), Some(crate::dto::defaults::preview_points() as usize));
}

#[tokio::test(flavor = "multi_thread")]
async fn every_documented_route_names_its_scope() {
    let gw = gateway("http-scopes").await;
    let (s, _, doc) = call(&gw.state, get("/api/v1/openapi.json", None)).await;
    assert_eq!(s, StatusCode::OK);
    let mut documented = std::collections::BTreeSet::new();
    for (path, item) in doc["paths"].as_object().expect("paths") {
        for method in item.as_object().expect("item").keys() {
            documented.insert(format!("{} {path}", method.to_uppercase()));
        }
    }
    // Anyone may call these (authentication lets them through; `authn::ANONYMOUS`).
    for open in [
        "GET /api/v1/health",
        "GET /api/v1/auth/once",
        "POST /api/v1/auth/login",
        "GET /api/v1/auth/methods",
        "GET /api/v1/auth/sso/login",
        "GET /api/v1/auth/sso/callback",
        "GET /api/v1/lti/jwks",
        "GET /api/v1/lti/login",
        "POST /api/v1/lti/login",
        "POST /api/v1/lti/launch",
    ] {
        assert!(documented.remove(open), "{open}");
    }
    let named: std::collections::BTreeSet<String> =
        crate::http::access::ROUTES.iter().map(|(m, p, _)| format!("{m} {p}")).collect();
    assert_eq!(documented, named, "every authenticated route, and only those, in access::ROUTES");
}

//! The OpenAPI document, generated from the routes themselves (utoipa-axum collects every
//! handler's `#[utoipa::path]` as it is routed, so the document cannot drift from the
//! router). Served at `/api/v1/openapi.json`, with the configured rig ids filled in as the
//! enum of every `rig` field and path parameter.

use utoipa::OpenApi;

use super::error::Problem;

#[derive(Debug, OpenApi)]
#[openapi(
    info(
        title = "rig-gateway",
        description = "Remote experiments on a single-link flexible arm: the paper's IRC controller at 500 Hz, \
            simulated or real. Every error is RFC 9457 application/problem+json; validation errors name the field \
            (`field`) and the allowed range. Live telemetry: WebSocket /api/v1/ws and Zenoh (see TELEMETRY.md)."
    ),
    tags(
        (name = "experiments", description = "Experiments as jobs: submit, follow, cancel, export"),
        (name = "analysis", description = "The arm's model and a design's stability and frequency response"),
        (name = "rigs", description = "The rigs: state, lease, queue, e-stop, faults, payload"),
        (name = "bookings", description = "Booked slots on a rig, maintenance blocks, the calendar feed"),
        (name = "live", description = "Live telemetry"),
        (name = "service", description = "Health and metrics"),
        (name = "auth", description = "Login, sessions, who am I, your password, the audit log"),
        (name = "users", description = "The class list for staff; accounts for admins: add, reset, disable, remove"),
        (name = "classes", description = "Courses, their members and booking policy; assignments graded from a run's metrics"),
        (name = "lti", description = "The gateway as an LTI 1.3 tool: login, launch, keys, Deep Linking, the registered LMSs")
    ),
    components(schemas(Problem, crate::live::wire::Signals))
)]
pub struct ApiDoc;

/// The document as JSON, with the rig ids as enums.
pub fn document(api: utoipa::openapi::OpenApi, rigs: &[String]) -> serde_json::Value {
    let mut doc = serde_json::to_value(&api).unwrap_or_default();
    let ids: Vec<serde_json::Value> = rigs.iter().map(|r| serde_json::Value::String(r.clone())).collect();
    for schema in ["ExperimentRequest", "BookingRequest", "IdentificationDesignRequest"] {
        if let Some(rig) = doc.pointer_mut(&format!("/components/schemas/{schema}/properties/rig")) {
            rig["enum"] = serde_json::Value::Array(ids.clone());
        }
    }
    // Each bound of the payload range is a payload mass.
    if let Some(items) = doc.pointer_mut("/components/schemas/StabilityRequest/properties/payload_range_kg/items") {
        items["minimum"] = 0.0.into();
        items["maximum"] = rt_core::params::MAX_PAYLOAD_KG.into();
    }
    secure(&mut doc);
    if let Some(paths) = doc.get_mut("paths").and_then(|p| p.as_object_mut()) {
        for (path, item) in paths.iter_mut() {
            let rig_path = path.starts_with("/api/v1/rigs/{id}");
            for op in item.as_object_mut().into_iter().flat_map(|o| o.values_mut()) {
                for p in op.get_mut("parameters").and_then(|p| p.as_array_mut()).into_iter().flatten() {
                    // Bookings are for configured rigs; the experiment list also finds
                    // records of rigs no longer configured.
                    let in_query = path == "/api/v1/bookings" && p["in"] == "query" && p["name"] == "rig";
                    if (rig_path && p["name"] == "id") || in_query {
                        p["schema"]["enum"] = serde_json::Value::Array(ids.clone());
                    }
                    // Optional, but a number when sent (utoipa would also allow null).
                    if p["name"] == "Lease-Epoch" {
                        p["schema"] = serde_json::json!({"type": "integer", "format": "int64", "minimum": 0});
                    }
                }
            }
        }
    }
    doc
}

/// Declares the two credentials (a bearer token, the session cookie) for every operation but
/// the anonymous ones, with their 401 and 403 answers.
fn secure(doc: &mut serde_json::Value) {
    use serde_json::json;
    let problem = json!({"application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}});
    doc["components"]["securitySchemes"] = json!({
        "bearer": {"type": "http", "scheme": "bearer",
            "description": "An API token: rig-gateway token create --user NAME"},
        "session": {"type": "apiKey", "in": "cookie", "name": crate::http::authn::COOKIE,
            "description": "The browser's session, from POST /api/v1/auth/login"}
    });
    doc["security"] = json!([{"bearer": []}, {"session": []}]);
    let Some(paths) = doc.get_mut("paths").and_then(|p| p.as_object_mut()) else { return };
    for (path, item) in paths.iter_mut() {
        let anonymous = crate::http::authn::ANONYMOUS.contains(&path.as_str());
        for (method, op) in item.as_object_mut().into_iter().flatten() {
            if !["get", "post", "put", "delete", "patch"].contains(&method.as_str()) {
                continue;
            }
            if anonymous {
                op["security"] = json!([]);
                continue;
            }
            let r = &mut op["responses"];
            if r.get("401").is_none() {
                r["401"] = json!({"description": "No credential, or a bad one (expired, revoked, a disabled user)",
                    "content": problem.clone()});
            }
            if r.get("403").is_none() {
                r["403"] = json!({"description": "The caller's role, scopes or ownership do not allow it",
                    "content": problem.clone()});
            }
        }
    }
}

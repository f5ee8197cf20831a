//! Every error answer is problem+json, including the ones axum makes itself (404 for an
//! unknown path, 405 with its `Allow` header, 413 from the body limit, 400 from a failed
//! WebSocket upgrade): this middleware rewrites any error response that is not problem+json
//! yet, keeping its status and headers. A JSON body a handler chose on purpose (the health
//! report with its 503) is left as it is, and so is the dashboard's page for an address that
//! is no page (HTML with its 404, for a browser: `web::fallback`).

use axum::body::Body;
use axum::http::header::{ALLOW, CONTENT_LENGTH, CONTENT_TYPE};
use axum::http::HeaderValue;
use axum::response::Response;

use super::error::{Problem, PROBLEM_JSON};

/// The largest plain-text error body read to become `detail`.
const MAX_DETAIL: usize = 4096;

pub(super) async fn problem_json(res: Response) -> Response {
    let status = res.status();
    let is_json = res.headers().get(CONTENT_TYPE).and_then(|v| v.to_str().ok()).is_some_and(|v| {
        v.starts_with(PROBLEM_JSON) || v.starts_with("application/json") || v.starts_with("text/html")
    });
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return res;
    }
    let (mut parts, body) = res.into_parts();
    let text = axum::body::to_bytes(body, MAX_DETAIL).await.unwrap_or_default();
    let text = String::from_utf8_lossy(&text).trim().to_string();
    let detail = match status.as_u16() {
        404 => "no such route (the API is described at /api/v1/openapi.json)".to_string(),
        405 => match parts.headers.get(ALLOW).and_then(|v| v.to_str().ok()) {
            Some(allow) => format!("this route does not take that method; it takes: {allow}"),
            None => "this route does not take that method (the Allow header lists the ones it takes)".to_string(),
        },
        413 => "the request body is larger than the gateway accepts".to_string(),
        _ if !text.is_empty() => text,
        _ => status.canonical_reason().unwrap_or("error").to_string(),
    };
    let slug = match status.as_u16() {
        400 => "bad-request",
        404 => "not-found",
        405 => "method-not-allowed",
        413 => "payload-too-large",
        415 => "unsupported-media-type",
        426 => "upgrade-required",
        s if s >= 500 => "internal",
        _ => "error",
    };
    let p = Problem {
        kind: format!("https://rig-gateway.invalid/problems/{slug}"),
        title: status.canonical_reason().unwrap_or("error").to_string(),
        status: status.as_u16(),
        detail,
        field: None,
    };
    let bytes = serde_json::to_vec(&p).unwrap_or_default();
    parts.headers.insert(CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
    parts.headers.insert(CONTENT_LENGTH, HeaderValue::from(bytes.len()));
    Response::from_parts(parts, Body::from(bytes))
}

//! The dashboard: the files of `web-ui/` embedded in the binary (one file to deploy, and
//! the pages always match the API they call), served under `/assets/`, with `index.html` at
//! every page address of the dashboard (README, "Dashboard") so a bookmark or a reload of
//! `/experiments/42` works. The pages are public (they hold no data: everything they show
//! comes from the API, which authenticates); the API keeps its own rules.
//!
//! Caching: the vendored library's folder carries its version, so it is `immutable` for a
//! year; our own files and `index.html` are `no-cache` with an `ETag` (a reload costs a 304
//! each, and a new binary's pages are never mixed with an old one's). Text is gzipped when
//! the browser asks for it.

use axum::extract::Path;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use rust_embed::Embed;

use super::error::ApiError;
use crate::state::AppState;

#[derive(Embed)]
#[folder = "../web-ui/"]
struct Assets;

/// The dashboard's page addresses: each serves `index.html`, whose router draws the page.
pub const PAGES: [&str; 18] = [
    "/",
    "/login",
    "/live/{rig}",
    "/experiments",
    "/experiments/new",
    "/experiments/{id}",
    "/compare",
    "/frf",
    "/bookings",
    "/monitor",
    "/users",
    "/account",
    "/api-docs",
    "/help",
    "/class",
    "/courses",
    "/courses/{id}",
    "/assignments/{id}",
];

/// The dashboard's routes, gzipped.
pub fn router() -> Router<AppState> {
    let mut r = Router::new().route("/assets/{*path}", get(asset));
    for p in PAGES {
        r = r.route(p, get(index));
    }
    r.layer(tower_http::compression::CompressionLayer::new().gzip(true).no_br().no_deflate().no_zstd())
}

async fn index(headers: HeaderMap) -> Response {
    serve("index.html", &headers)
}

async fn asset(Path(path): Path<String>, headers: HeaderMap) -> Response {
    serve(&path, &headers)
}

/// An address that is no route. A browser asking for a page outside `/api/` and `/assets/`
/// (a mistyped or old bookmark) gets the dashboard with status 404, whose router says "Not
/// found" with a link back; anything else gets the problem+json 404.
pub fn fallback(uri: &axum::http::Uri, headers: &HeaderMap) -> Response {
    let path = uri.path();
    let html = headers.get(header::ACCEPT).and_then(|v| v.to_str().ok()).is_some_and(|a| a.contains("text/html"));
    if html && !path.starts_with("/api/") && !path.starts_with("/assets/") && path != "/metrics" {
        let mut r = serve("index.html", &HeaderMap::new());
        *r.status_mut() = StatusCode::NOT_FOUND;
        r.headers_mut().insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
        return r;
    }
    ApiError::NotFound("no such route (see /api/v1/openapi.json)".into()).into_response()
}

fn serve(path: &str, headers: &HeaderMap) -> Response {
    let Some(file) = Assets::get(path) else {
        return ApiError::NotFound(format!("no such file in the dashboard: /assets/{path}")).into_response();
    };
    let hash = file.metadata.sha256_hash();
    let etag = format!("W/\"{}\"", hex::encode(&hash[..12]));
    let cache = if path.starts_with("vendor/") { "public, max-age=31536000, immutable" } else { "no-cache" };
    let etag_value = HeaderValue::from_str(&etag).unwrap_or(HeaderValue::from_static("W/\"0\""));
    let fresh = headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|t| t.trim() == etag || t.trim() == "*"));
    let common = [(header::ETAG, etag_value), (header::CACHE_CONTROL, HeaderValue::from_static(cache))];
    if fresh {
        return (StatusCode::NOT_MODIFIED, common).into_response();
    }
    let mime =
        HeaderValue::from_str(file.metadata.mimetype()).unwrap_or(HeaderValue::from_static("application/octet-stream"));
    (common, [(header::CONTENT_TYPE, mime)], file.data.into_owned()).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::Body;
    use axum::http::Request;
    use tower::ServiceExt;

    #[test]
    fn every_page_module_the_router_names_is_embedded() {
        let app = Assets::get("js/app.js").expect("app.js embedded");
        let src = std::str::from_utf8(&app.data).expect("utf-8");
        for name in [
            "rigs", "login", "live", "results", "new", "detail", "compare", "frf", "bookings", "monitor", "users",
            "account", "apidocs", "help", "class",
        ] {
            assert!(src.contains(&format!("'{name}']")), "app.js routes {name}");
            assert!(Assets::get(&format!("js/pages/{name}.js")).is_some(), "js/pages/{name}.js is embedded");
        }
        assert!(Assets::get("vendor/uplot-1.6.32/LICENSE").is_some(), "uPlot's licence ships with it");
    }

    #[tokio::test]
    async fn assets_have_types_etags_and_revalidate() {
        let r = Router::new().route("/assets/{*path}", get(asset));
        let res = r.clone().oneshot(Request::get("/assets/js/app.js").body(Body::empty()).unwrap()).await.unwrap();
        assert_eq!(res.status(), StatusCode::OK);
        assert_eq!(res.headers()[header::CONTENT_TYPE], "text/javascript");
        assert_eq!(res.headers()[header::CACHE_CONTROL], "no-cache");
        let etag = res.headers()[header::ETAG].clone();
        let res = r
            .clone()
            .oneshot(Request::get("/assets/js/app.js").header(header::IF_NONE_MATCH, etag).body(Body::empty()).unwrap())
            .await
            .unwrap();
        assert_eq!(res.status(), StatusCode::NOT_MODIFIED);
        let res = r
            .clone()
            .oneshot(Request::get("/assets/vendor/uplot-1.6.32/uPlot.iife.min.js").body(Body::empty()).unwrap())
            .await
            .unwrap();
        assert!(res.headers()[header::CACHE_CONTROL].to_str().unwrap().contains("immutable"));
        let res = r.oneshot(Request::get("/assets/nope.js").body(Body::empty()).unwrap()).await.unwrap();
        assert_eq!(res.status(), StatusCode::NOT_FOUND);
    }
}

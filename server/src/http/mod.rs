//! The HTTP API under `/api/v1`: one file per resource ([`experiments`], [`analysis`],
//! [`rigs`], [`health`], [`prometheus`], [`users`]), the extractors and error type every route shares
//! ([`extract`], [`error`], [`problems`]), and the OpenAPI document generated from the
//! routes ([`openapi`]). [`app`] is the whole router, testable with `oneshot`.

pub(crate) mod access;
pub(crate) mod analysis;
pub(crate) mod auth;
pub mod authn;
pub(crate) mod bookings;
pub(crate) mod camera;
pub(crate) mod capabilities;
pub(crate) mod client;
pub(crate) mod courses;
pub mod error;
pub(crate) mod experiments;
pub(crate) mod extract;
pub(crate) mod fleet;
pub(crate) mod headers;
pub(crate) mod health;
pub(crate) mod lti;
pub(crate) mod openapi;
mod problems;
pub(crate) mod prometheus;
pub(crate) mod records;
pub(crate) mod rigs;
pub(crate) mod serve;
pub(crate) mod sso;
pub(crate) mod storage;
#[cfg(test)]
mod tests;
pub(crate) mod users;
pub(crate) mod web;
pub(crate) mod ws;

use std::sync::Arc;

use axum::extract::DefaultBodyLimit;
use axum::routing::get;
use axum::{Json, Router};
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::state::AppState;

/// The router: every route, the OpenAPI document made from them, problem+json for every
/// error, the body limit and request tracing.
pub fn app(state: AppState) -> Router {
    let limit = state.config.max_body_bytes;
    let (router, api) = OpenApiRouter::with_openapi(openapi::ApiDoc::openapi())
        .routes(routes!(experiments::submit, experiments::list))
        .routes(routes!(experiments::get_one, experiments::delete))
        .routes(routes!(experiments::cancel))
        .routes(routes!(experiments::twin))
        .routes(routes!(experiments::frf))
        .routes(routes!(experiments::replay))
        .routes(routes!(experiments::samples))
        .routes(routes!(experiments::share))
        .routes(routes!(experiments::unshare))
        .routes(routes!(bookings::create, bookings::list))
        .routes(routes!(bookings::get_one, bookings::cancel))
        .routes(routes!(bookings::extend))
        .routes(routes!(bookings::session_samples))
        .routes(routes!(bookings::calendar))
        .routes(routes!(bookings::calendar_key))
        .routes(routes!(analysis::model))
        .routes(routes!(analysis::stability))
        .routes(routes!(analysis::frf_route))
        .routes(routes!(analysis::trajectory))
        .routes(routes!(analysis::identify))
        .routes(routes!(analysis::identification_design))
        .routes(routes!(analysis::tune))
        .routes(routes!(analysis::get_model))
        .routes(routes!(rigs::rigs))
        .routes(routes!(rigs::estop))
        .routes(routes!(rigs::clear_fault))
        .routes(routes!(rigs::set_payload))
        .routes(routes!(camera::stream))
        .routes(routes!(camera::frame))
        .routes(routes!(camera::video))
        .routes(routes!(camera::video_frame))
        .routes(routes!(health::health))
        .routes(routes!(storage::storage))
        .routes(routes!(prometheus::exposition))
        .routes(routes!(ws::handler))
        .routes(routes!(ws::foxglove))
        .routes(routes!(auth::login))
        .routes(routes!(auth::logout))
        .routes(routes!(auth::me))
        .routes(routes!(auth::once))
        .routes(routes!(auth::audit))
        .routes(routes!(users::password))
        .routes(routes!(users::list, users::add))
        .routes(routes!(users::patch, users::remove))
        .routes(routes!(users::reset))
        .routes(routes!(capabilities::mint))
        .routes(routes!(courses::list, courses::create))
        .routes(routes!(courses::get_one))
        .routes(routes!(courses::members))
        .routes(routes!(courses::enrol, courses::unenrol))
        .routes(routes!(courses::sync_roster))
        .routes(routes!(courses::create_assignment))
        .routes(routes!(courses::assignment))
        .routes(routes!(courses::submit_run))
        .routes(routes!(courses::scores))
        .routes(routes!(lti::jwks))
        .routes(routes!(lti::tool_config))
        .routes(routes!(lti::login_get, lti::login_post))
        .routes(routes!(lti::launch))
        .routes(routes!(lti::deep_link_page, lti::deep_link_answer))
        .routes(routes!(lti::platforms, lti::add_platform))
        .routes(routes!(lti::remove_platform))
        .routes(routes!(sso::methods))
        .routes(routes!(sso::login))
        .routes(routes!(sso::callback))
        .split_for_parts();
    let rigs: Vec<String> = {
        let mut v: Vec<String> = state.jobs.rigs().keys().cloned().collect();
        v.sort();
        v
    };
    let doc = Arc::new(openapi::document(api, &rigs));
    router
        .merge(web::router())
        .route("/api/v1/openapi.json", get(move || async move { Json(doc.as_ref().clone()) }))
        .fallback(|uri: axum::http::Uri, headers: axum::http::HeaderMap| async move { web::fallback(&uri, &headers) })
        // Inside authentication: each route's scope (`access::ROUTES`).
        .layer(axum::middleware::from_fn(access::scoped))
        .layer(axum::middleware::from_fn_with_state(state.clone(), crate::http::authn::authenticate))
        .layer(axum::middleware::map_response(problems::problem_json))
        .layer(DefaultBodyLimit::max(limit))
        .layer(axum::middleware::from_fn(headers::security))
        // Who the client is (a trusted proxy's forwarded headers), before anything asks.
        .layer(axum::middleware::from_fn_with_state(state.clone(), client::identify))
        .layer(tower::util::option_layer(headers::cors(&state.config.cors_origins)))
        // The span names the path, never the query (a calendar key, a login code).
        .layer(tower_http::trace::TraceLayer::new_for_http().make_span_with(
            |r: &axum::http::Request<_>| tracing::info_span!("http", method = %r.method(), path = %r.uri().path()),
        ))
        .with_state(state)
}

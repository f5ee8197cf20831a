//! rig-gateway: the HTTP face of the flexible-arm rig.
//!
//! # Layout
//!
//! Dependencies point one way, down this list (a module uses only those below it; the test
//! `invariants::modules_use_only_the_floors_below_them` checks it on the source):
//!
//! * `cli`: the command line (`serve` is [`run`]; `run`, `submit`, `backup`, `user` ...).
//! * [`app`] and [`run`] (this file), then `http`: the axum routes, one file per resource;
//!   the OpenAPI document generated from them; the one error type (`ApiError`,
//!   problem+json); the extractors and the access rules.
//! * `state`: [`AppState`], what every route shares; start-up and the two-step shutdown.
//! * `queryable`: stored records over Zenoh (the same view as HTTP).
//! * `jobs`: experiments as jobs, by stage: admission, batch runs, realtime runs, the lease
//!   loop, retention; the record's view.
//! * `rig`: a rig's loop thread and drain thread, driven only through `Rig`'s methods;
//!   `fleet`: this gateway among others on one Zenoh network.
//! * `live`: live telemetry: the per-rig hub, WebSocket and Foxglove sessions, Zenoh
//!   publishers, frame formats.
//! * `export` (CSV, JSON, MCAP), then `workflow` (FRF, identify, tune, replay) and
//!   `sample_schema` (the JSON Schemas of a sample message).
//! * `dto` (the wire types, one file per resource) and [`config`] (parsed once).
//! * `store` (SQLite: one writer task with group commit, reads on a pool, sample blocks),
//!   `auth` (accounts, tokens, sessions, the audit log), `booking` (slots, policy, iCalendar).
//! * `domain` (`Status`, `RunMode`) and `time`: the vocabulary everything shares.
//!
//! Modules are private to the crate; the binary, the tests and the benches use the surface
//! re-exported here. Each layer has its own typed error; `anyhow` is only in `main.rs`.
//! See ARCHITECTURE.md.

pub(crate) mod auth;
pub(crate) mod booking;
pub(crate) mod classes;
pub mod cli;
pub mod config;
pub(crate) mod domain;
pub(crate) mod dto;
pub(crate) mod export;
pub(crate) mod fleet;
pub(crate) mod http;
#[cfg(test)]
mod invariants;
pub(crate) mod jobs;
pub(crate) mod live;
pub(crate) mod lti;
pub(crate) mod queryable;
pub(crate) mod rig;
/// `main` keeps the gateway's threads off the loops' cores before its runtime starts.
pub use rig::affinity;
pub(crate) mod sample_schema;
pub(crate) mod state;
pub(crate) mod store;
#[cfg(test)]
mod testing;
pub(crate) mod time;
pub(crate) mod workflow;

use std::future::Future;

use tokio::net::TcpListener;

pub use http::app;
pub use state::AppState;

// The surface the tests and the benches use besides the binary's.
pub use auth::{Accounts, Role, Scopes};
pub use dto::MetricsDto;
pub use live::camera::jpeg::decode_rgb as jpeg_rgb;
pub use live::camera::jpeg::dimensions as jpeg_dimensions;
pub use live::camera::mjpeg::Parser as MjpegParser;
pub use live::camera::synthetic::read_stamp as read_camera_stamp;
pub use live::foxglove::protocol::parse_message_data;
pub use live::wire::{decode_binary, BinaryFrame};
pub use store::blocks::Digest as SamplesDigest;
pub use store::{NewExperiment, Store};

/// Kernel send buffer of every client connection. A fixed size turns off the kernel's
/// autotuning (up to 4 MB per socket): a viewer that stops reading holds at most this much
/// kernel memory before its frames start to drop (counted), and 1 000 viewers cannot pin
/// gigabytes. 128 KiB still streams a CSV export at loopback speed.
pub const SEND_BUFFER_BYTES: i32 = 128 * 1024;

fn tune(tcp: &mut tokio::net::TcpStream) {
    use std::os::fd::AsRawFd;
    let _ = tcp.set_nodelay(true);
    let v: libc::c_int = SEND_BUFFER_BYTES;
    // SAFETY: setsockopt on a valid socket fd with a pointer to a c_int of the given size.
    unsafe {
        libc::setsockopt(
            tcp.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_SNDBUF,
            (&v as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        );
    }
}

/// Serves `app` on `listener` until `shutdown` resolves, then shuts the gateway down safely:
/// first every rig's safe stop (running experiments recorded as aborted, long-polls
/// answered), then HTTP drains, then the rest. A pending `?wait=60` never delays the arm.
pub async fn run(
    listener: TcpListener,
    state: AppState,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    serve(listener, state, Box::pin(shutdown)).await
}

/// [`run`] for one kind of shutdown future, so that the HTTP server (axum, hyper) is
/// compiled once, here, and not again in every binary that calls `run` with its own future:
/// that was most of the `rig-gateway` binary's build time.
async fn serve(
    listener: TcpListener,
    state: AppState,
    shutdown: std::pin::Pin<Box<dyn Future<Output = ()> + Send + 'static>>,
) -> std::io::Result<()> {
    tokio::spawn(http::fleet::serve(state.clone()));
    let st = state.clone();
    let arm_first = async move {
        shutdown.await;
        tracing::info!("shutting down: stopping experiments safely");
        st.stop_rigs().await;
    };
    let conns = std::sync::Arc::new(http::serve::Connections::default());
    let router = app(state.clone()).layer(axum::Extension(conns.clone()));
    http::serve::serve(listener, router, state.config.http.clone(), conns, tune, Box::pin(arm_first)).await?;
    state.shutdown().await;
    tracing::info!("stopped");
    Ok(())
}

/// Resolves on SIGINT or SIGTERM.
///
/// The handlers are installed when this is called, not when the future is first polled:
/// call it before the gateway says it is ready, so that a SIGTERM right after start-up (a
/// supervisor stopping a service that has just started) is a safe stop and not the default
/// kill. Needs a Tokio runtime.
pub fn shutdown_signal() -> impl std::future::Future<Output = ()> + Send + 'static {
    use tokio::signal::unix::{signal, Signal, SignalKind};
    async fn recv(s: Option<Signal>) {
        match s {
            Some(mut s) => {
                s.recv().await;
            }
            None => std::future::pending::<()>().await,
        }
    }
    let (term, int) = (signal(SignalKind::terminate()).ok(), signal(SignalKind::interrupt()).ok());
    async move {
        tokio::select! { _ = recv(term) => {}, _ = recv(int) => {} }
    }
}

//! rig-gateway: the HTTP face of the flexible-arm rig.
//!
//! # Layout
//!
//! Dependencies point one way, down this list (no module imports one above it):
//!
//! * [`http`]: the axum routes, one file per resource; the OpenAPI document generated from
//!   them; the one error type (`ApiError`, problem+json); extractors. [`app`] is the router.
//! * [`state`]: [`AppState`], what every route shares; start-up and the two-step shutdown.
//! * [`live`]: live telemetry: the per-rig hub, WebSocket sessions, Zenoh, frame formats.
//! * [`jobs`]: experiments as jobs: the stability gate, queues, workers, the record's view.
//! * [`fleet`]: this gateway among others on one Zenoh network: discovery of their rigs,
//!   requests forwarded to them with the caller's identity signed (the owner's side of it is
//!   `http/fleet.rs`).
//! * [`rig`]: a rig's loop thread and drain thread, driven only through `Rig`'s methods.
//! * [`booking`]: bookings of a rig, their policy and iCalendar feed (the lease that acts on
//!   them is in `jobs`); [`auth`]: accounts, tokens, sessions, the audit log.
//! * [`store`]: SQLite (one writer task with group commit, reads on a pool, sample blocks).
//! * [`export`], [`dto`], [`sample_schema`], [`config`], [`cli`], [`time`]: formats, wire
//!   types, the JSON Schemas of a sample message, configuration, the command line, timestamps.
//!
//! Each layer has its own typed error; `anyhow` is only in `main.rs`. See ARCHITECTURE.md.

pub mod auth;
pub mod booking;
pub mod cli;
pub mod config;
pub mod dto;
pub(crate) mod export;
pub(crate) mod fleet;
pub mod http;
pub(crate) mod jobs;
pub mod live;
pub(crate) mod rig;
pub(crate) mod sample_schema;
pub mod state;
pub mod store;
pub(crate) mod time;
pub mod workflow;

use std::future::Future;

use tokio::net::TcpListener;

pub use http::app;
pub use state::AppState;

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
    use axum::serve::ListenerExt;
    let listener = listener.tap_io(tune);
    tokio::spawn(http::fleet::serve(state.clone()));
    let st = state.clone();
    let arm_first = async move {
        shutdown.await;
        tracing::info!("shutting down: stopping experiments safely");
        st.stop_rigs().await;
    };
    axum::serve(listener, app(state.clone()).into_make_service_with_connect_info::<std::net::SocketAddr>())
        .with_graceful_shutdown(arm_first)
        .await?;
    state.shutdown().await;
    tracing::info!("stopped");
    Ok(())
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! { _ = ctrl_c => {}, _ = term => {} }
}

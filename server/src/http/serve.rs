//! The HTTP server's connections, accepted here rather than by `axum::serve`, which sets no
//! timeouts and takes every connection: a few hundred silent sockets, half-sent headers or
//! bodies never finished would otherwise each hold a task and a file descriptor for ever.
//! Each connection is HTTP/1.1 (hyper) with
//!
//! * a header timeout (`[http] header_timeout_s`): a request's headers must arrive within it,
//!   and a keep-alive connection idle that long is closed;
//! * a body timeout (`body_timeout_s`): the longest silence between two pieces of a body;
//! * a cap on connections in total and per client address (`max_connections`,
//!   `max_connections_per_address`; a trusted proxy counts in the total only). A connection
//!   over a cap is closed at once, counted in `rig_gateway_http_connections_refused_total`.
//!
//! A WebSocket keeps its connection's place until it closes (the slot is held by the
//! socket itself); its own limits are in `live::ws`. Shutdown: stop accepting, let every
//! connection finish its request, then return.

use std::collections::HashMap;
use std::future::Future;
use std::io;
use std::net::{IpAddr, SocketAddr};
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};

use axum::extract::ConnectInfo;
use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tower::ServiceExt;

use crate::config::HttpLimits;

/// Connections now and refused, for `/metrics`.
#[derive(Debug, Default)]
pub struct Connections {
    open: AtomicUsize,
    refused: AtomicU64,
    per_address: Mutex<HashMap<IpAddr, usize>>,
}

impl Connections {
    pub fn open(&self) -> usize {
        self.open.load(Ordering::Relaxed)
    }

    pub fn refused(&self) -> u64 {
        self.refused.load(Ordering::Relaxed)
    }

    /// A place for a connection from `ip`, or None when a cap is reached.
    fn admit(self: &Arc<Self>, ip: IpAddr, limits: &HttpLimits) -> Option<Place> {
        let counted = !limits.trusted_proxies.iter().any(|n| n.contains(ip));
        let mut per = self.per_address.lock().expect("connections lock");
        if self.open.load(Ordering::Relaxed) >= limits.max_connections {
            return None;
        }
        if counted {
            let n = per.entry(ip).or_insert(0);
            if *n >= limits.max_connections_per_address {
                return None;
            }
            *n += 1;
        }
        self.open.fetch_add(1, Ordering::Relaxed);
        Some(Place { of: self.clone(), ip: counted.then_some(ip) })
    }
}

/// One connection's place under the caps; given back when the socket closes.
#[derive(Debug)]
struct Place {
    of: Arc<Connections>,
    ip: Option<IpAddr>,
}

impl Drop for Place {
    fn drop(&mut self) {
        let mut per = self.of.per_address.lock().expect("connections lock");
        if let Some(ip) = self.ip {
            if let Some(n) = per.get_mut(&ip) {
                *n -= 1;
                if *n == 0 {
                    per.remove(&ip);
                }
            }
        }
        self.of.open.fetch_sub(1, Ordering::Relaxed);
    }
}

/// A client socket holding its place (through an upgrade to a WebSocket too).
struct Placed {
    tcp: TcpStream,
    _place: Place,
}

impl AsyncRead for Placed {
    fn poll_read(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.tcp).poll_read(cx, buf)
    }
}

impl AsyncWrite for Placed {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.tcp).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.tcp).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.tcp).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.tcp).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.tcp.is_write_vectored()
    }
}

/// Serves `app` on `listener` until `shutdown` resolves; then stops accepting and waits for
/// the connections' requests to finish. `tune` is applied to each accepted socket.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: HttpLimits,
    conns: Arc<Connections>,
    tune: fn(&mut TcpStream),
    shutdown: Pin<Box<dyn Future<Output = ()> + Send + 'static>>,
) -> io::Result<()> {
    let (close_tx, close_rx) = tokio::sync::watch::channel(false);
    let (done_tx, done_rx) = tokio::sync::watch::channel(());
    let mut shutdown = shutdown;
    loop {
        let (mut tcp, addr) = tokio::select! {
            r = listener.accept() => match r {
                Ok(c) => c,
                Err(e) => {
                    // Out of descriptors or a connection reset before accept: not fatal.
                    tracing::debug!(error = %e, "accept failed");
                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                    continue;
                }
            },
            _ = &mut shutdown => break,
        };
        let Some(place) = conns.admit(addr.ip(), &limits) else {
            conns.refused.fetch_add(1, Ordering::Relaxed);
            drop(tcp);
            continue;
        };
        tune(&mut tcp);
        let svc = connection_service(app.clone(), addr, limits.body_timeout);
        let io = TokioIo::new(Placed { tcp, _place: place });
        let mut close = close_rx.clone();
        let done = done_rx.clone();
        let header_timeout = limits.header_timeout;
        tokio::spawn(async move {
            let mut b = hyper::server::conn::http1::Builder::new();
            b.timer(TokioTimer::new()).header_read_timeout(header_timeout);
            let conn = b.serve_connection(io, TowerToHyperService::new(svc)).with_upgrades();
            tokio::pin!(conn);
            let r = tokio::select! {
                r = conn.as_mut() => r,
                _ = async { drop(close.wait_for(|c| *c).await) } => {
                    conn.as_mut().graceful_shutdown();
                    conn.as_mut().await
                }
            };
            if let Err(e) = r {
                tracing::trace!(error = %e, "connection ended");
            }
            drop(done);
        });
    }
    drop(listener);
    let _ = close_tx.send(true);
    drop(done_rx);
    done_tx.closed().await;
    Ok(())
}

/// The router for one connection: its peer in every request (`ConnectInfo`) and the body
/// timeout on every request body.
fn connection_service(
    app: Router,
    addr: SocketAddr,
    body_timeout: std::time::Duration,
) -> impl tower::Service<
    hyper::Request<hyper::body::Incoming>,
    Response = axum::response::Response,
    Error = std::convert::Infallible,
    Future = impl Future<Output = Result<axum::response::Response, std::convert::Infallible>> + Send,
> + Clone
       + Send
       + 'static {
    app.map_request(move |req: hyper::Request<hyper::body::Incoming>| {
        let mut req = req.map(|b| axum::body::Body::new(tower_http::timeout::TimeoutBody::new(body_timeout, b)));
        req.extensions_mut().insert(ConnectInfo(addr));
        req
    })
}

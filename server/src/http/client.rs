//! Who is on the other end of a request: the connection's peer address, or, when the peer
//! is one of `[http] trusted_proxies`, the client its `X-Forwarded-For` names (the
//! rightmost address that is not itself a trusted proxy), and whether the client reached
//! the gateway over TLS (`X-Forwarded-Proto`, believed from a trusted proxy only, any case).
//! Anyone else's forwarded headers are ignored: a client cannot choose the address the
//! login throttle counts, the audit log records or the connection cap sees.

use std::net::IpAddr;

use axum::extract::{ConnectInfo, Request, State};
use axum::middleware::Next;
use axum::response::Response;

use crate::config::IpNet;
use crate::state::AppState;

/// The request's client, in the request's extensions for every handler.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Client {
    /// None only without a connection (a router driven by `oneshot` in a unit test).
    pub ip: Option<IpAddr>,
    /// The client reached the gateway over TLS (said by a trusted proxy).
    pub tls: bool,
}

impl Client {
    /// The address as the audit log and the throttle write it.
    pub fn addr(&self) -> Option<String> {
        self.ip.map(|ip| ip.to_string())
    }
}

/// The client of a request from `peer` with `headers`, given the trusted proxies.
pub fn resolve(peer: Option<IpAddr>, headers: &axum::http::HeaderMap, trusted: &[IpNet]) -> Client {
    let trusts = |ip: IpAddr| trusted.iter().any(|n| n.contains(ip));
    let Some(peer) = peer.filter(|p| trusts(*p)) else { return Client { ip: peer, tls: false } };
    // Each proxy appends the address it saw: walk from the right, past our own proxies.
    let mut ip = peer;
    let hops = headers.get_all("x-forwarded-for").iter().filter_map(|v| v.to_str().ok()).collect::<Vec<_>>();
    for hop in hops.iter().flat_map(|v| v.split(',')).rev() {
        match hop.trim().parse::<IpAddr>() {
            Ok(a) if trusts(a) => ip = a,
            Ok(a) => {
                ip = a;
                break;
            }
            // A hop we cannot read: stop at the last one we trust.
            Err(_) => break,
        }
    }
    // The nearest proxy's word on the scheme is the one that counts.
    let tls = headers
        .get_all("x-forwarded-proto")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .next_back()
        .is_some_and(|p| p.trim().eq_ignore_ascii_case("https"));
    Client { ip: Some(ip), tls }
}

/// The middleware: puts the [`Client`] into the request.
pub async fn identify(State(state): State<AppState>, mut req: Request, next: Next) -> Response {
    let peer = req.extensions().get::<ConnectInfo<std::net::SocketAddr>>().map(|c| c.0.ip());
    let c = resolve(peer, req.headers(), &state.config.http.trusted_proxies);
    req.extensions_mut().insert(c);
    next.run(req).await
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(pairs: &[(&str, &str)]) -> axum::http::HeaderMap {
        let mut m = axum::http::HeaderMap::new();
        for (k, v) in pairs {
            m.append(axum::http::HeaderName::from_bytes(k.as_bytes()).unwrap(), v.parse().unwrap());
        }
        m
    }

    #[test]
    fn forwarded_headers_count_only_from_a_trusted_proxy() {
        let proxy: IpAddr = "10.0.0.5".parse().unwrap();
        let stranger: IpAddr = "192.0.2.9".parse().unwrap();
        let trusted = [IpNet::parse("10.0.0.0/24").unwrap()];
        let fwd = h(&[("x-forwarded-for", "203.0.113.7, 10.0.0.4"), ("x-forwarded-proto", "HTTPS")]);
        // From a stranger: the headers are ignored.
        assert_eq!(resolve(Some(stranger), &fwd, &trusted), Client { ip: Some(stranger), tls: false });
        // From the proxy: the rightmost untrusted hop, and TLS in any case.
        let c = resolve(Some(proxy), &fwd, &trusted);
        assert_eq!(c, Client { ip: Some("203.0.113.7".parse().unwrap()), tls: true });
        // A client's own spoofed hop to the left of the real one does not win.
        let spoof = h(&[("x-forwarded-for", "1.2.3.4, 203.0.113.7")]);
        assert_eq!(resolve(Some(proxy), &spoof, &trusted).ip, Some("203.0.113.7".parse().unwrap()));
        // Garbage stops the walk at the proxy itself.
        assert_eq!(resolve(Some(proxy), &h(&[("x-forwarded-for", "nonsense")]), &trusted).ip, Some(proxy));
        // Nothing trusted: nothing believed.
        assert_eq!(resolve(Some(proxy), &fwd, &[]).ip, Some(proxy));
        assert!(IpNet::parse("::1").unwrap().contains("::1".parse().unwrap()));
        assert!(IpNet::parse("127.0.0.1").unwrap().contains("::ffff:127.0.0.1".parse().unwrap()));
        assert!(IpNet::parse("0.0.0.0/0").unwrap().contains(stranger));
        assert!(IpNet::parse("10.0.0.0/33").is_err() && IpNet::parse("ten").is_err());
    }
}

//! The gateway's Zenoh side: one session, publishing telemetry, rig status and experiment
//! events; a liveliness token per rig while it is online; a queryable per rig serving stored
//! experiment records and samples.
//!
//! Zenoh itself is not authenticated here (peers on loopback, or a router you secure), so
//! what it publishes reaches every peer of the network. The stored records are another
//! matter: the queryable answers only a query that carries an API token
//! (`lab/rigs/sim/experiments/7?token=rgw_...`), with the same rule as HTTP (students get
//! their own experiments and those shared with them). See TELEMETRY.md.
//!
//! Peer mode listening on `tcp/127.0.0.1:7447` by default, or client mode connecting to a
//! `zenohd` router. Multicast scouting is always off: endpoints are explicit.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use futures::StreamExt;
use tokio::sync::mpsc;
use zenoh::qos::CongestionControl;

use super::hub::{BurstMessage, Live, ZenohFeed};
use super::keys::Keys;
use super::lane::Lane;
use crate::auth::{Accounts, Principal, Scope};
use crate::config::{ZenohMode, ZenohSecurity};
use crate::jobs::Jobs;

/// Telemetry messages larger than this come from a burst (paced ones carry 1-2 samples).
const BURST_BYTES: usize = 64 * 1024;
/// Pause after each burst message (~300 kB): caps a burst at ~150 MB/s, ~500 k samples/s.
const BURST_PAUSE_US: u64 = 2000;

/// Builds the session configuration (multicast scouting off, explicit endpoints), with the
/// credentials of a secured network.
pub fn config(mode: &ZenohMode, sec: &ZenohSecurity) -> zenoh::Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    c.insert_json5("scouting/multicast/enabled", "false")?;
    let js = |v: &str| serde_json::to_string(v).unwrap_or_default();
    let path = |p: &std::path::Path| js(&p.to_string_lossy());
    if let (Some(u), Some(p)) = (&sec.user, &sec.password) {
        c.insert_json5("transport/auth/usrpwd/user", &js(u))?;
        c.insert_json5("transport/auth/usrpwd/password", &js(p))?;
    }
    if let Some(ca) = &sec.root_ca {
        c.insert_json5("transport/link/tls/root_ca_certificate", &path(ca))?;
    }
    if let (Some(cert), Some(key)) = (&sec.certificate, &sec.private_key) {
        match mode {
            ZenohMode::Connect(_) => {
                c.insert_json5("transport/link/tls/connect_certificate", &path(cert))?;
                c.insert_json5("transport/link/tls/connect_private_key", &path(key))?;
                c.insert_json5("transport/link/tls/enable_mtls", "true")?;
            }
            _ => {
                c.insert_json5("transport/link/tls/listen_certificate", &path(cert))?;
                c.insert_json5("transport/link/tls/listen_private_key", &path(key))?;
            }
        }
    }
    match mode {
        ZenohMode::Listen(eps) => {
            c.insert_json5("mode", "\"peer\"")?;
            c.insert_json5("listen/endpoints", &serde_json::to_string(eps).unwrap_or_default())?;
        }
        ZenohMode::Connect(eps) => {
            c.insert_json5("mode", "\"client\"")?;
            c.insert_json5("connect/endpoints", &serde_json::to_string(eps).unwrap_or_default())?;
            c.insert_json5("listen/endpoints", "[]")?;
            // Wait for the router however long it takes (retrying 1 s, 2 s, 4 s, 4 s ...)
            // instead of failing: the gateway opens its session in the background.
            c.insert_json5("connect/timeout_ms", "-1")?;
            c.insert_json5("connect/exit_on_failure", "false")?;
        }
        ZenohMode::Off => {}
    }
    Ok(c)
}

/// The running Zenoh side.
pub struct ZenohIo {
    session: zenoh::Session,
    tokens: Vec<zenoh::liveliness::LivelinessToken>,
    lanes: Vec<Arc<Lane>>,
}

impl std::fmt::Debug for ZenohIo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohIo").finish_non_exhaustive()
    }
}

/// The burst feed from the hubs to the Zenoh publisher task (bounded: a full feed drops).
pub fn feed() -> (ZenohFeed, mpsc::Receiver<BurstMessage>) {
    mpsc::channel(1024)
}

/// Opens the session. In client mode this waits until the router answers (see [`config`]).
pub async fn open_session(mode: &ZenohMode, sec: &ZenohSecurity) -> Result<zenoh::Session, zenoh::Error> {
    zenoh::open(config(mode, sec)?).await
}

impl ZenohIo {
    /// Routers and peers this session is connected to now.
    pub async fn links(&self) -> (usize, usize) {
        let info = self.session.info();
        (info.routers_zid().await.count(), info.peers_zid().await.count())
    }

    /// Declares publishers (installed in each rig's lane), tokens and queryables, and starts
    /// their tasks.
    pub async fn serve(
        session: zenoh::Session,
        mut feed: mpsc::Receiver<BurstMessage>,
        keys: Keys,
        jobs: Arc<Jobs>,
        live: Arc<Live>,
        lanes: Vec<Arc<Lane>>,
        accounts: Accounts,
    ) -> Result<Self, zenoh::Error> {
        let mut tokens = Vec::new();
        let rigs: Vec<String> = jobs.rigs().keys().cloned().collect();
        for rig in &rigs {
            tokens.push(session.liveliness().declare_token(keys.alive(rig)).await?);
        }
        for lane in &lanes {
            let p = session
                .declare_publisher(keys.telemetry(lane.rig()))
                .congestion_control(CongestionControl::Drop)
                .express(true)
                .await?;
            lane.install(Some(p));
        }
        // Telemetry bursts (paced telemetry is published by the drains, through the lanes).
        tokio::spawn(async move {
            while let Some((lane, payload, last)) = feed.recv().await {
                let big = payload.len() > BURST_BYTES;
                lane.publish(payload);
                if last {
                    lane.batch_done();
                }
                if big {
                    // A burst (an unpaced run): let the transmission queue drain between
                    // large messages, so that Drop discards only for a stalled peer. The
                    // feed in front of this task absorbs the wait (or counts its drops).
                    tokio::time::sleep(std::time::Duration::from_micros(BURST_PAUSE_US)).await;
                }
            }
        });
        // Events and rig status.
        let (s2, k2, mut events, counters) =
            (session.clone(), keys.clone(), live.events.subscribe(), live.counters.clone());
        tokio::spawn(async move {
            loop {
                match events.recv().await {
                    Ok(e) => {
                        let key = match e.experiment {
                            Some(id) => k2.events(&e.rig, id),
                            None => k2.status(&e.rig),
                        };
                        if s2
                            .put(key, e.json.as_str().to_string())
                            .congestion_control(CongestionControl::Block)
                            .await
                            .is_ok()
                        {
                            counters.zenoh_publications.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                        counters.zenoh_dropped.fetch_add(n, Ordering::Relaxed);
                    }
                    Err(_) => break,
                }
            }
        });
        // Stored records and samples.
        for rig in rigs {
            let q = session.declare_queryable(keys.experiments_queryable(&rig)).await?;
            let (keys, jobs, counters) = (keys.clone(), jobs.clone(), live.counters.clone());
            let accounts = accounts.clone();
            tokio::spawn(async move {
                while let Ok(query) = q.recv_async().await {
                    counters.zenoh_queries.fetch_add(1, Ordering::Relaxed);
                    let key = query.key_expr().as_str().to_string();
                    let page = Page::parse(|k| query.parameters().get(k).map(str::to_string));
                    let token = query.parameters().get("token").map(str::to_string);
                    let reply = match (page, caller(&accounts, token.as_deref()).await) {
                        (Ok(page), Ok(p)) => answer(&jobs, &keys, &rig, &key, page, &p).await,
                        (Err(e), _) | (_, Err(e)) => Err(e),
                    };
                    match reply {
                        Ok(Some(body)) => {
                            let _ = query.reply(key, body).await;
                        }
                        Ok(None) => {}
                        Err(e) => {
                            let _ = query.reply_err(e).await;
                        }
                    }
                }
            });
        }
        Ok(Self { session, tokens, lanes })
    }

    /// Withdraws the publishers and liveliness tokens and closes the session.
    pub async fn close(self) {
        for lane in &self.lanes {
            if let Some(p) = lane.install(None) {
                let _ = p.undeclare().await;
            }
        }
        for t in self.tokens {
            let _ = t.undeclare().await;
        }
        let _ = self.session.close().await;
    }
}

/// Which samples a query on `.../experiments/{id}/samples` asks for: selector parameters
/// `offset` (first `seq`, default 0) and `limit` (how many, default all), e.g.
/// `lab/rigs/sim/experiments/7/samples?offset=100000;limit=50000`. A 600 s experiment is
/// 300 000 samples (~65 MB of JSON in one reply); paging keeps each reply small.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Page {
    pub offset: u64,
    pub limit: Option<u64>,
}

/// Largest `limit` (~100 MB of JSON).
pub const MAX_LIMIT: u64 = 500_000;

impl Page {
    pub fn parse(get: impl Fn(&str) -> Option<String>) -> Result<Self, String> {
        let num = |k: &str, lo: u64, hi: u64| -> Result<Option<u64>, String> {
            match get(k) {
                None => Ok(None),
                Some(v) => match v.parse::<u64>() {
                    Ok(n) if (lo..=hi).contains(&n) => Ok(Some(n)),
                    _ => Err(format!("{k}: must be an integer in [{lo}, {hi}], got {v:?}")),
                },
            }
        };
        Ok(Self { offset: num("offset", 0, u64::from(u32::MAX))?.unwrap_or(0), limit: num("limit", 1, MAX_LIMIT)? })
    }
}

/// Who asks: the query's `token` parameter, checked like a Bearer token.
async fn caller(accounts: &Accounts, token: Option<&str>) -> Result<Principal, String> {
    let Some(t) = token else {
        return Err("stored records need a credential: add ?token=TOKEN to the selector (rig-gateway token create;                     see TELEMETRY.md)"
            .into());
    };
    let p = accounts.authenticate_token(t).await.map_err(|e| format!("token: {e}"))?;
    if !p.may(Scope::ExperimentsRead) {
        return Err("token: this needs the experiments:read scope".into());
    }
    Ok(p)
}

/// The reply to a query on `key`: the experiment record, or (a page of) its samples as JSON:
/// `{"metadata": {...}, "offset": n, "total": n, "next_offset": n | null, "samples": [...]}`.
/// An experiment the caller may not see is answered like one that does not exist.
async fn answer(
    jobs: &Jobs,
    keys: &Keys,
    rig: &str,
    key: &str,
    page: Page,
    who: &Principal,
) -> Result<Option<String>, String> {
    let Some((id, samples)) = keys.parse_experiment(rig, key) else {
        return Err(format!("unknown key {key:?}: ask for .../experiments/{{id}} or .../experiments/{{id}}/samples"));
    };
    let Some(row) = jobs.store().get(id).await.map_err(|e| e.to_string())? else { return Ok(None) };
    if row.rig != rig {
        return Ok(None);
    }
    if !who.owns_or_staff(&row.owner) && !jobs.store().shared_with(id, &who.name).await.map_err(|e| e.to_string())? {
        return Ok(None);
    }
    if !samples {
        let v = jobs.view(row).await.map_err(|e| e.to_string())?;
        return serde_json::to_string(&v).map(Some).map_err(|e| e.to_string());
    }
    let meta = crate::export::metadata(&row).map_err(|e| e.to_string())?;
    let total = jobs.store().sample_count(id).await.map_err(|e| e.to_string())?;
    let end = page.limit.map_or(total, |l| total.min(page.offset.saturating_add(l)));
    let next = if end < total { end.to_string() } else { "null".to_string() };
    let mut out = format!(
        "{{\"metadata\":{meta},\"offset\":{},\"total\":{total},\"next_offset\":{next},\"samples\":[",
        page.offset
    );
    let mut first = true;
    // A real rig's record carries its digital twin's prediction per sample, as the export does.
    let mut pages = crate::export::rows_from(jobs.store(), &row, page.offset);
    'pages: while let Some(p) = pages.next().await {
        for (s, twin) in p.map_err(|e| e.to_string())? {
            if s.seq < page.offset {
                continue;
            }
            if s.seq >= end {
                break 'pages;
            }
            if !first {
                out.push(',');
            }
            first = false;
            let dto = crate::dto::ExportSampleDto { sample: (&s).into(), twin: twin.as_ref().map(Into::into) };
            out.push_str(&serde_json::to_string(&dto).unwrap_or_default());
        }
    }
    out.push_str("]}");
    Ok(Some(out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(pairs: &[(&str, &str)]) -> Result<Page, String> {
        Page::parse(|k| pairs.iter().find(|(n, _)| *n == k).map(|(_, v)| v.to_string()))
    }

    #[test]
    fn paging_parameters_are_checked_by_name_and_range() {
        assert_eq!(parse(&[]), Ok(Page { offset: 0, limit: None }));
        assert_eq!(parse(&[("offset", "100"), ("limit", "50")]), Ok(Page { offset: 100, limit: Some(50) }));
        assert_eq!(parse(&[("limit", "0")]), Err("limit: must be an integer in [1, 500000], got \"0\"".into()));
        assert_eq!(parse(&[("offset", "-1")]), Err("offset: must be an integer in [0, 4294967295], got \"-1\"".into()));
        assert!(parse(&[("limit", "500001")]).unwrap_err().starts_with("limit: "));
    }
}

//! Stored records over Zenoh: a queryable per rig on `{prefix}/rigs/{rig}/experiments/**`
//! answering an experiment's record (the same view as HTTP's) or a page of its samples.
//!
//! It answers only a query that carries a capability for that experiment
//! (`lab/rigs/sim/experiments/7?cap=c1...`, `auth/capability.rs`), with the same rule as
//! HTTP for the capability's user (who must still see the record, and still be enabled);
//! an experiment the caller may not see is answered like one that does not exist. An API
//! token in a selector is refused: every queryable a query reaches reads its selector.
//! Each answer is signed with the capability's reply key over the query's selector and the
//! payload (the reply's attachment), so a client can tell it from a rogue participant's, and
//! from the gateway's answer to another query. Error replies carry no signature: a client
//! treats an unsigned error as no answer.
//! It sits above `jobs` (it reads their live progress), beside `state`, which starts it on
//! the gateway's Zenoh session. See TELEMETRY.md.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use futures::StreamExt;

use crate::auth::capability::Capabilities;
use crate::auth::{Accounts, Principal};
use crate::jobs::Jobs;
use crate::live::counters::Counters;
use crate::live::keys::Keys;

/// Declares the queryable of each rig of `jobs` on `session` and answers it in a task.
pub(crate) async fn serve(
    session: &zenoh::Session,
    keys: &Keys,
    jobs: Arc<Jobs>,
    counters: Arc<Counters>,
    accounts: Accounts,
    caps: Arc<Capabilities>,
) -> Result<(), zenoh::Error> {
    let rigs: Vec<String> = jobs.rigs().keys().cloned().collect();
    // Queries run side by side (a samples page is read from SQLite and built in memory), at
    // most QUERIES_AT_ONCE of them for the whole gateway; the rest wait their turn.
    let slots = Arc::new(tokio::sync::Semaphore::new(QUERIES_AT_ONCE));
    for rig in rigs {
        let q = session.declare_queryable(keys.experiments_queryable(&rig)).await?;
        let (keys, jobs, counters) = (keys.clone(), jobs.clone(), counters.clone());
        let (accounts, caps, slots) = (accounts.clone(), caps.clone(), slots.clone());
        let rig: Arc<str> = rig.into();
        tokio::spawn(async move {
            while let Ok(query) = q.recv_async().await {
                counters.zenoh_queries.fetch_add(1, Ordering::Relaxed);
                let Ok(slot) = slots.clone().acquire_owned().await else { return };
                let (keys, jobs, accounts, caps, rig) =
                    (keys.clone(), jobs.clone(), accounts.clone(), caps.clone(), rig.clone());
                tokio::spawn(async move {
                    let _slot = slot;
                    respond(query, &keys, &jobs, &accounts, &caps, &rig).await;
                });
            }
        });
    }
    Ok(())
}

/// How many queries are answered at once, over all rigs.
const QUERIES_AT_ONCE: usize = 4;

/// Answers one query: the record, a page of samples, an error reply, or nothing.
async fn respond(
    query: zenoh::query::Query,
    keys: &Keys,
    jobs: &Jobs,
    accounts: &Accounts,
    caps: &Capabilities,
    rig: &str,
) {
    let key = query.key_expr().as_str().to_string();
    let page = Page::parse(|k| query.parameters().get(k).map(str::to_string));
    let token = query.parameters().get("token").is_some();
    let cap = query.parameters().get("cap").map(str::to_string);
    let who = caller(accounts, caps, keys, rig, &key, token, cap.as_deref()).await;
    let reply = match (page, who) {
        (Ok(page), Ok(p)) => answer(jobs, keys, rig, &key, page, &p).await,
        (Err(e), _) | (_, Err(e)) => Err(e),
    };
    match reply {
        Ok(Some(body)) => {
            let selector = format!("{key}?{}", query.parameters().as_str());
            let mac = caps.sign_reply(cap.as_deref().unwrap_or(""), &selector, body.as_bytes());
            let _ = query.reply(key, body).attachment(mac.into_bytes()).await;
        }
        Ok(None) => {}
        Err(e) => {
            let _ = query.reply_err(e).await;
        }
    }
}

/// Which samples a query on `.../experiments/{id}/samples` asks for: selector parameters
/// `offset` (first `seq`, default 0) and `limit` (how many, default and at most
/// [`REPLY_SAMPLES`]), e.g. `lab/rigs/sim/experiments/7/samples?offset=100000;limit=5000`.
/// A 600 s experiment is 300 000 samples (~65 MB of JSON): one reply of it all would be
/// built in memory and held by every router on the way, so a reply is a page and the
/// client follows `next_offset`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Page {
    pub offset: u64,
    pub limit: Option<u64>,
}

/// Largest `limit` accepted (a larger page is not an error, for clients written when a
/// reply could hold a whole record: it is cut to [`REPLY_SAMPLES`]).
pub const MAX_LIMIT: u64 = 500_000;

/// Most samples in one reply (20 s at 500 Hz, ~2.2 MB of JSON).
pub const REPLY_SAMPLES: u64 = 10_000;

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

/// Who asks: the query's capability, for the experiment and rig of `key`.
async fn caller(
    accounts: &Accounts,
    caps: &Capabilities,
    keys: &Keys,
    rig: &str,
    key: &str,
    token: bool,
    cap: Option<&str>,
) -> Result<Principal, String> {
    if token {
        return Err(
            "token: an API token is not accepted in a Zenoh selector (every queryable the query reaches \
                    reads it); mint a capability: POST /api/v1/zenoh/capabilities, then ?cap=CAPABILITY (TELEMETRY.md)"
                .into(),
        );
    }
    let Some(cap) = cap else {
        return Err("stored records need a capability: POST /api/v1/zenoh/capabilities, then ?cap=CAPABILITY in \
                    the selector (TELEMETRY.md)"
            .into());
    };
    let claims = caps.check(cap, crate::time::now_ms())?;
    let asked = keys.parse_experiment(rig, key).map(|(id, _)| id.0);
    if claims.rig != rig || asked != Some(claims.experiment) {
        return Err(format!(
            "cap: this capability reads experiment {} on rig {}, not {key}",
            claims.experiment, claims.rig
        ));
    }
    accounts.reader_by_id(claims.user_id).await.map_err(|e| e.to_string())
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
    if !jobs.may_see(who, &row.owner, id).await.map_err(|e| e.to_string())? {
        return Ok(None);
    }
    if !samples {
        let v = jobs.view(row).await.map_err(|e| e.to_string())?;
        return serde_json::to_string(&v).map(Some).map_err(|e| e.to_string());
    }
    let meta = crate::export::metadata(&row).map_err(|e| e.to_string())?;
    let total = jobs.store().sample_count(id).await.map_err(|e| e.to_string())?;
    let end = total.min(page.offset.saturating_add(page.limit.unwrap_or(REPLY_SAMPLES).min(REPLY_SAMPLES)));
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

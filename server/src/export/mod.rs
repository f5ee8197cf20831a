//! Sample export: CSV and JSON, streamed page by page from the store, each with a metadata
//! header (gains, trajectory, payload, plant, seed, version) so a file says how it was made.
//! A record of a real rig carries its digital twin's prediction at each tick beside the
//! measurement (CSV columns `twin_*`, a JSON sample's `twin`), joined by `seq`. MCAP, for
//! Foxglove and PlotJuggler, is [`mcap`].

pub mod mcap;

use std::collections::VecDeque;
use std::pin::Pin;

use axum::body::{Body, Bytes};
use futures::{Stream, StreamExt};
use rt_core::sample::Sample;

use crate::store::rows::column;
use crate::store::{ExperimentRow, StoreError};

/// The twin's columns of a CSV export, after [`Sample::FIELDS`].
pub const TWIN_FIELDS: [&str; 5] = ["twin_theta_m", "twin_theta_t", "twin_theta_t_est", "twin_gamma_c", "twin_voltage"];

/// A measured sample and the twin's at the same tick (None: no twin, or none for this tick).
pub type Row = (Sample, Option<Sample>);

type Pages = Pin<Box<dyn Stream<Item = Result<Vec<Sample>, StoreError>> + Send>>;

/// Pages of measured samples without a twin.
pub fn alone(
    pages: impl Stream<Item = Result<Vec<Sample>, StoreError>> + Send + 'static,
) -> impl Stream<Item = Result<Vec<Row>, StoreError>> + Send + 'static {
    pages.map(|p| p.map(|p| p.into_iter().map(|s| (s, None)).collect()))
}

/// Joins the measured pages with the twin's by `seq`, reading the twin only as far as the
/// page at hand needs.
pub fn with_twin(
    measured: impl Stream<Item = Result<Vec<Sample>, StoreError>> + Send + 'static,
    twin: impl Stream<Item = Result<Vec<Sample>, StoreError>> + Send + 'static,
) -> impl Stream<Item = Result<Vec<Row>, StoreError>> + Send + 'static {
    let state = (Box::pin(measured) as Pages, Box::pin(twin) as Pages, VecDeque::<Sample>::new(), false);
    futures::stream::try_unfold(state, |(mut m, mut t, mut buf, mut t_done)| async move {
        let Some(page) = m.next().await.transpose()? else { return Ok(None) };
        let last = page.last().map_or(0, |s| s.seq);
        while !t_done && buf.back().is_none_or(|s| s.seq < last) {
            match t.next().await.transpose()? {
                Some(p) => buf.extend(p),
                None => t_done = true,
            }
        }
        let rows = page
            .into_iter()
            .map(|s| {
                while buf.front().is_some_and(|x| x.seq < s.seq) {
                    buf.pop_front();
                }
                let twin = buf.front().filter(|x| x.seq == s.seq).copied();
                (s, twin)
            })
            .collect();
        Ok(Some((rows, (m, t, buf, t_done))))
    })
}

/// The rows of stored record `row` from sample `from` on: with its twin's prediction when it
/// has one (every export and the Zenoh samples query read them so).
pub fn rows_from(store: &crate::store::Store, row: &ExperimentRow, from: u64) -> RowPages {
    match row.twin.is_some() {
        true => with_twin(store.samples_from(row.id, from), store.twin_samples_from(row.id, from)).boxed(),
        false => alone(store.samples_from(row.id, from)).boxed(),
    }
}

/// A boxed stream of pages of rows.
pub type RowPages = futures::stream::BoxStream<'static, Result<Vec<Row>, StoreError>>;

/// `# key: value` lines describing the experiment, for the top of a CSV file; the twin's
/// columns when the record has one.
pub fn csv_header(meta: &serde_json::Value, twin: bool) -> String {
    let mut s = String::new();
    if let Some(obj) = meta.as_object() {
        for (k, v) in obj {
            let v = match v {
                serde_json::Value::String(x) => x.clone(),
                other => other.to_string(),
            };
            s.push_str(&format!("# {k}: {v}\n"));
        }
    }
    s.push_str(&Sample::FIELDS.join(","));
    if twin {
        s.push(',');
        s.push_str(&TWIN_FIELDS.join(","));
    }
    s.push('\n');
    s
}

fn num(out: &mut String, v: f64) {
    use std::fmt::Write;
    if v.is_finite() {
        let _ = write!(out, "{v}");
    }
}

/// One CSV line (shortest round-trip formatting; NaN as an empty field); `twin`: whether
/// the file has the twin's columns, and the twin's sample if there is one for this tick.
pub fn csv_line(out: &mut String, s: &Sample, twin: Option<Option<&Sample>>) {
    use std::fmt::Write;
    num(out, s.t);
    let _ = write!(out, ",{}", s.seq);
    for v in s.signals() {
        out.push(',');
        num(out, v);
    }
    let _ = write!(out, ",{}", s.flags);
    if let Some(t) = twin {
        let v = t.map_or([f64::NAN; 5], |t| [t.theta_m, t.theta_t, t.theta_t_est, t.gamma_c, t.voltage]);
        for x in v {
            out.push(',');
            num(out, x);
        }
    }
    out.push('\n');
}

/// Metadata of a stored experiment; a damaged JSON column is an error, never `{}`.
pub fn metadata(row: &ExperimentRow) -> Result<serde_json::Value, StoreError> {
    let req: serde_json::Value = column(row, "request", &row.request)?;
    let derived: serde_json::Value = column(row, "derived gains", &row.derived)?;
    let twin: serde_json::Value = match &row.twin {
        Some(t) => column(row, "digital twin", t)?,
        None => serde_json::Value::Null,
    };
    let metrics: serde_json::Value = match &row.metrics {
        Some(m) => column(row, "metrics", m)?,
        None => serde_json::Value::Null,
    };
    Ok(serde_json::json!({
        "generator": format!("rig-gateway {}", env!("CARGO_PKG_VERSION")),
        "experiment": row.id,
        "rig": row.rig,
        "owner": row.owner,
        "status": row.status.as_str(),
        "created_at": row.created_at,
        "controller": req["controller"],
        "gains": req["gains"],
        "derived_gains": derived,
        "trajectory": req["trajectory"],
        "payload": req["payload"],
        "plant": req["plant"],
        "seed": req["seed"],
        "duration_s": req["duration_s"],
        "pacing": req["pacing"],
        "sample_period_s": rt_core::params::TS,
        "samples": row.sample_count,
        "metrics": metrics,
        "digest": row.digest,
        "model_version": row.model_version,
        "units": "SI: s, rad, N m, V",
        "twin_run": req["twin"],
        "twin": twin,
    }))
}

/// The CSV body: the metadata's `# key: value` lines (without `meta`, none), the column
/// names, the rows; `twin`: whether it has the twin's columns.
pub fn csv_body(
    meta: Option<serde_json::Value>,
    twin: bool,
    pages: impl Stream<Item = Result<Vec<Row>, StoreError>> + Send + 'static,
) -> Body {
    let meta = meta.unwrap_or(serde_json::Value::Null);
    let head = futures::stream::once(async move { Ok::<Bytes, StoreError>(Bytes::from(csv_header(&meta, twin))) });
    let rows = pages.map(move |page| {
        page.map(|p| {
            let mut s = String::with_capacity(p.len() * 180);
            for (x, t) in &p {
                csv_line(&mut s, x, twin.then_some(t.as_ref()));
            }
            Bytes::from(s)
        })
    });
    Body::from_stream(head.chain(rows))
}

/// The JSON body: `{"metadata": {...}, "samples": [{...}, ...]}`.
pub fn json_body(
    meta: serde_json::Value,
    pages: impl Stream<Item = Result<Vec<Row>, StoreError>> + Send + 'static,
) -> Body {
    let head = futures::stream::once(async move {
        Ok::<Bytes, StoreError>(Bytes::from(format!("{{\"metadata\":{meta},\"samples\":[")))
    });
    let mut first = true;
    let rows = pages.map(move |page| {
        page.map(|p| {
            let mut s = String::with_capacity(p.len() * 200);
            for (x, t) in &p {
                if !first {
                    s.push(',');
                }
                first = false;
                let dto = crate::dto::ExportSampleDto { sample: x.into(), twin: t.as_ref().map(Into::into) };
                s.push_str(&serde_json::to_string(&dto).unwrap_or_default());
            }
            Bytes::from(s)
        })
    });
    let tail = futures::stream::once(async { Ok::<Bytes, StoreError>(Bytes::from_static(b"]}")) });
    Body::from_stream(head.chain(rows).chain(tail))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn page(seqs: std::ops::Range<u64>, theta: f64) -> Vec<Sample> {
        seqs.map(|seq| Sample { seq, t: seq as f64 * 0.002, theta_m: theta, ..Sample::default() }).collect()
    }

    #[tokio::test]
    async fn the_twin_is_joined_by_seq_across_pages_of_other_sizes() {
        // Measured in pages of 3, the twin in pages of 4 that stop short of the end.
        let measured = futures::stream::iter([Ok(page(0..3, 1.0)), Ok(page(3..6, 1.0)), Ok(page(6..8, 1.0))]);
        let twin = futures::stream::iter([Ok(page(0..4, 2.0)), Ok(page(4..6, 2.0))]);
        let rows: Vec<Row> = with_twin(measured, twin).map(|p| p.unwrap()).concat().await;
        assert_eq!(rows.len(), 8);
        for (s, t) in &rows[..6] {
            assert_eq!(t.map(|t| (t.seq, t.theta_m)), Some((s.seq, 2.0)));
        }
        assert!(rows[6..].iter().all(|(_, t)| t.is_none()), "no prediction past the twin's end");
        let mut line = String::new();
        csv_line(&mut line, &rows[7].0, Some(rows[7].1.as_ref()));
        assert!(line.ends_with(",0,,,,,\n"), "empty twin fields: {line:?}");
        assert_eq!(csv_header(&serde_json::json!({}), true).trim_end().split(',').count(), 15);
    }
}

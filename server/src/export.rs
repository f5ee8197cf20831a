//! Sample export: CSV and JSON, streamed page by page from the store, each with a metadata
//! header (gains, trajectory, payload, plant, seed, version) so a file says how it was made.

use axum::body::{Body, Bytes};
use futures::{Stream, StreamExt};
use rt_core::sample::Sample;

use crate::store::rows::column;
use crate::store::{ExperimentRow, StoreError};

/// `# key: value` lines describing the experiment, for the top of a CSV file.
pub fn csv_header(meta: &serde_json::Value) -> String {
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
    s.push('\n');
    s
}

fn num(out: &mut String, v: f64) {
    use std::fmt::Write;
    if v.is_finite() {
        let _ = write!(out, "{v}");
    }
}

/// One CSV line (shortest round-trip formatting; NaN as an empty field).
pub fn csv_line(out: &mut String, s: &Sample) {
    use std::fmt::Write;
    num(out, s.t);
    let _ = write!(out, ",{}", s.seq);
    for v in [s.theta_t_ref, s.theta_m_ref, s.theta_m, s.theta_t, s.theta_t_est, s.gamma_c, s.voltage] {
        out.push(',');
        num(out, v);
    }
    let _ = writeln!(out, ",{}", s.flags);
}

/// Metadata of a stored experiment; a damaged JSON column is an error, never `{}`.
pub fn metadata(row: &ExperimentRow) -> Result<serde_json::Value, StoreError> {
    let req: serde_json::Value = column(row, "request", &row.request)?;
    let derived: serde_json::Value = column(row, "derived gains", &row.derived)?;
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
        "units": "SI: s, rad, N m, V",
    }))
}

/// The CSV body.
pub fn csv_body(
    meta: serde_json::Value,
    pages: impl Stream<Item = Result<Vec<Sample>, StoreError>> + Send + 'static,
) -> Body {
    let head = futures::stream::once(async move { Ok::<Bytes, StoreError>(Bytes::from(csv_header(&meta))) });
    let rows = pages.map(|page| {
        page.map(|p| {
            let mut s = String::with_capacity(p.len() * 120);
            for x in &p {
                csv_line(&mut s, x);
            }
            Bytes::from(s)
        })
    });
    Body::from_stream(head.chain(rows))
}

/// The JSON body: `{"metadata": {...}, "samples": [{...}, ...]}`.
pub fn json_body(
    meta: serde_json::Value,
    pages: impl Stream<Item = Result<Vec<Sample>, StoreError>> + Send + 'static,
) -> Body {
    let head = futures::stream::once(async move {
        Ok::<Bytes, StoreError>(Bytes::from(format!("{{\"metadata\":{meta},\"samples\":[")))
    });
    let mut first = true;
    let rows = pages.map(move |page| {
        page.map(|p| {
            let mut s = String::with_capacity(p.len() * 200);
            for x in &p {
                if !first {
                    s.push(',');
                }
                first = false;
                s.push_str(&serde_json::to_string(&crate::dto::SampleDto::from(x)).unwrap_or_default());
            }
            Bytes::from(s)
        })
    });
    let tail = futures::stream::once(async { Ok::<Bytes, StoreError>(Bytes::from_static(b"]}")) });
    Body::from_stream(head.chain(rows).chain(tail))
}

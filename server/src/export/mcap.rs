//! MCAP export (mcap.dev): one or more stored experiments in one file, for Foxglove and
//! PlotJuggler. Each experiment is a JSON channel `/experiments/{id}/samples` (schema
//! `rig_gateway.Sample`, a JSON Schema), one message per sample, its log and publish time
//! the experiment's start (UNIX ns) plus the sample's `t`, its sequence the sample's `seq`;
//! and a metadata record `experiment` (the request, gains, derived gains, metrics and the
//! rest of the CSV header, each value a string: JSON where it is not one). A run with video
//! (a realtime run on a rig with a camera) also has a `/experiments/{id}/camera` channel,
//! schema `foxglove.CompressedImage` (JSON, the JPEG in base64), one message per frame on
//! the same time base (the start plus the frame's `t`), so Foxglove plays the video and the
//! plots in step. A booked session's file has every run of the slot, its channels each, and
//! a `session` record.
//!
//! Chunked and indexed (so readers seek), uncompressed: no C compression library in the
//! build. Streamed: the writer writes into a buffer that is handed to the HTTP body after
//! every page of samples, so the file is never held whole (the writer keeps one chunk,
//! 1 MiB at most, and the summary's indexes).

use std::collections::BTreeMap;
use std::io::Write;
use std::sync::{Arc, Mutex};

use axum::body::{Body, Bytes};
use futures::StreamExt;
use mcap::records::{MessageHeader, Metadata};
use mcap::write::{NoSeek, WriteOptions, Writer};

use crate::store::ExperimentRow;

/// The media type of an MCAP file (none is registered; the one Foxglove's tools use).
pub const CONTENT_TYPE: &str = "application/x-mcap";
/// Uncompressed chunk size: a few thousand samples.
const CHUNK_BYTES: u64 = 1 << 20;

type Pages = super::RowPages;

/// One experiment to write: its record, its CSV-style metadata and its samples.
pub struct Run {
    pub row: ExperimentRow,
    pub meta: serde_json::Value,
    pub pages: Pages,
    /// Its video's frames, page by page (`Store::frames`), if it may have any.
    pub video: Option<FramePages>,
}

/// Pages of a run's stored frames.
pub type FramePages =
    futures::stream::BoxStream<'static, Result<Vec<crate::store::StoredFrame>, crate::store::StoreError>>;

/// Foxglove's `foxglove.CompressedImage` as a JSON Schema (its published schema's fields).
pub const COMPRESSED_IMAGE: &str = r#"{"title":"foxglove.CompressedImage","description":"A compressed image","type":"object","properties":{"timestamp":{"type":"object","title":"time","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"description":"Timestamp of image"},"frame_id":{"type":"string","description":"Frame of reference for the image"},"data":{"type":"string","contentEncoding":"base64","description":"Compressed image data"},"format":{"type":"string","description":"Image format: jpeg"}}}"#;

/// Standard base64 with padding (RFC 4648), for the image's `data` in JSON.
pub fn base64(data: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(data.len().div_ceil(3) * 4);
    for c in data.chunks(3) {
        let n =
            (u32::from(c[0]) << 16) | (u32::from(*c.get(1).unwrap_or(&0)) << 8) | u32::from(*c.get(2).unwrap_or(&0));
        out.push(A[(n >> 18) as usize & 63] as char);
        out.push(A[(n >> 12) as usize & 63] as char);
        out.push(if c.len() > 1 { A[(n >> 6) as usize & 63] as char } else { '=' });
        out.push(if c.len() > 2 { A[n as usize & 63] as char } else { '=' });
    }
    out
}

/// A frame as a `foxglove.CompressedImage` message at UNIX ns `time`.
pub fn compressed_image(time: u64, data: &[u8]) -> Vec<u8> {
    let b64 = base64(data);
    let mut v = Vec::with_capacity(b64.len() + 120);
    let _ = write!(
        v,
        r#"{{"timestamp":{{"sec":{},"nsec":{}}},"frame_id":"camera","format":"jpeg","data":"{b64}"}}"#,
        time / 1_000_000_000,
        time % 1_000_000_000
    );
    v
}

impl std::fmt::Debug for Run {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Run").field("experiment", &self.row.id).finish_non_exhaustive()
    }
}

/// What the writer has written and the body has not yet sent.
#[derive(Debug, Clone, Default)]
struct Sink(Arc<Mutex<Vec<u8>>>);

impl Sink {
    fn take(&self) -> Bytes {
        Bytes::from(std::mem::take(&mut *self.0.lock().expect("mcap sink")))
    }
}

impl Write for Sink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().expect("mcap sink").extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

fn io(e: impl std::fmt::Display) -> std::io::Error {
    std::io::Error::other(e.to_string())
}

/// A JSON value as an MCAP metadata string (strings as they are).
fn text(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// The `experiment` metadata record of `run`.
fn metadata(row: &ExperimentRow, meta: &serde_json::Value) -> Metadata {
    let mut m: BTreeMap<String, String> =
        meta.as_object().map(|o| o.iter().map(|(k, v)| (k.clone(), text(v))).collect()).unwrap_or_default();
    m.insert("request".into(), row.request.clone());
    m.insert("metrics".into(), row.metrics.clone().unwrap_or_else(|| "null".into()));
    m.insert("error".into(), row.error.clone().unwrap_or_default());
    m.insert("started_at".into(), row.started_at.clone().unwrap_or_default());
    m.insert("finished_at".into(), row.finished_at.clone().unwrap_or_default());
    Metadata { name: "experiment".into(), metadata: m }
}

/// UNIX ns of the experiment's start (its creation if it never started).
fn start_ns(row: &ExperimentRow) -> u64 {
    let at = row.started_at.as_deref().unwrap_or(&row.created_at);
    at.parse::<jiff::Timestamp>().ok().and_then(|t| u64::try_from(t.as_nanosecond()).ok()).unwrap_or(0)
}

struct State {
    writer: Writer<NoSeek<Sink>>,
    sink: Sink,
    schema: u16,
    runs: std::vec::IntoIter<Run>,
    /// The run being written: (channel, start ns, its record and metadata, its pages).
    current: Option<(u16, u64, ExperimentRow, serde_json::Value, Pages)>,
    /// Its video, written after its samples: (its frames, its channel once it has one).
    video: Option<(FramePages, Option<u16>)>,
    /// The `foxglove.CompressedImage` schema, once a run has video.
    image_schema: Option<u16>,
    /// The `session` record, written after the runs.
    session: Option<Metadata>,
    done: bool,
}

impl State {
    /// Writes the next piece; returns what the writer produced (maybe nothing yet), or None
    /// once the file is complete.
    async fn step(&mut self) -> Result<Option<Bytes>, std::io::Error> {
        if self.done {
            return Ok(None);
        }
        if let Some((channel, base, row, meta, pages)) = &mut self.current {
            match pages.next().await {
                Some(page) => {
                    let page = page.map_err(io)?;
                    let mut json = Vec::with_capacity(256);
                    for (s, twin) in &page {
                        json.clear();
                        let dto = crate::dto::ExportSampleDto { sample: s.into(), twin: twin.as_ref().map(Into::into) };
                        serde_json::to_writer(&mut json, &dto).map_err(io)?;
                        let time = *base + (s.t.max(0.0) * 1e9).round() as u64;
                        let h = MessageHeader {
                            channel_id: *channel,
                            sequence: s.seq as u32,
                            log_time: time,
                            publish_time: time,
                        };
                        self.writer.write_to_known_channel(&h, &json).map_err(io)?;
                    }
                }
                None => {
                    if let Some((frames, channel)) = &mut self.video {
                        match frames.next().await {
                            Some(page) => {
                                let page = page.map_err(io)?;
                                let ch = match channel {
                                    Some(c) => *c,
                                    None => {
                                        let schema = match self.image_schema {
                                            Some(s) => s,
                                            None => {
                                                let s = self
                                                    .writer
                                                    .add_schema(
                                                        "foxglove.CompressedImage",
                                                        "jsonschema",
                                                        COMPRESSED_IMAGE.as_bytes(),
                                                    )
                                                    .map_err(io)?;
                                                self.image_schema = Some(s);
                                                s
                                            }
                                        };
                                        let topic = format!("/experiments/{}/camera", row.id);
                                        let m = BTreeMap::from([
                                            ("experiment".to_string(), row.id.to_string()),
                                            ("rig".to_string(), row.rig.clone()),
                                        ]);
                                        let c = self.writer.add_channel(schema, &topic, "json", &m).map_err(io)?;
                                        *channel = Some(c);
                                        c
                                    }
                                };
                                for f in &page {
                                    let time = *base + (f.t.max(0.0) * 1e9).round() as u64;
                                    let h = MessageHeader {
                                        channel_id: ch,
                                        sequence: f.seq,
                                        log_time: time,
                                        publish_time: time,
                                    };
                                    self.writer
                                        .write_to_known_channel(&h, &compressed_image(time, &f.data))
                                        .map_err(io)?;
                                }
                                return Ok(Some(self.sink.take()));
                            }
                            None => self.video = None,
                        }
                    }
                    self.writer.write_metadata(&metadata(row, meta)).map_err(io)?;
                    self.current = None;
                }
            }
            return Ok(Some(self.sink.take()));
        }
        match self.runs.next() {
            Some(run) => {
                let topic = format!("/experiments/{}/samples", run.row.id);
                let m = BTreeMap::from([
                    ("experiment".to_string(), run.row.id.to_string()),
                    ("rig".to_string(), run.row.rig.clone()),
                ]);
                let channel = self.writer.add_channel(self.schema, &topic, "json", &m).map_err(io)?;
                self.video = run.video.map(|v| (v, None));
                self.current = Some((channel, start_ns(&run.row), run.row, run.meta, run.pages));
            }
            None => {
                if let Some(s) = self.session.take() {
                    self.writer.write_metadata(&s).map_err(io)?;
                }
                self.writer.finish().map_err(io)?;
                self.done = true;
            }
        }
        Ok(Some(self.sink.take()))
    }
}

/// The MCAP body of `runs`, with a `session` metadata record when given.
pub fn body(runs: Vec<Run>, session: Option<BTreeMap<String, String>>) -> Result<Body, std::io::Error> {
    let sink = Sink::default();
    let mut writer = WriteOptions::new()
        .compression(None)
        .chunk_size(Some(CHUNK_BYTES))
        .profile("")
        .library(format!("rig-gateway {}", env!("CARGO_PKG_VERSION")))
        .disable_seeking(true)
        .create(NoSeek::new(sink.clone()))
        .map_err(io)?;
    let schema = writer
        .add_schema(crate::sample_schema::STORED_SAMPLE, "jsonschema", crate::sample_schema::stored_sample().as_bytes())
        .map_err(io)?;
    let state = State {
        writer,
        sink,
        schema,
        runs: runs.into_iter(),
        current: None,
        video: None,
        image_schema: None,
        session: session.map(|m| Metadata { name: "session".into(), metadata: m }),
        done: false,
    };
    let stream = futures::stream::try_unfold(state, |mut st| async move {
        loop {
            match st.step().await? {
                Some(b) if b.is_empty() => continue,
                Some(b) => return Ok::<_, std::io::Error>(Some((b, st))),
                None => return Ok(None),
            }
        }
    });
    Ok(Body::from_stream(stream))
}

#[cfg(test)]
mod tests {
    use super::super::Row;
    use super::*;
    use rt_core::sample::Sample;

    fn row(id: i64) -> ExperimentRow {
        ExperimentRow {
            id: crate::domain::ExperimentId(id),
            rig: "sim".into(),
            owner: "ana".into(),
            pacing: "batch".into(),
            status: crate::dto::Status::Succeeded,
            request: r#"{"gains":{"kp":1}}"#.into(),
            derived: "{}".into(),
            stability: "{}".into(),
            metrics: Some(r#"{"overshoot_pct":1.5}"#.into()),
            timing: None,
            error: None,
            ticks: 3,
            sample_count: 3,
            created_at: "2026-12-16T10:00:00.000Z".into(),
            started_at: Some("2026-12-16T10:00:01.000Z".into()),
            finished_at: None,
            samples_pruned_at: None,
            twin: None,
            twin_count: 0,
            model_version: None,
            digest: None,
            version: "0".into(),
        }
    }

    fn pages(n: u64) -> Pages {
        let v: Vec<Row> = (0..n)
            .map(|seq| (Sample { seq, t: seq as f64 * 0.002, theta_m: 0.1, ..Sample::default() }, None))
            .collect();
        Box::pin(futures::stream::iter([Ok(v)]))
    }

    /// The file reads back with the mcap crate's own reader: the messages in order, their
    /// times from `t`, the schema, and the metadata records.
    #[tokio::test]
    async fn two_runs_read_back_with_their_metadata() {
        let runs = vec![
            Run { row: row(1), meta: serde_json::json!({"experiment": 1}), pages: pages(3), video: None },
            Run { row: row(2), meta: serde_json::json!({"experiment": 2}), pages: pages(5), video: None },
        ];
        let session = BTreeMap::from([("booking".to_string(), "4".to_string())]);
        let body = body(runs, Some(session)).unwrap();
        let bytes = axum::body::to_bytes(body, usize::MAX).await.unwrap();
        let msgs: Vec<_> = mcap::MessageStream::new(&bytes).unwrap().map(|m| m.unwrap()).collect();
        assert_eq!(msgs.len(), 8);
        assert_eq!(msgs[0].channel.topic, "/experiments/1/samples");
        assert_eq!(msgs[7].channel.topic, "/experiments/2/samples");
        let schema = msgs[0].channel.schema.as_ref().unwrap();
        assert_eq!((schema.name.as_str(), schema.encoding.as_str()), ("rig_gateway.Sample", "jsonschema"));
        let start = 1_797_415_201_000_000_000u64; // 2026-12-16T10:00:01Z
        assert_eq!(msgs[2].log_time, start + 4_000_000);
        assert_eq!(msgs[2].sequence, 2);
        let s: serde_json::Value = serde_json::from_slice(&msgs[2].data).unwrap();
        assert_eq!(s["theta_m"], 0.1);
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert_eq!(summary.stats.unwrap().message_count, 8);
        assert_eq!(summary.metadata_indexes.len(), 3);
        let names: Vec<&str> = summary.metadata_indexes.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(names, ["experiment", "experiment", "session"]);
    }
}

//! `GET /metrics`: Prometheus text exposition, every name prefixed `rig_gateway_`.
//!
//! Latencies are real histograms built from the loop's own log-linear buckets (exact to
//! 12.5 %), exposed at the bucket bounds 2^k and 1.5 x 2^k ns from 1 us to 34 s, so a
//! dashboard can take any quantile over any window instead of reading lifetime summaries.

use std::fmt::Write;
use std::sync::atomic::Ordering;

use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use rt_core::rt::timing::Histogram;

use crate::config::ZenohMode;
use crate::state::AppState;

/// The bucket bounds exposed, ns: 2^k and 1.5 x 2^k for k = 10..=34.
fn bounds() -> impl Iterator<Item = u64> {
    (10..=34u32).flat_map(|k| [1u64 << k, 3u64 << (k - 1)])
}

fn histogram(body: &mut String, name: &str, labels: &str, h: &Histogram) {
    let sep = if labels.is_empty() { "" } else { "," };
    for le in bounds() {
        let _ = writeln!(body, "{name}_bucket{{{labels}{sep}le=\"{:e}\"}} {}", le as f64 * 1e-9, h.count_below(le));
    }
    let _ = writeln!(body, "{name}_bucket{{{labels}{sep}le=\"+Inf\"}} {}", h.count);
    let _ = writeln!(body, "{name}_sum{{{labels}}} {:e}", h.sum as f64 * 1e-9);
    let _ = writeln!(body, "{name}_count{{{labels}}} {}", h.count);
}

fn head(body: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(body, "# HELP {name} {help}\n# TYPE {name} {kind}");
}

/// Prometheus metrics.
#[utoipa::path(get, path = "/metrics", tag = "service",
    responses((status = 200, description = "Prometheus text exposition (version 0.0.4)", content_type = "text/plain")))]
pub async fn exposition(
    State(state): State<AppState>,
    axum::Extension(p): axum::Extension<crate::auth::Principal>,
    conns: Option<axum::Extension<std::sync::Arc<super::serve::Connections>>>,
) -> axum::response::Response {
    if let Err(e) = super::access::require_staff(&p) {
        return e.into_response();
    }
    let mut body = String::with_capacity(32 * 1024);
    let mut rigs: Vec<_> = state.jobs.rigs().values().map(|r| (r.id().to_string(), r.snapshot())).collect();
    rigs.sort_by(|a, b| a.0.cmp(&b.0));

    head(&mut body, "rig_gateway_build_info", "gauge", "The gateway's version and build profile.");
    let profile = if cfg!(debug_assertions) { "debug" } else { "release" };
    let _ =
        writeln!(body, "rig_gateway_build_info{{version=\"{}\",profile=\"{profile}\"}} 1", env!("CARGO_PKG_VERSION"));

    type Pick = fn(&rt_core::rt::Snapshot) -> u64;
    let per_rig: [(&str, &str, &str, Pick); 5] = [
        ("rig_gateway_loop_ticks_total", "counter", "Ticks of the rig's real-time loop.", |s| s.timing.ticks),
        ("rig_gateway_loop_overruns_total", "counter", "Ticks that woke a whole period or more late.", |s| {
            s.timing.overruns
        }),
        ("rig_gateway_loop_longest_overrun_streak", "gauge", "Longest run of consecutive overruns.", |s| {
            s.timing.longest_streak
        }),
        (
            "rig_gateway_loop_live_samples_dropped_total",
            "counter",
            "Live-only samples not handed to the drain (ring more than half full).",
            |s| s.live_dropped,
        ),
        ("rig_gateway_rig_faulted", "gauge", "1 while the rig has a latched fault.", |s| u64::from(s.fault.is_some())),
    ];
    for (name, kind, help, pick) in per_rig {
        head(&mut body, name, kind, help);
        for (r, s) in &rigs {
            let _ = writeln!(body, "{name}{{rig=\"{r}\"}} {}", pick(s));
        }
    }
    head(
        &mut body,
        "rig_gateway_loop_doorbell_rings_total",
        "counter",
        "Times the loop woke its drain: every paced tick while watched or not idle, every 10 while idle and unwatched, none in an unpaced run.",
    );
    let mut rings: Vec<_> = state.jobs.rigs().values().map(|r| (r.id().to_string(), r.doorbell_rings())).collect();
    rings.sort();
    for (r, n) in rings {
        let _ = writeln!(body, "rig_gateway_loop_doorbell_rings_total{{rig=\"{r}\"}} {n}");
    }
    for (name, help, wake) in [
        (
            "rig_gateway_loop_wake_latency_seconds",
            "Lateness of the loop's ticks (deadline to the tick's start; after the spin of a pinned loop).",
            true,
        ),
        ("rig_gateway_loop_compute_seconds", "Time spent inside the tick.", false),
    ] {
        head(&mut body, name, "histogram", help);
        for (r, s) in &rigs {
            let h = if wake { &s.timing.wake_latency } else { &s.timing.compute };
            histogram(&mut body, name, &format!("rig=\"{r}\""), h);
        }
    }
    // Real rigs: the I/O node link (hw/PROTOCOL.md, "What the gateway checks").
    let mut links: Vec<_> =
        state.jobs.rigs().values().filter_map(|r| Some((r.id().to_string(), r.link()?.0))).collect();
    links.sort_by(|a, b| a.0.cmp(&b.0));
    if !links.is_empty() {
        type LinkPick = fn(&hw::HwSnapshot) -> u64;
        let per_link: [(&str, &str, &str, LinkPick); 11] = [
            ("rig_gateway_link_online", "gauge", "1 while the rig's I/O node answers.", |s| u64::from(s.online)),
            ("rig_gateway_link_frames_total", "counter", "Frames received from the I/O node.", |s| s.link.frames),
            ("rig_gateway_link_lost_total", "counter", "Measurement frames never received.", |s| s.link.lost),
            ("rig_gateway_link_late_total", "counter", "Frames more than 3 ms after the previous one.", |s| {
                s.link.late
            }),
            ("rig_gateway_link_duplicated_total", "counter", "Repeated frames (dropped).", |s| s.link.duplicated),
            ("rig_gateway_link_reordered_total", "counter", "Frames older than one taken (dropped).", |s| {
                s.link.reordered
            }),
            ("rig_gateway_link_corrupted_total", "counter", "Frames that did not decode (CRC...).", |s| {
                s.link.corrupted
            }),
            ("rig_gateway_link_stale_adc_total", "counter", "Measurements with a stale strain conversion.", |s| {
                s.link.stale_adc
            }),
            ("rig_gateway_link_late_commands_total", "counter", "Commands the node applied a tick late.", |s| {
                s.link.late_commands
            }),
            ("rig_gateway_link_faults_total", "counter", "Link faults raised.", |s| s.link.faults),
            (
                "rig_gateway_link_response_p99_microseconds",
                "gauge",
                "Frame received to command sent, 99th percentile.",
                |s| u64::from(s.latency_p99_us.unwrap_or(0)),
            ),
        ];
        for (name, kind, help, pick) in per_link {
            head(&mut body, name, kind, help);
            for (r, s) in &links {
                let _ = writeln!(body, "{name}{{rig=\"{r}\"}} {}", pick(s));
            }
        }
    }
    // Cameras (live::camera).
    let mut cams: Vec<_> =
        state.jobs.rigs().values().filter_map(|r| Some((r.id().to_string(), r.camera()?.clone()))).collect();
    cams.sort_by(|a, b| a.0.cmp(&b.0));
    if !cams.is_empty() {
        use std::sync::atomic::Ordering::Relaxed;
        type CamPick = fn(&crate::live::camera::Camera) -> u64;
        let per_cam: [(&str, &str, &str, CamPick); 10] = [
            ("rig_gateway_camera_live", "gauge", "1 while the rig's camera gives frames.", |c| {
                u64::from(c.status().health == crate::live::camera::Health::Live)
            }),
            ("rig_gateway_camera_frames_total", "counter", "Frames taken from the camera.", |c| {
                c.counters.frames.load(Relaxed)
            }),
            ("rig_gateway_camera_bytes_total", "counter", "Bytes of the frames taken.", |c| {
                c.counters.bytes.load(Relaxed)
            }),
            (
                "rig_gateway_camera_bad_frames_total",
                "counter",
                "Frames that were not JPEG images (or H.264 that did not decode).",
                |c| c.counters.bad_frames.load(Relaxed),
            ),
            (
                "rig_gateway_camera_lost_total",
                "counter",
                "Times the camera was lost (failed, stalled, garbage).",
                |c| c.counters.losses.load(Relaxed),
            ),
            ("rig_gateway_camera_viewers", "gauge", "Camera streams open now.", |c| c.counters.viewers.load(Relaxed)),
            ("rig_gateway_camera_frames_sent_total", "counter", "Frames (and cards) sent to viewers.", |c| {
                c.counters.frames_sent.load(Relaxed)
            }),
            ("rig_gateway_camera_bytes_sent_total", "counter", "Bytes sent to viewers.", |c| {
                c.counters.bytes_sent.load(Relaxed)
            }),
            ("rig_gateway_camera_recorded_frames_total", "counter", "Frames stored with realtime runs.", |c| {
                c.counters.recorded.load(Relaxed)
            }),
            (
                "rig_gateway_camera_unrecorded_frames_total",
                "counter",
                "Frames of a run not stored (over its budget, or the store behind).",
                |c| c.counters.not_recorded.load(Relaxed),
            ),
        ];
        for (name, kind, help, pick) in per_cam {
            head(&mut body, name, kind, help);
            for (r, c) in &cams {
                let _ = writeln!(body, "{name}{{rig=\"{r}\"}} {}", pick(c));
            }
        }
    }
    let c = &state.live.counters;
    for (name, kind, help, v) in [
        ("rig_gateway_ws_clients", "gauge", "Open WebSocket connections.", &c.ws_clients),
        ("rig_gateway_ws_frames_sent_total", "counter", "Frames sent to WebSocket clients.", &c.ws_frames_sent),
        (
            "rig_gateway_ws_frames_dropped_total",
            "counter",
            "Frames slow WebSocket clients lost (drop-oldest).",
            &c.ws_frames_dropped,
        ),
        ("rig_gateway_foxglove_clients", "gauge", "Open Foxglove WebSocket connections.", &c.foxglove_clients),
        (
            "rig_gateway_foxglove_messages_sent_total",
            "counter",
            "Message Data frames (one sample or event each) sent to Foxglove clients.",
            &c.foxglove_messages_sent,
        ),
        (
            "rig_gateway_foxglove_frames_dropped_total",
            "counter",
            "Batches of samples (up to 50) slow Foxglove clients lost (drop-oldest).",
            &c.foxglove_frames_dropped,
        ),
        (
            "rig_gateway_live_batches_dropped_total",
            "counter",
            "Sample batches the live path dropped because its hub was behind.",
            &c.live_batches_dropped,
        ),
        (
            "rig_gateway_zenoh_publications_total",
            "counter",
            "Zenoh publications (telemetry, status, events).",
            &c.zenoh_publications,
        ),
        (
            "rig_gateway_zenoh_dropped_total",
            "counter",
            "Telemetry frames not published on Zenoh (feed full or put failed).",
            &c.zenoh_dropped,
        ),
        (
            "rig_gateway_zenoh_queries_total",
            "counter",
            "Queries answered by the experiments queryable.",
            &c.zenoh_queries,
        ),
        ("rig_gateway_events_total", "counter", "Experiment and rig events published.", &c.events),
    ] {
        head(&mut body, name, kind, help);
        let _ = writeln!(body, "{name} {}", v.load(Ordering::Relaxed));
    }
    if state.config.zenoh != ZenohMode::Off {
        let links = state.zenoh_links().await;
        let (up, (routers, peers)) = (u8::from(links.is_some()), links.unwrap_or((0, 0)));
        for (name, help, v) in [
            (
                "rig_gateway_zenoh_session",
                "1 once the Zenoh session is open (client mode: the router answered).",
                up as usize,
            ),
            ("rig_gateway_zenoh_routers", "Zenoh routers connected now.", routers),
            ("rig_gateway_zenoh_peers", "Zenoh peers connected now.", peers),
        ] {
            head(&mut body, name, "gauge", help);
            let _ = writeln!(body, "{name} {v}");
        }
    }
    head(&mut body, "rig_gateway_http_long_polls", "gauge", "Requests waiting for an experiment to end (?wait=).");
    let _ = writeln!(body, "rig_gateway_http_long_polls {}", state.jobs.long_polls());
    head(&mut body, "rig_gateway_analyses_running", "gauge", "Analyses and replays running now (jobs/heavy.rs).");
    let _ = writeln!(body, "rig_gateway_analyses_running {}", state.jobs.heavy().running());
    if let Some(axum::Extension(c)) = conns {
        head(&mut body, "rig_gateway_http_connections", "gauge", "Client connections open (WebSockets included).");
        let _ = writeln!(body, "rig_gateway_http_connections {}", c.open());
        head(
            &mut body,
            "rig_gateway_http_connections_refused_total",
            "counter",
            "Connections closed at once: [http] max_connections or max_connections_per_address reached.",
        );
        let _ = writeln!(body, "rig_gateway_http_connections_refused_total {}", c.refused());
    }
    head(&mut body, "rig_gateway_jobs", "gauge", "Experiments by status.");
    if let Ok(counts) = state.jobs.store().counts_by_status().await {
        for (status, n) in counts {
            let _ = writeln!(body, "rig_gateway_jobs{{status=\"{status}\"}} {n}");
        }
    }
    head(&mut body, "rig_gateway_db_commit_seconds", "histogram", "Duration of the store's group commits.");
    histogram(&mut body, "rig_gateway_db_commit_seconds", "", &state.jobs.store().commit_times());
    head(
        &mut body,
        "rig_gateway_db_checkpoint_seconds",
        "histogram",
        "Duration of the checkpointer's passive checkpoints (the log copied into the database file beside the writer).",
    );
    histogram(&mut body, "rig_gateway_db_checkpoint_seconds", "", &state.jobs.store().checkpoint_times());
    phases(&mut body, &state);
    storage(&mut body, &state);
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")], body).into_response()
}

/// Where batch experiments' time goes, and the writer's share of it (ARCHITECTURE.md, "A
/// batch run"): sums, so that a bench or a dashboard divides two readings.
fn phases(body: &mut String, state: &AppState) {
    let p = state.jobs.batch_phases();
    let s = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed) as f64 * 1e-9;
    head(body, "rig_gateway_batch_jobs_timed_total", "counter", "Batch experiments that succeeded and were timed.");
    let _ = writeln!(body, "rig_gateway_batch_jobs_timed_total {}", p.jobs.load(Ordering::Relaxed));
    head(
        body,
        "rig_gateway_batch_phase_seconds_total",
        "counter",
        "Wall time of the timed batch experiments, by phase: admission, queue, run (simulation, metrics, samples handed over), end (every write committed).",
    );
    for (phase, v) in [("admission", &p.admission_ns), ("queue", &p.queue_ns), ("run", &p.run_ns), ("end", &p.end_ns)] {
        let _ = writeln!(body, "rig_gateway_batch_phase_seconds_total{{phase=\"{phase}\"}} {:e}", s(v));
    }
    let t = state.jobs.store().op_times();
    head(body, "rig_gateway_db_op_seconds_total", "counter", "Time the writer spent applying record writes, by kind.");
    let _ = writeln!(body, "rig_gateway_db_op_seconds_total{{op=\"samples\"}} {:e}", s(&t.samples_ns));
    let _ = writeln!(body, "rig_gateway_db_op_seconds_total{{op=\"finish\"}} {:e}", s(&t.finish_ns));
    head(body, "rig_gateway_db_ops_total", "counter", "Record writes applied, by kind.");
    let _ = writeln!(body, "rig_gateway_db_ops_total{{op=\"samples\"}} {}", t.samples_ops.load(Ordering::Relaxed));
    let _ = writeln!(body, "rig_gateway_db_ops_total{{op=\"finish\"}} {}", t.finish_ops.load(Ordering::Relaxed));
}

fn storage(body: &mut String, state: &AppState) {
    let store = state.jobs.store();
    let space = store.space();
    let files = store.file_sizes();
    for (name, help, v) in [
        ("rig_gateway_storage_free_bytes", "Free bytes on the data directory's filesystem.", space.free().unwrap_or(0)),
        ("rig_gateway_storage_min_free_bytes", "New records are refused below this.", space.watermark()),
        ("rig_gateway_storage_promised_bytes", "Bytes promised to queued and running records.", space.promised()),
        ("rig_gateway_storage_database_bytes", "Size of the database file.", files.0),
        ("rig_gateway_storage_wal_bytes", "Size of the database's write-ahead log.", files.1),
        ("rig_gateway_storage_reserve", "1 while the reserve file is in place.", u64::from(space.reserve_present())),
        ("rig_gateway_storage_fault", "1 while a storage fault is set.", u64::from(store.fault().is_some())),
    ] {
        head(body, name, "gauge", help);
        let _ = writeln!(body, "{name} {v}");
    }
    head(body, "rig_gateway_storage_errors_total", "counter", "Failed writes, by kind of storage fault.");
    for (f, n) in store.errors() {
        let _ = writeln!(body, "rig_gateway_storage_errors_total{{kind=\"{}\"}} {n}", f.as_str());
    }
}

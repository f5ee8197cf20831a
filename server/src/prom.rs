//! `GET /metrics`: Prometheus text exposition of the loop's timing, the live fan-out, Zenoh,
//! jobs and the store.

use std::fmt::Write;
use std::sync::atomic::Ordering;

use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use rt_core::rt::timing::Summary;

use crate::AppState;

pub async fn handler(State(state): State<AppState>) -> impl IntoResponse {
    let mut body = String::with_capacity(8192);
    let mut rigs: Vec<_> = state.jobs.rigs().values().map(|r| (r.id.clone(), r.snapshot())).collect();
    rigs.sort_by(|a, b| a.0.cmp(&b.0));
    // One group per metric family (HELP, TYPE, then every rig's line), as the format asks.
    let family =
        |body: &mut String, name: &str, kind: &str, help: &str, value: &dyn Fn(&rt_core::rt::Snapshot) -> u64| {
            let _ = writeln!(body, "# HELP {name} {help}\n# TYPE {name} {kind}");
            for (r, s) in &rigs {
                let _ = writeln!(body, "{name}{{rig=\"{r}\"}} {}", value(s));
            }
        };
    family(&mut body, "rig_loop_ticks_total", "counter", "Ticks of the rig's real-time loop.", &|s| s.timing.ticks);
    family(&mut body, "rig_loop_overruns_total", "counter", "Ticks that woke a whole period or more late.", &|s| {
        s.timing.overruns
    });
    family(&mut body, "rig_loop_longest_overrun_streak", "gauge", "Longest run of consecutive overruns.", &|s| {
        s.timing.longest_streak
    });
    family(
        &mut body,
        "rig_loop_live_samples_dropped_total",
        "counter",
        "Live-only samples not handed to the drain (ring more than half full).",
        &|s| s.live_dropped,
    );
    family(&mut body, "rig_faulted", "gauge", "1 while the rig has a latched fault.", &|s| {
        u64::from(s.fault.is_some())
    });
    for (name, help, pick) in [
        ("rig_loop_wake_latency_seconds", "Wake-up latency of the loop (deadline to wake).", 0),
        ("rig_loop_compute_seconds", "Time spent inside the tick.", 1),
    ] {
        let _ = writeln!(body, "# HELP {name} {help}\n# TYPE {name} summary");
        for (r, s) in &rigs {
            let h = if pick == 0 { &s.timing.wake_latency } else { &s.timing.compute };
            let q = Summary::from(h);
            for (label, v) in [("0.5", q.p50), ("0.99", q.p99), ("0.999", q.p999), ("1", q.max)] {
                let _ = writeln!(body, "{name}{{rig=\"{r}\",quantile=\"{label}\"}} {:e}", v as f64 * 1e-9);
            }
            let _ = writeln!(body, "{name}_sum{{rig=\"{r}\"}} {:e}", h.sum as f64 * 1e-9);
            let _ = writeln!(body, "{name}_count{{rig=\"{r}\"}} {}", h.count);
        }
    }
    let c = &state.live.counters;
    for (name, kind, help, v) in [
        ("gateway_ws_clients", "gauge", "Open WebSocket connections.", c.ws_clients.load(Ordering::Relaxed)),
        (
            "gateway_ws_frames_sent_total",
            "counter",
            "Frames sent to WebSocket clients.",
            c.ws_frames_sent.load(Ordering::Relaxed),
        ),
        (
            "gateway_ws_frames_dropped_total",
            "counter",
            "Frames slow WebSocket clients lost (drop-oldest).",
            c.ws_frames_dropped.load(Ordering::Relaxed),
        ),
        (
            "gateway_live_batches_dropped_total",
            "counter",
            "Sample batches the live path dropped because its hub was behind.",
            c.live_batches_dropped.load(Ordering::Relaxed),
        ),
        (
            "gateway_zenoh_publications_total",
            "counter",
            "Zenoh publications (telemetry, status, events).",
            c.zenoh_publications.load(Ordering::Relaxed),
        ),
        (
            "gateway_zenoh_dropped_total",
            "counter",
            "Telemetry frames not published on Zenoh (feed full or put failed).",
            c.zenoh_dropped.load(Ordering::Relaxed),
        ),
        (
            "gateway_zenoh_queries_total",
            "counter",
            "Queries answered by the experiments queryable.",
            c.zenoh_queries.load(Ordering::Relaxed),
        ),
        ("gateway_events_total", "counter", "Experiment and rig events published.", c.events.load(Ordering::Relaxed)),
    ] {
        let _ = writeln!(body, "# HELP {name} {help}\n# TYPE {name} {kind}\n{name} {v}");
    }
    if state.config.zenoh != crate::zenoh_io::ZenohMode::Off {
        let links = state.zenoh_links().await;
        let (up, (routers, peers)) = (u8::from(links.is_some()), links.unwrap_or((0, 0)));
        let _ = writeln!(
            body,
            "# HELP gateway_zenoh_session 1 once the Zenoh session is open (client mode: the router answered).\n\
             # TYPE gateway_zenoh_session gauge\ngateway_zenoh_session {up}\n\
             # HELP gateway_zenoh_routers Zenoh routers connected now.\n# TYPE gateway_zenoh_routers gauge\n\
             gateway_zenoh_routers {routers}\n\
             # HELP gateway_zenoh_peers Zenoh peers connected now.\n# TYPE gateway_zenoh_peers gauge\n\
             gateway_zenoh_peers {peers}"
        );
    }
    let _ = writeln!(body, "# HELP gateway_jobs Experiments by status.\n# TYPE gateway_jobs gauge");
    if let Ok(counts) = state.jobs.store().counts_by_status().await {
        for (status, n) in counts {
            let _ = writeln!(body, "gateway_jobs{{status=\"{status}\"}} {n}");
        }
    }
    let w = state.jobs.store().write_stats();
    let _ = writeln!(
        body,
        "# HELP gateway_db_commit_seconds Duration of the store's group commits.\n# TYPE gateway_db_commit_seconds summary\n\
         gateway_db_commit_seconds_sum {:e}\ngateway_db_commit_seconds_count {}\n\
         # HELP gateway_db_commit_seconds_max Longest group commit.\n# TYPE gateway_db_commit_seconds_max gauge\ngateway_db_commit_seconds_max {:e}",
        w.0 as f64 * 1e-9,
        w.1,
        w.2 as f64 * 1e-9
    );
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")], body)
}

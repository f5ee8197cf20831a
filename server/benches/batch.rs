//! The batch path's overhead against rt-core alone (issue 30). Prints tables; no assertions.
//!
//!     cargo bench -p server --bench batch -- [--seconds 20] [--clients 32] [--duration 5] [--workers N] [--nice N] [--post-wait 0|1]
//!
//! In one run:
//! * rt-core alone, in this process: the paper's experiment (`ExperimentSpec::default()`,
//!   `--duration` s, the model built, the observer designed, every tick) through
//!   `runner::run_with`, without and with the one-pass metrics, and as a gateway job runs it
//!   (`runner::run_with_prepared`: the model and observer built once) with the metrics: CPU
//!   time per simulated second;
//! * the real `rig-gateway` (release) with accounts on: a student's token, quotas lifted so
//!   that none refuses, the default store (SQLite, digests). An outside client, this binary
//!   again in its own process (`--client`), keeps `--clients` jobs in flight for `--seconds`:
//!   each `POST /api/v1/experiments?wait=30` (batch: one request that answers with the
//!   ended record; `--post-wait 0`: a plain POST, then `GET /api/v1/experiments/{id}?wait=30`),
//!   and a GET with `wait` again until it ended. Jobs/s, the gateway's CPU per job (`/proc/PID/stat`), and where each
//!   job's wall time went, from `/metrics` read before and after (admission, queue, run, end;
//!   the writer's time on the samples and on the record's end, its digest included).
#![allow(clippy::print_stdout)]

mod support;

use std::hint::black_box;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rt_core::experiment::ExperimentSpec;
use rt_core::metrics::Accumulator;
use serde_json::{json, Value};
use support::*;

/// The thread's own CPU time, ns (CLOCK_THREAD_CPUTIME_ID): rt-core's runs are timed by it.
fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid out-pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Median CPU ms of each of `fs`, run in turn for about `budget` (so that all see the same
/// minutes of this shared machine), and how many runs each.
fn medians_ms(budget: Duration, fs: &mut [&mut dyn FnMut()]) -> (Vec<f64>, usize) {
    let mut vs = vec![Vec::new(); fs.len()];
    let t0 = Instant::now();
    while t0.elapsed() < budget || vs[0].len() < 20 {
        for (f, v) in fs.iter_mut().zip(vs.iter_mut()) {
            let c0 = thread_cpu_ns();
            f();
            v.push((thread_cpu_ns() - c0) as f64 / 1e6);
        }
    }
    let runs = vs[0].len();
    let med = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    (vs.into_iter().map(med).collect(), runs)
}

/// `--client`: keeps `--clients` jobs in flight for `--seconds`; prints one JSON line.
fn client_main() {
    let url = sarg("--url").expect("--url");
    let token = sarg("--token").expect("--token");
    let (clients, secs, duration) = (arg("--clients", 32) as usize, arg("--seconds", 20), arg("--duration", 5));
    // `--post-wait 1` (the default): one request a job, `POST ...?wait=30`; 0: the POST,
    // then `GET ...?wait=30`.
    let query = if arg("--post-wait", 1) != 0 { "?wait=30" } else { "" };
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let out = rt.block_on(async move {
        let c = client_with(&token);
        let done = Arc::new(AtomicUsize::new(0));
        let failed = Arc::new(AtomicUsize::new(0));
        let stop = Instant::now() + Duration::from_secs(secs);
        let body = json!({"rig": "sim", "pacing": "batch", "duration_s": duration});
        println!("started");
        let t0 = Instant::now();
        let tasks: Vec<_> = (0..clients)
            .map(|_| {
                let (c, url, body, done, failed) = (c.clone(), url.clone(), body.clone(), done.clone(), failed.clone());
                let query = query.to_string();
                tokio::spawn(async move {
                    while Instant::now() < stop {
                        let r = c.post(format!("{url}/api/v1/experiments{query}")).json(&body).send().await;
                        let Ok(r) = r else {
                            failed.fetch_add(1, Relaxed);
                            continue;
                        };
                        if r.status() != 202 && r.status() != 201 {
                            failed.fetch_add(1, Relaxed);
                            continue;
                        }
                        let v: Value = r.json().await.unwrap_or_default();
                        let Some(id) = v["id"].as_i64() else { continue };
                        if v["status"] == "succeeded" {
                            done.fetch_add(1, Relaxed);
                            continue;
                        }
                        loop {
                            let r = c.get(format!("{url}/api/v1/experiments/{id}?wait=30")).send().await;
                            let v: Value = match r {
                                Ok(r) => r.json().await.unwrap_or_default(),
                                Err(_) => break,
                            };
                            match v["status"].as_str() {
                                Some("succeeded") => {
                                    done.fetch_add(1, Relaxed);
                                    break;
                                }
                                Some("queued" | "running") => {}
                                _ => {
                                    failed.fetch_add(1, Relaxed);
                                    break;
                                }
                            }
                        }
                    }
                })
            })
            .collect();
        for t in tasks {
            let _ = t.await;
        }
        json!({"done": done.load(Relaxed), "failed": failed.load(Relaxed), "seconds": t0.elapsed().as_secs_f64()})
    });
    println!("{out}");
}

/// The sums of `/metrics` this bench divides: name{labels} -> value.
async fn sums(admin: &reqwest::Client, base: &str) -> std::collections::HashMap<String, f64> {
    let m = admin.get(format!("{base}/metrics")).send().await.unwrap().text().await.unwrap();
    m.lines()
        .filter(|l| {
            l.starts_with("rig_gateway_batch_")
                || l.starts_with("rig_gateway_db_op")
                || l.starts_with("rig_gateway_db_ops")
                || l.starts_with("rig_gateway_db_commit_seconds_sum")
                || l.starts_with("rig_gateway_db_commit_seconds_count")
                || l.starts_with("rig_gateway_db_checkpoint")
        })
        .filter_map(|l| {
            let (k, v) = l.rsplit_once(' ')?;
            Some((k.to_string(), v.parse().ok()?))
        })
        .collect()
}

fn driver_main() {
    let (secs, clients, duration) = (arg("--seconds", 20), arg("--clients", 32), arg("--duration", 5));
    let spec = ExperimentSpec { duration_s: duration as f64, ..ExperimentSpec::default() };
    let target = spec.trajectory.target();

    // rt-core alone.
    let prepared = rt_core::runner::Prepared::new(&spec);
    let (ms, runs) = medians_ms(
        Duration::from_secs(6),
        &mut [
            &mut || {
                black_box(rt_core::runner::run_with(&spec, |s| {
                    black_box(s);
                    true
                }))
                .expect("the default experiment runs");
            },
            &mut || {
                let mut acc = Accumulator::new(target);
                black_box(rt_core::runner::run_with(&spec, |s| {
                    acc.push(s);
                    true
                }))
                .expect("the default experiment runs");
                black_box(acc.finish());
            },
            // What a gateway batch job computes: the model and observer built once per arm
            // (the gateway caches them), then every tick and the metrics.
            &mut || {
                let mut acc = Accumulator::new(target);
                black_box(rt_core::runner::run_with_prepared(&spec, &prepared, |s| {
                    acc.push(s);
                    true
                }))
                .expect("the default experiment runs");
                black_box(acc.finish());
            },
        ],
    );
    let (alone, with_metrics, ticks) = (ms[0], ms[1], ms[2]);
    let per_s = |ms: f64| ms / duration as f64;

    // The gateway, from outside.
    // `--workers N` sets the gateway's batch workers (0: its default, the CPU count);
    // `--nice N` its batch_nice (default: the gateway's, 3).
    let workers = arg("--workers", 0);
    let nice = arg("--nice", 3);
    let post_wait = arg("--post-wait", 1);
    let toml = format!(
        "{}batch_nice = {nice}\n[[rigs]]\nid = \"sim\"\n[quotas]\nmax_live_jobs = 0\njobs_per_hour = 0\n",
        if workers > 0 { format!("workers = {workers}\n") } else { String::new() }
    );
    let toml = toml.as_str();
    let gw = support::start("batch", toml, &["--zenoh-listen", "off"]);
    let admin = client_with(&gw.token);
    gw.cli(&["user", "add", "ada", "--role", "student"]);
    let token = gw.cli(&["token", "create", "--user", "ada"]);
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let before = rt.block_on(sums(&admin, &gw.url));
    let pid = gw.pid().to_string();
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--client", "--url", &gw.url, "--token", &token])
        .args(["--clients", &clients.to_string(), "--seconds", &secs.to_string(), "--duration", &duration.to_string()])
        .args(["--post-wait", &post_wait.to_string()])
        .stdout(Stdio::piped())
        .spawn()
        .expect("start the client process");
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut c0 = 0.0;
    let mut t0 = std::collections::HashMap::new();
    let mut fig = Value::Null;
    for line in lines.by_ref().map_while(Result::ok) {
        if line == "started" {
            c0 = cpu_s(&pid);
            t0 = thread_cpu_s(&pid);
        } else if line.starts_with('{') {
            fig = serde_json::from_str(&line).unwrap_or_default();
            break;
        }
    }
    let cpu = cpu_s(&pid) - c0;
    let t1 = thread_cpu_s(&pid);
    let _ = child.wait();
    // A fresh client: the first one's idle connection was closed by the gateway meanwhile.
    let after = rt.block_on(sums(&client_with(&gw.token), &gw.url));
    let d = |k: &str| after.get(k).copied().unwrap_or(0.0) - before.get(k).copied().unwrap_or(0.0);
    let done = fig["done"].as_u64().unwrap_or(0);
    let jobs = d("rig_gateway_batch_jobs_timed_total").max(1.0);
    let phase = |p: &str| d(&format!("rig_gateway_batch_phase_seconds_total{{phase=\"{p}\"}}")) * 1e3 / jobs;
    let op = |p: &str| d(&format!("rig_gateway_db_op_seconds_total{{op=\"{p}\"}}")) * 1e3 / jobs;
    let per_job_cpu = cpu * 1e3 / done.max(1) as f64;

    println!("# The batch path: the gateway against rt-core alone ({duration} s experiments)");
    println!();
    println!(
        "gateway pid {pid} (release, accounts on: a student's token, quotas lifted), {} batch workers at batch_nice \
         {nice}; an outside \
         client process keeping {clients} jobs in flight for {secs} s ({}); rt-core alone: median of {runs} runs, this \
         process's thread CPU time",
        if workers > 0 { workers as usize } else { std::thread::available_parallelism().map_or(0, |n| n.get()) },
        if post_wait != 0 { "one request a job: POST ?wait=30" } else { "two requests a job: POST, then GET ?wait=30" }
    );
    println!();
    println!("| what | ms per job | ms per simulated second | x real time |");
    println!("|---|---|---|---|");
    let row = |what: &str, ms: f64| {
        println!("| {what} | {ms:.3} | {:.4} | {:.0} |", per_s(ms), 1e3 / per_s(ms).max(1e-9));
    };
    row("rt-core alone: model, design, every tick (CPU)", alone);
    row("rt-core with the one-pass metrics (CPU)", with_metrics);
    row("rt-core as a gateway job runs it: model and observer built once, every tick, the metrics (CPU)", ticks);
    row("the gateway's CPU per job, everything (from /proc)", per_job_cpu);
    println!();
    println!(
        "| phase of a gateway batch job (wall, mean over {jobs:.0} jobs) | ms per job | ms per simulated second |"
    );
    println!("|---|---|---|");
    for (what, ms) in [
        ("admission (checks, quotas, stability gate, the record stored)", phase("admission")),
        ("queue (waiting for a worker)", phase("queue")),
        ("run: simulation, metrics, samples handed to the writer", phase("run")),
        ("end: every write committed (samples, the record's end)", phase("end")),
        ("  of which the writer: samples inserted", op("samples")),
        ("  of which the writer: the record's end (status, digest)", op("finish")),
    ] {
        println!("| {what} | {ms:.3} | {:.4} |", per_s(ms));
    }
    let commits = d("rig_gateway_db_commit_seconds_count{}");
    let commit_s = d("rig_gateway_db_commit_seconds_sum{}");
    let wall = fig["seconds"].as_f64().unwrap_or(1.0);
    println!(
        "| the writer's group commits: {commits:.0} ({:.1} jobs each), mean {:.2} ms; busy {:.0} % of the run | {:.3} | {:.4} |",
        jobs / commits.max(1.0),
        commit_s * 1e3 / commits.max(1.0),
        100.0 * commit_s / wall,
        commit_s * 1e3 / jobs,
        per_s(commit_s * 1e3 / jobs)
    );
    let ckpts = d("rig_gateway_db_checkpoint_seconds_count{}");
    if ckpts > 0.0 {
        let ck_s = d("rig_gateway_db_checkpoint_seconds_sum{}");
        println!(
            "| the checkpointer (its own connection, beside the writer): {ckpts:.0} checkpoints, mean {:.2} ms; busy {:.0} % of the run | {:.3} | {:.4} |",
            ck_s * 1e3 / ckpts,
            100.0 * ck_s / wall,
            ck_s * 1e3 / jobs,
            per_s(ck_s * 1e3 / jobs)
        );
    }
    println!();
    // The gateway's CPU by thread, per job: what is rt-core's (the simulation threads) and
    // what is the gateway's own.
    let mut by_kind: std::collections::BTreeMap<&str, f64> = Default::default();
    for (tid, (name, s1)) in &t1 {
        let kind = match name.as_str() {
            n if n.starts_with("batch-sim") => "simulation threads (batch-sim-N: the ticks, metrics, encoding, digest)",
            n if n.starts_with("sqlx-sqlite") => "SQLite's connection threads (the writer, the checkpointer, reads)",
            n if n.starts_with("tokio") => "tokio's workers (HTTP, JSON, admission, the writer's task)",
            _ => "the rest (the rig's loop and drain, ...)",
        };
        *by_kind.entry(kind).or_default() += s1 - t0.get(tid).map_or(0.0, |(_, s0)| *s0);
    }
    println!("| the gateway's CPU by thread | ms per job | share |");
    println!("|---|---|---|");
    let threads: f64 = by_kind.values().sum();
    for (kind, s) in &by_kind {
        println!("| {kind} | {:.3} | {:.0} % |", s * 1e3 / done.max(1) as f64, 100.0 * s / threads.max(1e-9));
    }
    println!();
    let jps = done as f64 / fig["seconds"].as_f64().unwrap_or(1.0);
    println!(
        "Jobs/s from the outside client: **{jps:.1}** ({done} succeeded, {} failed, {:.1} s; goal >= 300). \
         Gateway CPU {:.2} cores. Gateway CPU per job / rt-core's whole experiment: **{:.2}x**, / rt-core's \
         ticks and metrics as a gateway job runs them: **{:.2}x** (goal <= 3x); the gateway end to end: \
         **{:.0}x real time** (goal >= 1 500x).",
        fig["failed"],
        fig["seconds"].as_f64().unwrap_or(0.0),
        cpu / fig["seconds"].as_f64().unwrap_or(1.0),
        per_job_cpu / alone,
        per_job_cpu / ticks,
        duration as f64 * 1e3 / per_job_cpu.max(1e-9)
    );
    support::stop(gw);
}

fn main() {
    support::driver_or_client(driver_main, client_main);
}

//! The loop pinned and isolated, against cyclictest, with the gateway under load (issue 30).
//! Prints tables; no assertions.
//!
//!     cargo bench -p server --bench pinned -- [--seconds 30] [--viewers 200] [--batch 4] [--layouts 1,0] [--spin-us N]
//!
//! One run per layout, in the order given (by default the loop on CPU 1, then on CPU 0, so
//! the cores are swapped between the two). In each, side by side:
//! * the release `rig-gateway`, its `sim` rig's loop at SCHED_FIFO 50 with its memory locked
//!   and `cpu = L`; the gateway keeps its other threads off CPU L (ARCHITECTURE.md, "The loop,
//!   pinned"), which the bench checks in `/proc` and prints;
//! * `cyclictest -t1 -p50 -i2000 -m -q -h20000 -a O` (Debian's rt-tests) on the other CPU O,
//!   at the same priority and period, memory locked, for the same number of periods;
//! * the gateway's load, all as a student with accounts on: `--viewers` live viewers of the rig
//!   in JSON at 500 Hz, in their own process (this binary again, `--client`: the fan-out
//!   bench's viewers), and `--batch` batch experiments kept in flight from this process;
//! * the loop runs a realtime job of `--seconds` (the paper's experiment), submitted at the
//!   moment cyclictest starts, once the viewers are all recording.
//!
//! The loop's figures are the job's own record (`timing.wake_latency_us`, from the loop's
//! histogram over the job: 8 buckets per octave). cyclictest's 1 us histogram is put through
//! the same buckets (`rt_core::rt::timing::Histogram`) for the ratio; its exact figures are
//! printed beside them. The loop's latency is when its tick starts against the deadline: a
//! pinned loop wakes `spin_us` early and spins to the deadline (rt-core's `SpinClock`), which
//! cyclictest does not; `--spin-us 0` measures the bare wake-up.
#![allow(clippy::print_stdout)]

mod support;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering::Relaxed};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rt_core::rt::timing::{Histogram, Summary};
use serde_json::{json, Value};
use support::*;

/// Parses cyclictest's `-h` histogram (1 us buckets): latencies in ns, and the overflows.
fn parse_cyclictest(out: &str) -> (Vec<u64>, u64) {
    let mut v = Vec::new();
    let mut overflows = 0;
    for line in out.lines() {
        if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflows = rest.split_whitespace().next().and_then(|x| x.parse().ok()).unwrap_or(0);
            continue;
        }
        let mut it = line.split_whitespace();
        if let (Some(a), Some(b), None) = (it.next(), it.next(), it.next()) {
            if let (Ok(us), Ok(n)) = (a.parse::<u64>(), b.parse::<u64>()) {
                v.extend(std::iter::repeat_n(us * 1000, n as usize));
            }
        }
    }
    // A period beyond the histogram counts as its end (20 ms): a lower bound, not left out.
    v.extend(std::iter::repeat_n(20_000_000, overflows as usize));
    (v, overflows)
}

/// Threads of `pid`: (named rt-loop and on `cpu` alone, others kept off `cpu`, others in all).
fn layout_seen(pid: u32, cpu: usize) -> (usize, usize, usize) {
    let ts = support::common::threads(pid);
    let pinned = ts.iter().filter(|(n, c)| n == "rt-loop" && c == &[cpu]).count();
    let off = ts.iter().filter(|(_, c)| !c.contains(&cpu)).count();
    (pinned, off, ts.len())
}

/// Keeps `n` batch experiments in flight until `stop`; (succeeded, failed).
async fn batch_load(c: reqwest::Client, base: String, n: usize, stop: Arc<AtomicBool>) -> (usize, usize) {
    let (done, failed) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
    let body = json!({"rig": "sim", "pacing": "batch", "duration_s": 5});
    let tasks: Vec<_> = (0..n)
        .map(|_| {
            let (c, base, body, stop, done, failed) =
                (c.clone(), base.clone(), body.clone(), stop.clone(), done.clone(), failed.clone());
            tokio::spawn(async move {
                while !stop.load(Relaxed) {
                    let r = c.post(format!("{base}/api/v1/experiments")).json(&body).send().await;
                    let Some(id) = (match r {
                        Ok(r) if r.status() == 202 => r.json::<Value>().await.ok().and_then(|v| v["id"].as_i64()),
                        _ => None,
                    }) else {
                        failed.fetch_add(1, Relaxed);
                        tokio::time::sleep(Duration::from_millis(50)).await;
                        continue;
                    };
                    let v = wait_done(&c, &base, id).await;
                    if v["status"] == "succeeded" {
                        done.fetch_add(1, Relaxed);
                    } else {
                        failed.fetch_add(1, Relaxed);
                    }
                }
            })
        })
        .collect();
    for t in tasks {
        let _ = t.await;
    }
    (done.load(Relaxed), failed.load(Relaxed))
}

struct Run {
    loop_cpu: usize,
    other: usize,
    rig: Value,
    threads: (usize, usize, usize),
    loop_us: Value,
    overruns: u64,
    cyclic: Vec<u64>,
    cyclic_overflows: u64,
    viewers: Value,
    batch: (usize, usize),
    window_s: f64,
    gateway_cores: f64,
}

fn one_layout(loop_cpu: usize, other: usize, secs: u64, viewers: u64, batch: usize, spin_us: &str) -> Run {
    let toml = format!(
        "rt_priority = 50\n[[rigs]]\nid = \"sim\"\ncpu = {loop_cpu}\n{spin_us}[quotas]\nmax_live_jobs = 0\njobs_per_hour = 0\n\
         [http]\nmax_connections_per_address = 8192\nmax_connections = 8192\n"
    );
    let gw = support::start("pinned", &toml, &["--zenoh-listen", "off"]);
    gw.cli(&["user", "add", "ada", "--role", "student"]);
    let token = gw.cli(&["token", "create", "--user", "ada"]);
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let c = client_with(&token);
    let rig: Value = rt.block_on(async {
        let v: Value = c.get(format!("{}/api/v1/rigs", gw.url)).send().await.unwrap().json().await.unwrap();
        v.as_array().and_then(|a| a.iter().find(|r| r["id"] == "sim").cloned()).unwrap_or_default()
    });
    let threads = layout_seen(gw.pid(), loop_cpu);

    // The viewers, recording for longer than the job takes (arming and settling included).
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--client", "--proto", "gw-json", "--url", &gw.ws_url(), "--token", &token])
        .args(["--n", &viewers.to_string(), "--seconds", &(secs + 8).to_string()])
        .stdout(Stdio::piped())
        .spawn()
        .expect("start the viewers' process");
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    for line in lines.by_ref().map_while(Result::ok) {
        if line == "recording" {
            break;
        }
    }

    let stop = Arc::new(AtomicBool::new(false));
    let load = rt.spawn(batch_load(c.clone(), gw.url.clone(), batch, stop.clone()));
    let pid = gw.pid().to_string();
    let c0 = cpu_s(&pid);
    let t0 = Instant::now();
    let cyclic = Command::new("cyclictest")
        .args(["-t1", "-p50", "-i2000", "-m", "-q", "-h20000", "-a", &other.to_string()])
        .args(["-l", &(secs * 500).to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn();
    let record = rt.block_on(async {
        let id = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": secs})).await;
        wait_done(&c, &gw.url, id).await
    });
    let (cyclic, cyclic_overflows) = match cyclic {
        Ok(ch) => parse_cyclictest(&String::from_utf8_lossy(&ch.wait_with_output().expect("cyclictest").stdout)),
        Err(e) => {
            println!("cyclictest did not start: {e} (apt-get install rt-tests)");
            (Vec::new(), 0)
        }
    };
    let window_s = t0.elapsed().as_secs_f64();
    let gateway_cores = (cpu_s(&pid) - c0) / window_s;
    stop.store(true, Relaxed);
    let batch = rt.block_on(load).unwrap_or_default();
    let mut viewers_fig = Value::Null;
    for line in lines.map_while(Result::ok) {
        if line.starts_with('{') {
            viewers_fig = serde_json::from_str(&line).unwrap_or_default();
            break;
        }
    }
    let _ = child.wait();
    assert_eq!(record["status"], "succeeded", "the realtime job: {record}");
    let timing = &record["timing"];
    let run = Run {
        loop_cpu,
        other,
        rig,
        threads,
        loop_us: timing["wake_latency_us"].clone(),
        overruns: timing["overruns"].as_u64().unwrap_or(0),
        cyclic,
        cyclic_overflows,
        viewers: viewers_fig,
        batch,
        window_s,
        gateway_cores,
    };
    drop(rt);
    support::stop(gw);
    run
}

fn driver_main() {
    let (secs, viewers, batch) = (arg("--seconds", 30), arg("--viewers", 200), arg("--batch", 4) as usize);
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    assert!(cpus >= 2, "the loop needs a core of its own and cyclictest another: this machine has {cpus}");
    let layouts: Vec<usize> =
        sarg("--layouts").map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect()).unwrap_or_else(|| vec![1, 0]);
    // `--spin-us N`: the rig's spin_us (default: the gateway's, 100 for a pinned simulated loop).
    let spin = sarg("--spin-us").and_then(|s| s.parse::<u32>().ok());
    let spin_key = spin.map(|n| format!("spin_us = {n}\n")).unwrap_or_default();

    println!("# The loop pinned and isolated, against cyclictest, with the gateway under load");
    println!();
    println!(
        "{secs} s per layout ({} periods of 2 ms), SCHED_FIFO 50 and memory locked for both; load: {viewers} viewers \
         of the rig (JSON, 500 Hz, own process) and {batch} batch experiments in flight; {cpus} cores; the loop's \
         spin_us {}",
        secs * 500,
        spin.map_or("100 (the default)".to_owned(), |n| n.to_string())
    );
    let mut runs = Vec::new();
    for &l in &layouts {
        let other = (0..cpus).find(|&c| c != l).unwrap_or(0);
        runs.push(one_layout(l, other, secs, viewers, batch, &spin_key));
    }
    println!();
    println!("| layout | rig's loop | gateway threads kept off the loop's CPU | gateway cores | viewers' samples/s | viewers' lost | viewers' p99 ms | batch jobs/s |");
    println!("|---|---|---|---|---|---|---|---|");
    for r in &runs {
        let v = &r.viewers;
        println!(
            "| loop CPU {}, cyclictest CPU {} | fifo {}, locked {}, pinned {} | {} of {} (rt-loop alone on CPU {}: {}) | {:.2} | {:.0} | {} | {:.1} | {:.1} (failed {}) |",
            r.loop_cpu,
            r.other,
            r.rig["realtime_scheduling"],
            r.rig["memory_locked"],
            r.rig["loop_pinned"],
            r.threads.1,
            r.threads.2 - r.threads.0,
            r.loop_cpu,
            r.threads.0 == 1,
            r.gateway_cores,
            v["samples"].as_f64().unwrap_or(0.0) / v["seconds"].as_f64().unwrap_or(1.0),
            v["lost"],
            v["p99"].as_f64().unwrap_or(f64::NAN),
            r.batch.0 as f64 / r.window_s,
            r.batch.1,
        );
    }
    println!();
    println!("| layout | contender | n | p50 us | p99 us | p99.9 us | max us |");
    println!("|---|---|---|---|---|---|---|");
    let mut ratios = Vec::new();
    for r in &runs {
        let lay = format!("loop CPU {}, cyclictest CPU {}", r.loop_cpu, r.other);
        let f = |k: &str| r.loop_us[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "| {lay} | the gateway's loop (its record; 12.5 % buckets) | {} | {:.1} | {:.1} | {:.1} | {:.1} |",
            secs * 500,
            f("p50"),
            f("p99"),
            f("p999"),
            f("max")
        );
        let mut h = Histogram::default();
        for &v in &r.cyclic {
            h.record(v);
        }
        let s = Summary::from(&h);
        let us = |v: u64| v as f64 / 1e3;
        println!(
            "| {lay} | cyclictest, same buckets | {} | {:.1} | {:.1} | {:.1} | {:.1} |",
            s.count,
            us(s.p50),
            us(s.p99),
            us(s.p999),
            us(s.max)
        );
        let mut raw = r.cyclic.clone();
        println!(
            "| {lay} | cyclictest, exact (1 us) | {} | {:.0} | {:.0} | {:.0} | {:.0} |",
            raw.len(),
            pct(&mut raw, 0.5) * 1e3,
            pct(&mut raw, 0.99) * 1e3,
            pct(&mut raw, 0.999) * 1e3,
            pct(&mut raw, 1.0) * 1e3
        );
        if r.cyclic_overflows > 0 {
            println!(
                "| {lay} | (cyclictest: {} periods beyond its 20 ms histogram, counted as 20 ms) | | | | | |",
                r.cyclic_overflows
            );
        }
        ratios.push((lay, f("p99") / us(s.p99), f("p999") / us(s.p999), r.overruns));
    }
    println!();
    for (lay, p99, p999, overruns) in ratios {
        println!("{lay}: loop / cyclictest p99 **{p99:.2}x**, p99.9 **{p999:.2}x** (goal <= 1.2x); the loop's overruns over the job: {overruns}");
    }
    // The same core, across the two runs: the loop on CPU c against cyclictest on CPU c.
    for r in &runs {
        let Some(o) = runs.iter().find(|o| o.other == r.loop_cpu) else { continue };
        let mut h = Histogram::default();
        for &v in &o.cyclic {
            h.record(v);
        }
        let s = Summary::from(&h);
        let f = |k: &str| r.loop_us[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "CPU {} (the loop there against cyclictest there, one run apart): p99 {:.1} / {:.1} us = **{:.2}x**, p99.9 {:.1} / {:.1} us = **{:.2}x**",
            r.loop_cpu,
            f("p99"),
            s.p99 as f64 / 1e3,
            f("p99") * 1e3 / s.p99.max(1) as f64,
            f("p999"),
            s.p999 as f64 / 1e3,
            f("p999") * 1e3 / s.p999.max(1) as f64
        );
    }
}

fn main() {
    support::driver_or_client(driver_main, support::viewers::client_main);
}

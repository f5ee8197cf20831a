//! The one-shot commands: `run` (headless, no server) and `submit` (against a gateway).
#![allow(clippy::print_stdout)]

use std::io::Write;
use std::time::Duration;

use rt_core::runner::run_experiment;

use super::args::{ExperimentArgs, RunArgs, SubmitArgs};
use crate::dto::{ExperimentRequest, ExperimentView, GainsDto, MetricsDto, PayloadDto, RunMode, Status, TrajectoryDto};
use crate::http::error::ApiError;

/// Why a command could not do its work.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error("{flag}: {detail}")]
    Flag { flag: &'static str, detail: String },
    #[error("{what} {path}: {source}")]
    File { what: &'static str, path: std::path::PathBuf, source: std::io::Error },
    #[error("cannot reach {url}: {source}")]
    Unreachable { url: String, source: reqwest::Error },
    #[error("the gateway's answer: {0}")]
    Http(#[from] reqwest::Error),
    #[error("the gateway's answer has no id")]
    NoId,
    #[error("encoding the output: {0}")]
    Json(#[from] serde_json::Error),
    #[error("writing the output: {0}")]
    Io(#[from] std::io::Error),
}

type CliResult<T> = Result<T, CliError>;

fn request(e: &ExperimentArgs, rig: &str) -> CliResult<ExperimentRequest> {
    let gains: GainsDto = match &e.gains_json {
        Some(j) => crate::http::extract::parse(j.as_bytes()).map_err(|err| flag_error("--gains-json", err))?,
        None => GainsDto::default(),
    };
    let trajectory: TrajectoryDto = match &e.trajectory_json {
        Some(j) => crate::http::extract::parse(j.as_bytes()).map_err(|err| flag_error("--trajectory-json", err))?,
        None => TrajectoryDto::default(),
    };
    Ok(ExperimentRequest {
        rig: rig.to_string(),
        controller: e.controller,
        gains,
        trajectory,
        payload: PayloadDto { mass_kg: e.payload_kg, inertia_kgm2: e.payload_inertia },
        duration_s: e.duration_s,
        plant: e.plant.into(),
        seed: e.seed,
        pacing: RunMode::Batch,
        owner: None,
        allow_unstable: false,
        twin: false,
    })
}

fn flag_error(flag: &'static str, e: ApiError) -> CliError {
    CliError::Flag { flag, detail: e.problem().detail }
}

/// `rig-gateway run`: exit code 0 on success, 2 on invalid parameters.
pub fn run(args: &RunArgs) -> CliResult<i32> {
    let req = request(&args.experiment, "sim")?;
    let spec = req.spec();
    let run = match run_experiment(&spec) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("invalid experiment: {e}");
            return Ok(2);
        }
    };
    if let Some(path) = &args.out {
        // The digest a gateway's record of the same run carries (ARCHITECTURE.md, "Sample blocks").
        let mut digest = crate::store::blocks::Digest::default();
        digest.update(&run.samples);
        let digest = digest.finish();
        let meta = serde_json::json!({
            "generator": format!("rig-gateway {} run", env!("CARGO_PKG_VERSION")),
            "controller": req.controller,
            "gains": req.gains,
            "derived_gains": crate::dto::DerivedGainsDto::from(run.derived),
            "trajectory": req.trajectory,
            "payload": req.payload,
            "plant": req.plant,
            "seed": req.seed,
            "duration_s": req.duration_s,
            "sample_period_s": rt_core::params::TS,
            "samples": run.samples.len(),
            "metrics": MetricsDto::from(run.metrics),
            "digest": digest,
            "model_version": rt_core::MODEL_VERSION,
            "units": "SI: s, rad, N m, V",
        });
        let mut f = std::io::BufWriter::new(std::fs::File::create(path).map_err(|source| CliError::File {
            what: "cannot create",
            path: path.clone(),
            source,
        })?);
        f.write_all(crate::export::csv_header(&meta, false).as_bytes())?;
        let mut line = String::with_capacity(160);
        for s in &run.samples {
            line.clear();
            crate::export::csv_line(&mut line, s, None);
            f.write_all(line.as_bytes())?;
        }
        f.flush()?;
    }
    let m: MetricsDto = run.metrics.into();
    println!("{}", serde_json::to_string_pretty(&m)?);
    Ok(0)
}

/// `rig-gateway submit`: exit code 0 if accepted (and, with --wait, succeeded).
pub async fn submit(args: &SubmitArgs) -> CliResult<i32> {
    let mut req = request(&args.experiment, &args.rig)?;
    req.pacing = args.pacing;
    req.owner = args.owner.clone();
    let base = args.url.trim_end_matches('/');
    let mut headers = reqwest::header::HeaderMap::new();
    if let Some(t) = &args.token {
        let v = format!("Bearer {t}")
            .parse()
            .map_err(|_| CliError::Flag { flag: "--token", detail: "not a valid header value".into() })?;
        headers.insert(reqwest::header::AUTHORIZATION, v);
    }
    let client = reqwest::Client::builder().default_headers(headers).build()?;
    let waits = args.wait || args.out.is_some();
    // Waiting, the submission itself waits for the end (201 and the record); a gateway from
    // before `?wait` on a submission ignores it and answers 202, then the long-poll waits.
    let resp = client
        .post(format!("{base}/api/v1/experiments{}", if waits { "?wait=30" } else { "" }))
        .timeout(Duration::from_secs(40))
        .json(&req)
        .send()
        .await
        .map_err(|source| CliError::Unreachable { url: base.to_string(), source })?;
    let status = resp.status();
    let body: serde_json::Value = resp.json().await.unwrap_or_default();
    if status.as_u16() != 202 && status.as_u16() != 201 {
        eprintln!("refused ({status}): {}", body["detail"].as_str().unwrap_or(&body.to_string()));
        return Ok(2);
    }
    let id = body["id"].as_i64().ok_or(CliError::NoId)?;
    eprintln!("submitted experiment {id}");
    if !waits {
        println!("{}", serde_json::to_string_pretty(&body)?);
        return Ok(0);
    }
    let ended = match status.as_u16() {
        201 => Some(serde_json::from_value::<ExperimentView>(body)?).filter(|v| v.status.is_terminal()),
        _ => None,
    };
    let view = if let Some(v) = ended {
        v
    } else {
        loop {
            let v: ExperimentView = client
                .get(format!("{base}/api/v1/experiments/{id}?wait=30"))
                .timeout(Duration::from_secs(40))
                .send()
                .await?
                .error_for_status()?
                .json()
                .await?;
            if v.status.is_terminal() {
                break v;
            }
        }
    };
    if let Some(path) = &args.out {
        let bytes = client
            .get(format!("{base}/api/v1/experiments/{id}/samples?format=csv"))
            .send()
            .await?
            .error_for_status()?
            .bytes()
            .await?;
        std::fs::write(path, &bytes).map_err(|source| CliError::File {
            what: "cannot write",
            path: path.clone(),
            source,
        })?;
    }
    println!("{}", serde_json::to_string_pretty(&view)?);
    if view.status == Status::Succeeded {
        Ok(0)
    } else {
        eprintln!("experiment {id} ended {}: {}", view.status.as_str(), view.error.as_deref().unwrap_or(""));
        Ok(1)
    }
}

/// `rig-gateway health`: 0 if the gateway at `--url` answers ready, 1 otherwise (why, on
/// stderr; the health document's status on stdout).
pub async fn health(args: &super::args::HealthArgs) -> CliResult<i32> {
    let base = args.url.trim_end_matches('/');
    let client = reqwest::Client::builder().timeout(Duration::from_secs(args.timeout_s)).build()?;
    let resp = match client.get(format!("{base}/api/v1/health")).send().await {
        Ok(r) => r,
        Err(e) => {
            eprintln!("unreachable: {base}: {e}");
            return Ok(1);
        }
    };
    let code = resp.status();
    let body: serde_json::Value = resp.json().await.unwrap_or_default();
    let status = body["status"].as_str().unwrap_or("?");
    println!("{status}");
    if code.is_success() && body["ready"] == true {
        Ok(0)
    } else {
        eprintln!("not ready ({code}): {status}");
        Ok(1)
    }
}

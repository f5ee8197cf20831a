//! The one-shot commands: `run` (headless, no server) and `submit` (against a gateway).
#![allow(clippy::print_stdout)]

use std::io::Write;
use std::time::Duration;

use anyhow::{bail, Context};
use rt_core::runner::run_experiment;

use crate::config::{ExperimentArgs, RunArgs, SubmitArgs};
use crate::dto::{
    ExperimentRequest, ExperimentView, GainsDto, MetricsDto, PacingDto, PayloadDto, Status, TrajectoryDto,
};
use crate::error::ApiError;

fn request(e: &ExperimentArgs, rig: &str) -> anyhow::Result<ExperimentRequest> {
    let controller = serde_json::from_value(serde_json::Value::String(e.controller.clone()))
        .map_err(|_| anyhow::anyhow!("--controller: must be irc, pd or irc-classic, got {:?}", e.controller))?;
    let plant = serde_json::from_value(serde_json::Value::String(e.plant.clone()))
        .map_err(|_| anyhow::anyhow!("--plant: must be table1 or eq24, got {:?}", e.plant))?;
    let gains: GainsDto = match &e.gains_json {
        Some(j) => crate::extract::parse(j.as_bytes()).map_err(|err| flag_error("--gains-json", err))?,
        None => GainsDto::default(),
    };
    let trajectory: TrajectoryDto = match &e.trajectory_json {
        Some(j) => crate::extract::parse(j.as_bytes()).map_err(|err| flag_error("--trajectory-json", err))?,
        None => TrajectoryDto::default(),
    };
    Ok(ExperimentRequest {
        rig: rig.to_string(),
        controller,
        gains,
        trajectory,
        payload: PayloadDto { mass_kg: e.payload_kg, inertia_kgm2: e.payload_inertia },
        duration_s: e.duration_s,
        plant,
        seed: e.seed,
        pacing: PacingDto::Batch,
        owner: None,
        allow_unstable: false,
    })
}

fn flag_error(flag: &str, e: ApiError) -> anyhow::Error {
    anyhow::anyhow!("{flag}: {}", e.problem().detail)
}

/// `rig-gateway run`: exit code 0 on success, 2 on invalid parameters.
pub fn run(args: &RunArgs) -> anyhow::Result<i32> {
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
            "units": "SI: s, rad, N m, V",
        });
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
        );
        f.write_all(crate::export::csv_header(&meta).as_bytes())?;
        let mut line = String::with_capacity(160);
        for s in &run.samples {
            line.clear();
            crate::export::csv_line(&mut line, s);
            f.write_all(line.as_bytes())?;
        }
        f.flush()?;
    }
    let m: MetricsDto = run.metrics.into();
    println!("{}", serde_json::to_string_pretty(&m)?);
    Ok(0)
}

/// `rig-gateway submit`: exit code 0 if accepted (and, with --wait, succeeded).
pub async fn submit(args: &SubmitArgs) -> anyhow::Result<i32> {
    let mut req = request(&args.experiment, &args.rig)?;
    req.pacing = match args.pacing.as_str() {
        "batch" => PacingDto::Batch,
        "realtime" => PacingDto::Realtime,
        other => bail!("--pacing: must be batch or realtime, got {other:?}"),
    };
    req.owner = args.owner.clone();
    let base = args.url.trim_end_matches('/');
    let client = reqwest::Client::builder().build()?;
    let resp = client
        .post(format!("{base}/api/v1/experiments"))
        .json(&req)
        .send()
        .await
        .with_context(|| format!("cannot reach {base}"))?;
    let status = resp.status();
    let body: serde_json::Value = resp.json().await.unwrap_or_default();
    if status.as_u16() != 202 {
        eprintln!("refused ({status}): {}", body["detail"].as_str().unwrap_or(&body.to_string()));
        return Ok(2);
    }
    let id = body["id"].as_i64().context("the gateway's answer has no id")?;
    eprintln!("submitted experiment {id}");
    if !(args.wait || args.out.is_some()) {
        println!("{}", serde_json::to_string_pretty(&body)?);
        return Ok(0);
    }
    let view = loop {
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
    };
    if let Some(path) = &args.out {
        let bytes = client
            .get(format!("{base}/api/v1/experiments/{id}/samples?format=csv"))
            .send()
            .await?
            .error_for_status()?
            .bytes()
            .await?;
        std::fs::write(path, &bytes).with_context(|| format!("cannot write {}", path.display()))?;
    }
    println!("{}", serde_json::to_string_pretty(&view)?);
    if view.status == Status::Succeeded {
        Ok(0)
    } else {
        eprintln!("experiment {id} ended {}: {}", view.status.as_str(), view.error.as_deref().unwrap_or(""));
        Ok(1)
    }
}

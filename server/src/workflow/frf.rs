//! The FRF of a stored record: Welch's H1 between two of its signals, with the checks that
//! make a refusal say what is wrong with the record (too short, a signal not measured, no
//! excitation).

use futures::StreamExt;
use rt_core::analysis::welch::{h1, EstimatedFrf};
use rt_core::params::TS;

use super::WorkflowError;
use crate::dto::SignalDto;
use crate::store::{ExperimentRow, Store};

/// Fewest samples per segment, and segments, an estimate may have.
pub const MIN_NPERSEG: usize = 64;
pub const MAX_NPERSEG: usize = 65_536;
/// Mean coherence over the excited band below which a record "shows no excitation".
pub const MIN_COHERENCE: f64 = 0.3;
/// The band the excitation check looks at when the record's trajectory names none, Hz.
pub const DEFAULT_BAND_HZ: [f64; 2] = [0.3, 25.0];

/// An estimate and how it was made.
#[derive(Debug, Clone)]
pub struct RecordFrf {
    pub est: EstimatedFrf,
    pub nperseg: usize,
}

/// The default segment: the power of two nearest a sixth of the record (about 11
/// half-overlapping segments), within the limits.
pub fn default_nperseg(n: usize) -> usize {
    let target = (n / 6).max(1) as f64;
    let p = target.log2().round().clamp(MIN_NPERSEG.ilog2() as f64, MAX_NPERSEG.ilog2() as f64);
    (1usize << p as u32).min((n / 2).max(MIN_NPERSEG))
}

/// The excitation band of a record: its noise or chirp trajectory's, else [`DEFAULT_BAND_HZ`].
pub fn band_of(row: &ExperimentRow) -> [f64; 2] {
    let req: serde_json::Value = serde_json::from_str(&row.request).unwrap_or_default();
    let t = &req["trajectory"];
    let f = |k: &str| t[k].as_f64();
    match t["kind"].as_str() {
        Some("noise") | Some("multisine") => [f("f_lo_hz").unwrap_or(0.3), f("f_hi_hz").unwrap_or(25.0)],
        Some("chirp") => {
            let (a, b) = (f("f0_hz").unwrap_or(0.3), f("f1_hz").unwrap_or(25.0));
            [a.min(b), a.max(b)]
        }
        _ => DEFAULT_BAND_HZ,
    }
}

/// Two signals of record `row`, read whole: refused when the samples were pruned or a
/// signal was not measured.
pub async fn load_signals(
    store: &Store,
    row: &ExperimentRow,
    input: SignalDto,
    output: SignalDto,
) -> Result<(Vec<f64>, Vec<f64>), WorkflowError> {
    let id = row.id;
    if let Some(at) = &row.samples_pruned_at {
        return Err(WorkflowError::Gone(format!(
            "the samples of experiment {id} were removed at {at} by the retention policy: its FRF cannot be estimated"
        )));
    }
    let (mut u, mut y) = (Vec::with_capacity(row.sample_count as usize), Vec::with_capacity(row.sample_count as usize));
    let mut pages = std::pin::pin!(store.samples(id));
    while let Some(p) = pages.next().await {
        for s in p? {
            u.push(input.of(&s));
            y.push(output.of(&s));
        }
    }
    for (field, sig, v) in [("input", input, &u), ("output", output, &y)] {
        if v.iter().any(|x| !x.is_finite()) {
            return Err(WorkflowError::Unfit(format!(
                "{field}: {} is not measured in experiment {id} (a real rig has no ground truth of the tip; use \
                 theta_t_est)",
                sig.as_str()
            )));
        }
    }
    Ok((u, y))
}

/// Welch's H1 of `output` over `input` for record `row`.
pub async fn record_frf(
    store: &Store,
    row: &ExperimentRow,
    input: SignalDto,
    output: SignalDto,
    nperseg: Option<u32>,
) -> Result<RecordFrf, WorkflowError> {
    let id = row.id;
    let (u, y) = load_signals(store, row, input, output).await?;
    let n = u.len();
    if n < 2 * MIN_NPERSEG {
        return Err(WorkflowError::Unfit(format!(
            "experiment {id} has {n} samples ({:.2} s): an FRF needs at least {} ({:.2} s), two segments of \
                 {MIN_NPERSEG}",
            n as f64 * TS,
            2 * MIN_NPERSEG,
            2.0 * MIN_NPERSEG as f64 * TS
        )));
    }
    let nperseg = match nperseg {
        Some(k) => {
            let k = k as usize;
            if !(MIN_NPERSEG..=MAX_NPERSEG).contains(&k) {
                return Err(WorkflowError::invalid(
                    "nperseg",
                    format!("must be an integer in [{MIN_NPERSEG}, {MAX_NPERSEG}], got {k}"),
                ));
            }
            if k > n / 2 {
                return Err(WorkflowError::Unfit(format!(
                    "nperseg: {k} is more than half of experiment {id}'s {n} samples (an estimate averages at least \
                     two segments)"
                )));
            }
            k
        }
        None => default_nperseg(n),
    };
    let est = tokio::task::spawn_blocking(move || h1(&u, &y, 1.0 / TS, nperseg))
        .await
        .map_err(|e| WorkflowError::invalid("experiment", format!("the estimate failed: {e}")))??;
    // No excitation: the input does not move, or nothing in the band is coherent.
    let band = band_of(row);
    let coh: Vec<f64> = est
        .frequency_hz
        .iter()
        .zip(&est.coherence)
        .filter(|(f, _)| **f >= band[0] && **f <= band[1])
        .map(|(_, c)| *c)
        .collect();
    let mean = if coh.is_empty() { 0.0 } else { coh.iter().sum::<f64>() / coh.len() as f64 };
    if mean < MIN_COHERENCE {
        return Err(WorkflowError::Unfit(format!(
            "experiment {id} shows no excitation of {} -> {} in {:.2}-{:.2} Hz (mean coherence {mean:.2}, needs \
                 {MIN_COHERENCE}): record a noise or chirp trajectory (Fig. 5 used noise in 0.3-25 Hz)",
            input.as_str(),
            output.as_str(),
            band[0],
            band[1]
        )));
    }
    Ok(RecordFrf { est, nperseg })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_segment_is_a_power_of_two_near_a_sixth_of_the_record() {
        assert_eq!(default_nperseg(60_000), 8192);
        assert_eq!(default_nperseg(2_500), 512);
        assert_eq!(default_nperseg(130), 64);
        assert_eq!(default_nperseg(3_000_000), MAX_NPERSEG);
    }
}

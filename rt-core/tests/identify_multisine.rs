//! The identification experiment the gateway designs (issue 26), against the arm the
//! simulation runs: at 0, 0.15 and 0.3 kg and 16 seeds each, the standard design's record
//! identified with its uncertainty. Every time: the first three modes found, their
//! frequencies within 1 % and damping ratios within 25 % of the model's, and the model called
//! reliable; over the 288 intervals (3 modes x 2 figures x 48 records), the share that holds
//! the true value is at least the stated 95 % less the binomial slack (90 %). The quick
//! design is checked at one payload for what its promise states.

use rt_core::analysis::identify::Sensor;
use rt_core::analysis::multisine::{design, identify, Identification, Quality, RecordFacts};
use rt_core::analysis::periodic::spectra;
use rt_core::experiment::ExperimentSpec;
use rt_core::params::{Payload, TS};
use rt_core::rng::Rng;
use rt_core::rt::safety::SafetyLimits;
use rt_core::runner::run_experiment;
use rt_core::trajectory::{multisine_lines, TrajectorySpec};

const MASTER_SEED: u64 = 0x26_2026_1223;
const SEEDS: usize = 16;
const PAYLOADS_KG: [f64; 3] = [0.0, 0.15, 0.3];

/// One record of the designed experiment, identified; and the model it ran on.
fn identified(mass: f64, seed: u64, quality: Quality) -> (Identification, rt_core::model::ModalModel, f64) {
    let base = ExperimentSpec { payload: Payload::new(mass), seed, ..ExperimentSpec::default() };
    let (spec, d) = design(&base, quality, &SafetyLimits::default()).unwrap();
    let run = run_experiment(&spec).unwrap();
    let TrajectorySpec::Multisine { f_lo_hz, f_hi_hz, period_s, settle_s, focus_hz, .. } = spec.trajectory else {
        panic!("not a multisine: {:?}", spec.trajectory)
    };
    let u: Vec<f64> = run.samples.iter().map(|s| s.theta_m).collect();
    let y: Vec<f64> = run.samples.iter().map(|s| s.gamma_c).collect();
    let vmax = run.samples.iter().map(|s| s.voltage.abs()).fold(0.0, f64::max);
    let lines = multisine_lines(f_lo_hz, f_hi_hz, period_s, &focus_hz);
    let sp =
        spectra(&u, &y, 1.0 / TS, (period_s / TS).round() as usize, (settle_s / TS).round() as usize, &lines).unwrap();
    let model = spec.model();
    let sensor = Sensor { gauge_gain: model.gauge_gain, filter_wc: model.filter_wc };
    let facts = RecordFacts { saturated_s: run.metrics.saturated_s };
    let id = identify(&sp, [f_lo_hz, f_hi_hz], &sensor, 5, &d.predicted_hz, facts).unwrap();
    (id, model, vmax)
}

#[derive(Default)]
struct Tally {
    intervals: usize,
    covered: usize,
    worst_f: f64,
    worst_z: f64,
}

fn check(mass: f64, seed: u64, quality: Quality, tol_f: f64, tol_z: f64, t: &mut Tally) -> Vec<String> {
    let (id, model, vmax) = identified(mass, seed, quality);
    let at = format!("{} M_P {mass} kg, seed {seed}", quality.as_str());
    let mut bad = Vec::new();
    if !id.reliable {
        bad.push(format!("{at}: called unreliable: {:?}", id.reasons));
    }
    if id.modes.len() < 3 {
        bad.push(format!("{at}: {} modes found (order misfits {:?})", id.modes.len(), id.misfit_by_order));
        return bad;
    }
    let mut line = format!("{at}: {} modes, misfit {:.2}, vmax {vmax:.2} V |", id.modes.len(), id.misfit);
    for (i, m) in model.modes.iter().take(3).enumerate() {
        let e = &id.modes[i];
        let df = (e.mode.omega - m.omega).abs() / m.omega;
        let dz = (e.mode.zeta - m.zeta).abs() / m.zeta;
        t.worst_f = t.worst_f.max(df);
        t.worst_z = t.worst_z.max(dz);
        let f_in = (e.frequency_ci_hz[0]..=e.frequency_ci_hz[1]).contains(&m.frequency_hz());
        let z_in = (e.damping_ci[0]..=e.damping_ci[1]).contains(&m.zeta);
        t.intervals += 2;
        t.covered += usize::from(f_in) + usize::from(z_in);
        line += &format!(
            " m{}: {:+.4} % [{}] zeta {:+.1} % [{}] snr {:.0} dB",
            i + 1,
            100.0 * (e.mode.omega - m.omega) / m.omega,
            if f_in { "in" } else { "OUT" },
            100.0 * (e.mode.zeta - m.zeta) / m.zeta,
            if z_in { "in" } else { "OUT" },
            10.0 * e.snr.log10()
        );
        if df > tol_f {
            bad.push(format!("{at}: mode {} frequency {} vs {} Hz", i + 1, e.mode.frequency_hz(), m.frequency_hz()));
        }
        if dz > tol_z {
            bad.push(format!("{at}: mode {} damping {} vs {}", i + 1, e.mode.zeta, m.zeta));
        }
    }
    eprintln!("{line}");
    bad
}

#[test]
fn the_designed_experiment_identifies_every_payload_and_seed_with_honest_intervals() {
    let mut rng = Rng::new(MASTER_SEED);
    let seeds: Vec<u64> = (0..SEEDS).map(|_| rng.next_u64()).collect();
    let jobs: Vec<(f64, u64)> = PAYLOADS_KG.iter().flat_map(|&m| seeds.iter().map(move |&s| (m, s))).collect();
    // Two threads: the machine's cores.
    let (bad, tally) = std::thread::scope(|sc| {
        let halves: Vec<_> = jobs
            .chunks(jobs.len().div_ceil(2))
            .map(|part| {
                sc.spawn(move || {
                    let mut t = Tally::default();
                    let bad: Vec<String> =
                        part.iter().flat_map(|&(m, s)| check(m, s, Quality::Standard, 0.01, 0.25, &mut t)).collect();
                    (bad, t)
                })
            })
            .collect();
        let mut all = (Vec::new(), Tally::default());
        for h in halves {
            let (b, t) = h.join().unwrap();
            all.0.extend(b);
            all.1.intervals += t.intervals;
            all.1.covered += t.covered;
            all.1.worst_f = all.1.worst_f.max(t.worst_f);
            all.1.worst_z = all.1.worst_z.max(t.worst_z);
        }
        all
    });
    let share = tally.covered as f64 / tally.intervals as f64;
    eprintln!(
        "standard: {} of {} intervals hold the truth ({:.1} %); worst frequency error {:.4} %, damping {:.1} %",
        tally.covered,
        tally.intervals,
        100.0 * share,
        100.0 * tally.worst_f,
        100.0 * tally.worst_z
    );
    assert!(bad.is_empty(), "{}", bad.join("\n"));
    assert_eq!(tally.intervals, 2 * 3 * jobs.len());
    assert!(share >= 0.90, "only {:.1} % of the 95 % intervals hold the truth", 100.0 * share);
}

#[test]
fn the_quick_design_keeps_its_promise() {
    let mut t = Tally::default();
    let bad: Vec<String> =
        [3u64, 5, 8].iter().flat_map(|&s| check(0.3, s, Quality::Quick, 0.002, 0.20, &mut t)).collect();
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

//! Identification of the simulated arm from a noise experiment (Fig. 5 -> Eq. 24): the modes
//! vector fitting finds in the Welch FRF of theta_m -> Gamma_c, against the rt-core model the
//! simulation runs, over several noise seeds and every payload of the paper's range. Every
//! figure of the fit is checked: each mode's frequency, damping (where the record resolves
//! it), residue and confidence, the feed-through and the fit error. The first mode is not
//! always found by this experiment (issue 26 designs a better one); what must hold is that
//! the fit then says so.

use rt_core::analysis::identify::{fit_g2, ModalFit, Sensor};
use rt_core::analysis::welch::h1;
use rt_core::controller::ControllerKind;
use rt_core::experiment::ExperimentSpec;
use rt_core::model::ModalModel;
use rt_core::params::{Payload, TS};
use rt_core::rng::Rng;
use rt_core::runner::run_experiment;
use rt_core::trajectory::TrajectorySpec;

/// The seeds of the sweep come from one master seed, so a failure names a seed that
/// reproduces it.
const MASTER_SEED: u64 = 0x1D_2026_1221;
const SEEDS: usize = 3;
const PAYLOADS_KG: [f64; 4] = [0.0, 0.1, 0.2, 0.3];

fn identify(mass: f64, seed: u64) -> (ModalFit, ModalModel) {
    let (fit, model, _) = identify_with_frf(mass, seed);
    (fit, model)
}

/// The paper's noise record at `mass` and `seed`, its Welch FRF and the fit.
fn identify_with_frf(mass: f64, seed: u64) -> (ModalFit, ModalModel, rt_core::analysis::welch::EstimatedFrf) {
    let spec = ExperimentSpec {
        controller: ControllerKind::Pd,
        trajectory: TrajectorySpec::Noise { rms_rad: 0.02, f_lo_hz: 0.3, f_hi_hz: 25.0 },
        payload: Payload::new(mass),
        duration_s: 120.0,
        seed,
        ..ExperimentSpec::default()
    };
    let run = run_experiment(&spec).unwrap();
    let u: Vec<f64> = run.samples.iter().map(|s| s.theta_m).collect();
    let y: Vec<f64> = run.samples.iter().map(|s| s.gamma_c).collect();
    let est = h1(&u, &y, 1.0 / TS, 8192).unwrap();
    let model = spec.model();
    let sensor = Sensor { gauge_gain: model.gauge_gain, filter_wc: model.filter_wc };
    let fit = fit_g2(&est.frequency_hz, &est.h, &est.coherence, [0.3, 25.0], 3, &sensor).unwrap();
    (fit, model, est)
}

/// Checks one fit against the model; returns what is wrong with it (nothing if all holds).
fn check(mass: f64, seed: u64) -> Vec<String> {
    let (fit, model) = identify(mass, seed);
    let at = format!("M_P {mass} kg, seed {seed}");
    // The fit's feed-through stands for every mode it leaves out: the model's own J_res plus
    // the static inertia (gamma^2 = r / omega^2) of the model's modes past the third.
    let j_expected = model.j_res + model.modes.iter().skip(3).map(|m| m.gamma * m.gamma).sum::<f64>();
    eprintln!("{at}: fit error {:.4}, J_res {:.6} (expected {:.6})", fit.error, fit.feedthrough, j_expected);
    let mut bad = Vec::new();
    let mut expect = |ok: bool, what: String| {
        if !ok {
            bad.push(format!("{at}: {what}"));
        }
    };
    expect(fit.modes.len() == 3, format!("{} modes, not the three asked for", fit.modes.len()));
    expect(fit.modes.windows(2).all(|w| w[0].omega < w[1].omega), "modes not by frequency".into());
    // The FRF's resolution: 500 Hz / 8192 points.
    let bin_hz = 500.0 / 8192.0;
    for (i, (f, m)) in fit.modes.iter().zip(&model.modes).enumerate() {
        let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
        let half_power_hz = 2.0 * m.zeta * m.frequency_hz();
        eprintln!(
            "  mode {}: {:.4} Hz ({:.4}), zeta {:.5} ({:.5}; half-power band {:.2} bins), r {:.4} ({:.4}), confidence {:.3}",
            i + 1,
            f.frequency_hz(),
            m.frequency_hz(),
            f.zeta,
            m.zeta,
            half_power_hz / bin_hz,
            f.residue,
            m.residue(),
            f.confidence()
        );
        let mode = format!("mode {}", i + 1);
        let accurate = rel(f.omega, m.omega) < 0.02 && rel(f.residue, m.residue()) < 0.15;
        if i == 0 {
            // The first mode (0.5-1 Hz) sits near the band's low edge (0.3 Hz) with a few
            // periods per Welch segment: across seeds and payloads its frequency is off by up
            // to 13 %. The fit must say so: a first mode it got wrong has a low confidence
            // (every one in this sweep is under 0.25, right or wrong).
            expect(accurate || f.confidence() < 0.3, format!("{mode}: wrong, yet confidence {}", f.confidence()));
        } else {
            // The modes above it are found every time: frequency within 2 % (a bin and a half
            // at 5 Hz, far less at 15-18 Hz), residue (Eq. 24's numerator) within 15 %.
            expect(
                accurate,
                format!(
                    "{mode}: {} vs {} Hz, residue {} vs {}",
                    f.frequency_hz(),
                    m.frequency_hz(),
                    f.residue,
                    m.residue()
                ),
            );
            // The twin of the first mode's flag: a mode found is not flagged (0.39 to 0.88 in
            // the sweep), so the confidence tells the good modes from the doubtful one.
            expect(f.confidence() >= 0.3, format!("{mode}: found, yet confidence {}", f.confidence()));
        }
        expect(f.zeta > 0.0 && f.zeta < 0.05, format!("{mode}: zeta {} is not a lightly damped mode", f.zeta));
        if half_power_hz >= 0.8 * bin_hz {
            // A peak about a bin wide or wider is resolved: its damping within a factor of 2.
            // Narrower ones (the first two modes here: 0.1-0.7 bins) are not resolved by the
            // Welch segments (8192 samples, 16 s: 0.061 Hz bins), and their damping is not
            // checked beyond being light.
            let q = f.zeta / m.zeta;
            expect((0.5..2.0).contains(&q), format!("{mode}: zeta {} vs {}", f.zeta, m.zeta));
        }
        // The confidence is what the documentation says: the coherence around the mode less
        // the misfit there.
        let c = f.coherence * (1.0 - f.local_error.min(1.0));
        expect(
            (f.confidence() - c).abs() < 1e-12 && (0.0..=1.0).contains(&c),
            format!("{mode}: confidence {}", f.confidence()),
        );
    }
    // Within a factor of 2 (the sweep: 0.8 to 1.6 times).
    let q = fit.feedthrough / j_expected;
    expect((0.5..2.0).contains(&q), format!("J_res {} vs the {j_expected} the left-out modes have", fit.feedthrough));
    // The relative misfit over the band: 0.13 to 0.27 in the sweep, most of it around the
    // first mode.
    expect(fit.error > 0.0 && fit.error < 0.3, format!("fit error {}", fit.error));
    bad
}

#[test]
fn identification_recovers_the_arm_for_every_payload_and_several_seeds() {
    let mut rng = Rng::new(MASTER_SEED);
    let seeds: Vec<u64> = (0..SEEDS).map(|_| rng.next_u64()).collect();
    let bad: Vec<String> = PAYLOADS_KG.iter().flat_map(|&m| seeds.iter().flat_map(move |&s| check(m, s))).collect();
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// The paper's noise input, 16 seeds at 0 and 0.3 kg (issue 26): a model fitted to its
/// Welch FRF is either right (the first three modes within 3 %) or marked unreliable with a
/// reason; never a wrong model called reliable. (With 16 s segments the peaks are narrower
/// than two bins, so every one of these is marked: its damping is the window's.)
#[test]
fn a_noise_records_model_is_right_or_marked_unreliable_never_wrong_and_trusted() {
    use rt_core::analysis::multisine::assess_welch;
    let mut rng = Rng::new(MASTER_SEED ^ 26);
    let mut wrong = 0;
    let mut marked = 0;
    let mut bad = Vec::new();
    for mass in [0.0, 0.3] {
        for _ in 0..16 {
            let seed = rng.next_u64();
            let (fit, model, est) = identify_with_frf(mass, seed);
            let predicted: Vec<f64> = model.modes.iter().take(3).map(|m| m.frequency_hz()).collect();
            let est_bin = 500.0 / 8192.0;
            let reasons = assess_welch(&fit, &est.frequency_hz, &est.coherence, est_bin, [0.3, 25.0], &predicted);
            let right = fit.modes.len() >= 3
                && model.modes.iter().take(3).zip(&fit.modes).all(|(m, f)| (f.omega - m.omega).abs() / m.omega <= 0.03);
            wrong += usize::from(!right);
            marked += usize::from(!reasons.is_empty());
            if !right && reasons.is_empty() {
                bad.push(format!("M_P {mass} kg, seed {seed}: wrong ({:?}) and called reliable", fit.modes));
            }
            for r in &reasons {
                if r.message.is_empty() || r.advice.is_empty() {
                    bad.push(format!("M_P {mass} kg, seed {seed}: a reason without words: {r:?}"));
                }
            }
        }
    }
    eprintln!("noise records: {wrong} of 32 wrong, {marked} of 32 marked unreliable");
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

//! Live telemetry wire formats (schema version 1), shared by WebSocket and Zenoh.
//!
//! JSON telemetry frame:
//!
//! ```text
//!     {"type": "samples", "v": 1, "rig": "sim", "stream": "full" | "decimated",
//!      "mono_ns": 123,           // CLOCK_MONOTONIC of the first sample's tick (latency figures)
//!      "samples": [ {"tick", "experiment", "phase", "t", "seq", "theta_t_ref", "theta_m_ref",
//!                    "theta_m", "theta_t", "theta_t_est", "gamma_c", "voltage", "flags"} ]}   // full
//!      "windows": [ {"tick", "experiment", "t", "seq", "n", "flags",
//!                    "min": {theta_t_ref..voltage}, "max": {...}} ]}                        // decimated
//! ```
//!
//! A decimated window summarises `n` consecutive samples (10 at 50 Hz) by the minimum and
//! maximum of each signal, so vibration peaks stay visible at a tenth of the rate. NaN
//! (ground truth on a real rig, references while idle) is null.
//!
//! Binary frame (WebSocket `"format": "binary"`), little-endian:
//!
//! ```text
//!     magic "RGT1" | kind u8 (1 full, 2 decimated) | 3 reserved bytes | count u32 | mono_ns u64
//!     full record (104 B):  tick u64, experiment u64, phase u8 + 7 pad, t f64, seq u64,
//!                          theta_t_ref, theta_m_ref, theta_m, theta_t, theta_t_est, gamma_c,
//!                          voltage (f64 each), flags u32 + 4 pad
//!     window record (152 B): tick u64, experiment u64, t f64, seq u64, n u32, flags u32,
//!                          min of the 7 signals (f64), max of the 7 signals (f64)
//! ```
//!
//! The rig name is not repeated in binary frames: a connection subscribes to one rig.
//!
//! `flags` bits: 1 saturated (|V| > V_max), 2 overrun (the tick woke late), 4 safety (the
//! supervisor overrode the controller), 8 gap (the gateway's live path lost samples just
//! before this one; live frames only, never in a stored record).
//!
//! Live telemetry is lossy by design (WebSocket drop-oldest, Zenoh congestion control Drop);
//! the stored record never is. `tick` counts every loop period of a rig, so a subscriber
//! finds what it lost as a gap in `tick` between consecutive samples (full rate) or windows
//! (decimated: consecutive windows differ by `n`). Losses inside the gateway also set the
//! gap flag; a WebSocket viewer that fell behind gets a lag notice; Zenoh, which discards
//! inside its transport, tells no one: count the gaps in `tick`.

use crate::domain::ExperimentId;
pub use crate::dto::{Signals, SIGNALS};
use rt_core::rt::{LoopSample, Phase};
use serde::{Deserialize, Serialize};

pub const VERSION: u32 = 1;
pub const MAGIC: &[u8; 4] = b"RGT1";
pub const FULL_RECORD: usize = 104;
pub const WINDOW_RECORD: usize = 152;

pub fn phase_code(p: Phase) -> u8 {
    match p {
        Phase::Idle => 0,
        Phase::Arming => 1,
        Phase::Running => 2,
        Phase::Settling => 3,
        Phase::Stopping => 4,
        Phase::Faulted => 5,
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WireSample {
    pub tick: u64,
    /// Experiment whose record this sample is part of; null for live-only samples.
    pub experiment: Option<u64>,
    pub phase: String,
    pub t: f64,
    pub seq: u64,
    #[serde(flatten)]
    pub signals: Signals,
    pub flags: u32,
}

impl From<&LoopSample> for WireSample {
    fn from(l: &LoopSample) -> Self {
        let s = &l.sample;
        Self {
            tick: l.tick,
            experiment: (l.experiment != 0).then_some(l.experiment),
            phase: l.phase.as_str().into(),
            t: s.t,
            seq: s.seq,
            signals: l.sample.signals().into(),
            flags: s.flags,
        }
    }
}

/// Min/max envelope of consecutive samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    pub tick: u64,
    pub experiment: u64,
    pub t: f64,
    pub seq: u64,
    pub n: u32,
    pub flags: u32,
    pub min: [f64; SIGNALS],
    pub max: [f64; SIGNALS],
}

impl Window {
    pub fn start(l: &LoopSample) -> Self {
        let v = l.sample.signals();
        Self {
            tick: l.tick,
            experiment: l.experiment,
            t: l.sample.t,
            seq: l.sample.seq,
            n: 1,
            flags: l.sample.flags,
            min: v,
            max: v,
        }
    }
    pub fn add(&mut self, l: &LoopSample) {
        for ((lo, hi), x) in self.min.iter_mut().zip(self.max.iter_mut()).zip(l.sample.signals()) {
            // NaN-aware: a NaN never wins against a number.
            *lo = if lo.is_nan() { x } else { lo.min(x) };
            *hi = if hi.is_nan() { x } else { hi.max(x) };
        }
        self.n += 1;
        self.flags |= l.sample.flags;
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WireWindow {
    pub tick: u64,
    pub experiment: Option<u64>,
    pub t: f64,
    pub seq: u64,
    pub n: u32,
    pub flags: u32,
    pub min: Signals,
    pub max: Signals,
}

impl From<&Window> for WireWindow {
    fn from(w: &Window) -> Self {
        Self {
            tick: w.tick,
            experiment: (w.experiment != 0).then_some(w.experiment),
            t: w.t,
            seq: w.seq,
            n: w.n,
            flags: w.flags,
            min: w.min.into(),
            max: w.max.into(),
        }
    }
}

/// A JSON telemetry frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JsonFrame {
    #[serde(rename = "type")]
    pub kind: String,
    pub v: u32,
    pub rig: String,
    pub stream: String,
    pub mono_ns: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub samples: Option<Vec<WireSample>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub windows: Option<Vec<WireWindow>>,
}

pub fn json_full(rig: &str, batch: &[LoopSample]) -> String {
    let f = JsonFrame {
        kind: "samples".into(),
        v: VERSION,
        rig: rig.into(),
        stream: "full".into(),
        mono_ns: batch.first().map_or(0, |s| s.wake_ns),
        samples: Some(batch.iter().map(WireSample::from).collect()),
        windows: None,
    };
    serde_json::to_string(&f).unwrap_or_default()
}

pub fn json_decimated(rig: &str, windows: &[Window], mono_ns: u64) -> String {
    let f = JsonFrame {
        kind: "samples".into(),
        v: VERSION,
        rig: rig.into(),
        stream: "decimated".into(),
        mono_ns,
        samples: None,
        windows: Some(windows.iter().map(WireWindow::from).collect()),
    };
    serde_json::to_string(&f).unwrap_or_default()
}

fn header(kind: u8, count: usize, mono_ns: u64, cap: usize) -> Vec<u8> {
    let mut v = Vec::with_capacity(20 + cap);
    v.extend_from_slice(MAGIC);
    v.extend_from_slice(&[kind, 0, 0, 0]);
    v.extend_from_slice(&(count as u32).to_le_bytes());
    v.extend_from_slice(&mono_ns.to_le_bytes());
    v
}

pub fn binary_full(batch: &[LoopSample]) -> Vec<u8> {
    let mut v = header(1, batch.len(), batch.first().map_or(0, |s| s.wake_ns), batch.len() * FULL_RECORD);
    for l in batch {
        v.extend_from_slice(&l.tick.to_le_bytes());
        v.extend_from_slice(&l.experiment.to_le_bytes());
        v.extend_from_slice(&[phase_code(l.phase), 0, 0, 0, 0, 0, 0, 0]);
        v.extend_from_slice(&l.sample.t.to_le_bytes());
        v.extend_from_slice(&l.sample.seq.to_le_bytes());
        for x in l.sample.signals() {
            v.extend_from_slice(&x.to_le_bytes());
        }
        v.extend_from_slice(&l.sample.flags.to_le_bytes());
        v.extend_from_slice(&[0; 4]);
    }
    v
}

pub fn binary_decimated(windows: &[Window], mono_ns: u64) -> Vec<u8> {
    let mut v = header(2, windows.len(), mono_ns, windows.len() * WINDOW_RECORD);
    for w in windows {
        v.extend_from_slice(&w.tick.to_le_bytes());
        v.extend_from_slice(&w.experiment.to_le_bytes());
        v.extend_from_slice(&w.t.to_le_bytes());
        v.extend_from_slice(&w.seq.to_le_bytes());
        v.extend_from_slice(&w.n.to_le_bytes());
        v.extend_from_slice(&w.flags.to_le_bytes());
        for x in w.min.iter().chain(&w.max) {
            v.extend_from_slice(&x.to_le_bytes());
        }
    }
    v
}

/// A full-rate record of a binary frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BinarySample {
    pub tick: u64,
    pub experiment: u64,
    pub phase: u8,
    pub t: f64,
    pub seq: u64,
    pub signals: [f64; SIGNALS],
    pub flags: u32,
}

/// A decoded binary frame (for clients and tests).
#[derive(Debug, Clone, PartialEq)]
pub enum BinaryFrame {
    Full { mono_ns: u64, samples: Vec<BinarySample> },
    Decimated { mono_ns: u64, windows: Vec<Window> },
}

pub fn decode_binary(b: &[u8]) -> Option<BinaryFrame> {
    if b.len() < 20 || &b[..4] != MAGIC {
        return None;
    }
    let u64_at = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().unwrap());
    let f64_at = |i: usize| f64::from_le_bytes(b[i..i + 8].try_into().unwrap());
    let u32_at = |i: usize| u32::from_le_bytes(b[i..i + 4].try_into().unwrap());
    let count = u32_at(8) as usize;
    let mono_ns = u64_at(12);
    match b[4] {
        1 if b.len() == 20 + count * FULL_RECORD => Some(BinaryFrame::Full {
            mono_ns,
            samples: (0..count)
                .map(|k| {
                    let o = 20 + k * FULL_RECORD;
                    let mut sig = [0.0; SIGNALS];
                    for (i, s) in sig.iter_mut().enumerate() {
                        *s = f64_at(o + 40 + 8 * i);
                    }
                    BinarySample {
                        tick: u64_at(o),
                        experiment: u64_at(o + 8),
                        phase: b[o + 16],
                        t: f64_at(o + 24),
                        seq: u64_at(o + 32),
                        signals: sig,
                        flags: u32_at(o + 96),
                    }
                })
                .collect(),
        }),
        2 if b.len() == 20 + count * WINDOW_RECORD => Some(BinaryFrame::Decimated {
            mono_ns,
            windows: (0..count)
                .map(|k| {
                    let o = 20 + k * WINDOW_RECORD;
                    let mut min = [0.0; SIGNALS];
                    let mut max = [0.0; SIGNALS];
                    for i in 0..SIGNALS {
                        min[i] = f64_at(o + 40 + 8 * i);
                        max[i] = f64_at(o + 40 + 8 * (SIGNALS + i));
                    }
                    Window {
                        tick: u64_at(o),
                        experiment: u64_at(o + 8),
                        t: f64_at(o + 16),
                        seq: u64_at(o + 24),
                        n: u32_at(o + 32),
                        flags: u32_at(o + 36),
                        min,
                        max,
                    }
                })
                .collect(),
        }),
        _ => None,
    }
}

/// An experiment or rig event (JSON on WebSocket and Zenoh).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventFrame {
    #[serde(rename = "type")]
    pub kind: String,
    pub v: u32,
    pub rig: String,
    /// queued, started, progress, trip, finished, rig-state.
    pub event: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub experiment: Option<ExperimentId>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub status: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub progress: Option<f64>,
    #[serde(default, skip_serializing_if = "serde_json::Value::is_null")]
    pub detail: serde_json::Value,
    /// Wall-clock time, RFC 3339.
    pub at: String,
}

impl EventFrame {
    pub fn new(rig: &str, event: &str, experiment: Option<ExperimentId>) -> Self {
        Self {
            kind: "event".into(),
            v: VERSION,
            rig: rig.into(),
            event: event.into(),
            experiment,
            status: None,
            progress: None,
            detail: serde_json::Value::Null,
            at: crate::time::now_rfc3339(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rt_core::sample::Sample;

    fn ls(k: u64, x: f64) -> LoopSample {
        LoopSample {
            tick: 100 + k,
            wake_ns: 5_000 + k,
            experiment: 7,
            phase: Phase::Running,
            sample: Sample {
                t: k as f64 * 0.002,
                seq: k,
                theta_m: x,
                theta_t: -x,
                gamma_c: f64::NAN,
                flags: 1,
                ..Sample::default()
            },
        }
    }

    #[test]
    fn json_frames_round_trip() {
        let batch: Vec<LoopSample> = (0..3).map(|k| ls(k, k as f64 * 0.1)).collect();
        let f: JsonFrame = serde_json::from_str(&json_full("sim", &batch)).unwrap();
        assert_eq!(f.v, 1);
        assert_eq!(f.mono_ns, 5_000);
        let s = f.samples.clone().unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(s[2].signals.theta_m, Some(0.2f64));
        assert_eq!(s[2].signals.gamma_c, None);
        assert_eq!(s[0].experiment, Some(7));
        assert_eq!(
            serde_json::from_str::<JsonFrame>(
                &serde_json::to_string(&JsonFrame { samples: Some(s.clone()), ..f.clone() }).unwrap()
            )
            .unwrap()
            .samples
            .unwrap(),
            s
        );
    }

    #[test]
    fn binary_frames_round_trip_and_windows_keep_the_envelope() {
        let batch: Vec<LoopSample> = (0..10).map(|k| ls(k, (k as f64 - 4.5).powi(2))).collect();
        match decode_binary(&binary_full(&batch)).unwrap() {
            BinaryFrame::Full { mono_ns, samples } => {
                assert_eq!(mono_ns, 5_000);
                assert_eq!(samples.len(), 10);
                assert_eq!(samples[3].tick, 103);
                assert_eq!(samples[3].phase, 2);
                assert_eq!(samples[3].signals[2].to_bits(), batch[3].sample.theta_m.to_bits());
                assert_eq!(samples[9].flags, 1);
            }
            other => panic!("{other:?}"),
        }
        let mut w = Window::start(&batch[0]);
        for l in &batch[1..] {
            w.add(l);
        }
        assert_eq!((w.n, w.min[2], w.max[2], w.min[3], w.max[3]), (10, 0.25, 20.25, -20.25, -0.25));
        assert!(w.min[5].is_nan(), "all-NaN signal stays NaN");
        match decode_binary(&binary_decimated(&[w], 9)).unwrap() {
            BinaryFrame::Decimated { windows, .. } => assert_eq!(windows[0].max[2], 20.25),
            other => panic!("{other:?}"),
        }
        let j: JsonFrame = serde_json::from_str(&json_decimated("sim", &[w], 9)).unwrap();
        assert_eq!(j.windows.unwrap()[0].min.theta_m, Some(0.25));
        assert!(decode_binary(b"nope").is_none());
    }
}

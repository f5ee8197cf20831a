//! The rig emulator: the simulated arm of rt-core behind the I/O node protocol, with the
//! fault grammar of [`faults`]. A lab rehearses with it before the arm is wired; the tests
//! drive the gateway's hardware path with it.
//!
//! [`Emulator`] is the node without its I/O and its clock (the `rig-emulator` binary adds the
//! UDP socket or the pseudo-terminal and the 500 Hz timer): [`Emulator::tick`] is the timer
//! interrupt (advance the arm one period under the voltage in force, sample, emit the
//! measurement frame through the faults), [`Emulator::on_frame`] a received command.
//! Node time is ticks x 2 ms since boot, never the host's clock, so a run with a given seed
//! is the same tick for tick however the host schedules it.

pub mod faults;
pub mod process;
pub mod pty;

use rig_proto::node::{CommandOutcome, Node};
use rig_proto::{Command, Frame, MEASUREMENT_LEN};
use rt_core::experiment::ExperimentSpec;
use rt_core::params::Payload;
use rt_core::rng::Rng;
use rt_core::sim::{SimArm, DEFAULT_SUBSTEPS};
use serde::Serialize;

pub use faults::FaultSpec;
use faults::{ticks, GLITCH_COUNTS};

/// How to emulate.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    pub payload: Payload,
    /// Seeds the arm's sensor noise and the fault draws.
    pub seed: u64,
    pub faults: FaultSpec,
    /// The node's watchdog, periods (the protocol's 5 unless rehearsing on a slow host).
    pub watchdog_periods: u32,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            payload: Payload::default(),
            seed: 1,
            faults: FaultSpec::parse("").expect("no faults"),
            watchdog_periods: rig_proto::node::WATCHDOG_PERIODS,
        }
    }
}

/// A state change, printed as one JSON line by the binary.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// The first valid command since boot.
    Connected { tick: u32 },
    /// The amplifier was enabled or disabled.
    Motor { motor: &'static str, tick: u32 },
    /// The watchdog latched: no valid command for `periods` periods.
    Watchdog { motor: &'static str, tick: u32, periods: u32, last_command_tick: u32 },
    /// A command with `CLEAR_LATCH` released the watchdog.
    Cleared { tick: u32 },
    /// A one-shot fault of `--faults` fired.
    Fault { fault: &'static str, tick: u32 },
    /// A silence ended.
    SilenceEnd { tick: u32 },
}

/// Frames and commands counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct EmuCounters {
    pub ticks: u64,
    pub sent: u64,
    pub lost: u64,
    pub duplicated: u64,
    pub reordered: u64,
    pub corrupted: u64,
    pub commands: u64,
    pub stale_commands: u64,
    pub bad_frames: u64,
}

/// A frame to send, `delay_us` after the tick that made it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outgoing {
    pub bytes: [u8; MEASUREMENT_LEN],
    pub delay_us: u64,
}

/// The emulated node and arm.
#[derive(Debug)]
pub struct Emulator {
    cfg: EmulatorConfig,
    node: Node,
    arm: SimArm,
    rng: Rng,
    /// Ticks since the emulator started (across reboots).
    abs: u64,
    /// `abs` at the last boot.
    boot_abs: u64,
    /// `abs` at the first command that enabled the amplifier (the fault times count from
    /// here: "2 s into the first experiment").
    first_cmd: Option<u64>,
    connected: bool,
    seq: u16,
    stuck: Option<(i32, u16)>,
    silent_until: Option<u64>,
    held: Option<[u8; MEASUREMENT_LEN]>,
    applied_v: f64,
    motor_on: bool,
    pub counters: EmuCounters,
}

impl Emulator {
    pub fn new(cfg: EmulatorConfig) -> Result<Self, crate::HwError> {
        cfg.payload.validate().map_err(|e| crate::HwError::invalid(e.field, e.reason))?;
        let spec = ExperimentSpec { payload: cfg.payload, seed: cfg.seed, ..ExperimentSpec::default() };
        let arm = SimArm::from_model(&spec.model(), &spec.arm, &spec.sensors, cfg.seed, DEFAULT_SUBSTEPS);
        Ok(Self {
            node: Node::new(cfg.watchdog_periods),
            rng: Rng::new(cfg.seed ^ 0x5EED_FA17),
            cfg,
            arm,
            abs: 0,
            boot_abs: 0,
            first_cmd: None,
            connected: false,
            seq: 0,
            stuck: None,
            silent_until: None,
            held: None,
            applied_v: 0.0,
            motor_on: false,
            counters: EmuCounters::default(),
        })
    }

    /// The simulated arm (its true state).
    pub fn arm(&self) -> &SimArm {
        &self.arm
    }

    pub fn node(&self) -> &Node {
        &self.node
    }

    /// The command for the tick just sent has been applied (the lockstep mode ticks on).
    pub fn answered(&self) -> bool {
        self.node.last_valid().is_some_and(|t| Some(t) == self.current_tick())
    }

    fn current_tick(&self) -> Option<u32> {
        (self.abs > 0).then(|| (self.abs - 1 - self.boot_abs) as u32)
    }

    fn at(&self, s: Option<f64>) -> bool {
        match (s, self.first_cmd) {
            (Some(s), Some(first)) => self.abs == first + ticks(s).max(1),
            _ => false,
        }
    }

    fn motor(&mut self, tick: u32, events: &mut Vec<Event>) {
        let on = self.node.output().enabled;
        if on != self.motor_on {
            self.motor_on = on;
            events.push(Event::Motor { motor: if on { "enabled" } else { "disabled" }, tick });
        }
    }

    /// The node's timer fired.
    pub fn tick(&mut self, out: &mut Vec<Outgoing>, events: &mut Vec<Event>) {
        if self.abs > 0 {
            let o = self.node.output();
            let v = if o.enabled { f64::from(o.voltage_mv) / 1000.0 } else { 0.0 };
            self.applied_v = self.arm.apply(v);
        }
        let f = self.cfg.faults;
        self.abs += 1;
        self.counters.ticks += 1;
        if self.at(f.reboot_at_s) {
            // A power cycle of the node (not of the arm): tick and time restart, amplifier off.
            self.node = Node::new(self.cfg.watchdog_periods);
            self.boot_abs = self.abs - 1;
            self.applied_v = 0.0;
            events.push(Event::Fault { fault: "reboot", tick: 0 });
        }
        let (tick, wd) = self.node.begin_tick();
        if let Some(w) = wd {
            self.motor_on = false;
            events.push(Event::Watchdog {
                motor: "disabled",
                tick,
                periods: w.periods,
                last_command_tick: tick.wrapping_sub(w.periods),
            });
        }
        self.motor(tick, events);
        let time_us = (self.abs - 1 - self.boot_abs) * 2000;

        let raw = self.arm.measure_raw();
        if self.at(f.stuck_sensor_at_s) {
            self.stuck = Some((raw.code, self.seq));
            events.push(Event::Fault { fault: "stuck_sensor", tick });
        }
        let (code, seq) = match self.stuck {
            Some(s) => s,
            None => {
                self.seq = self.seq.wrapping_add(1);
                (raw.code, self.seq)
            }
        };
        let mut encoder = raw.counts as i32;
        if self.at(f.glitch_at_s) {
            encoder = encoder.wrapping_add(GLITCH_COUNTS);
            events.push(Event::Fault { fault: "glitch", tick });
        }
        let mut m = self.node.measurement(time_us, encoder, code, seq, 0);
        m.applied_mv = if m.status & rig_proto::frame::status::AMP_ENABLED != 0 {
            (self.applied_v * 1000.0).round() as i16
        } else {
            0
        };

        if self.at(f.silence_at_s) {
            self.silent_until = Some(self.abs + ticks(f.silence_for_s));
            events.push(Event::Fault { fault: "silence", tick });
        }
        if let Some(until) = self.silent_until {
            if self.abs < until {
                self.counters.lost += 1;
                return;
            }
            self.silent_until = None;
            events.push(Event::SilenceEnd { tick });
        }
        self.emit(m.encode(), out);
    }

    /// A measurement frame through the per-frame faults.
    fn emit(&mut self, mut bytes: [u8; MEASUREMENT_LEN], out: &mut Vec<Outgoing>) {
        let f = self.cfg.faults;
        if f.loss > 0.0 && self.rng.uniform() < f.loss {
            self.counters.lost += 1;
            return;
        }
        if f.corrupt > 0.0 && self.rng.uniform() < f.corrupt {
            let i = (self.rng.next_u64() % MEASUREMENT_LEN as u64) as usize;
            bytes[i] ^= 1 + (self.rng.next_u64() % 255) as u8;
            self.counters.corrupted += 1;
        }
        let delay = |rng: &mut Rng| ((f.delay_ms + f.jitter_ms * rng.uniform()) * 1000.0) as u64;
        if f.reorder > 0.0 && self.held.is_none() && self.rng.uniform() < f.reorder {
            self.held = Some(bytes);
            self.counters.reordered += 1;
            return;
        }
        let d = delay(&mut self.rng);
        out.push(Outgoing { bytes, delay_us: d });
        self.counters.sent += 1;
        if let Some(h) = self.held.take() {
            out.push(Outgoing { bytes: h, delay_us: d });
            self.counters.sent += 1;
        }
        if f.dup > 0.0 && self.rng.uniform() < f.dup {
            out.push(Outgoing { bytes, delay_us: d });
            self.counters.duplicated += 1;
            self.counters.sent += 1;
        }
    }

    /// Bytes that arrived from the gateway (one decoded frame). Returns whether it was a
    /// command frame (a UDP node learns the gateway's address from it).
    pub fn on_frame(&mut self, bytes: &[u8], events: &mut Vec<Event>) -> bool {
        let cmd: Command = match Frame::decode(bytes) {
            Ok(Frame::Command(c)) => c,
            _ => {
                self.counters.bad_frames += 1;
                return false;
            }
        };
        self.counters.commands += 1;
        let tick = self.current_tick().unwrap_or(0);
        match self.node.on_command(&cmd) {
            CommandOutcome::Stale => self.counters.stale_commands += 1,
            outcome => {
                if !self.connected {
                    self.connected = true;
                    events.push(Event::Connected { tick });
                }
                if self.first_cmd.is_none() && self.node.output().enabled {
                    self.first_cmd = Some(self.abs);
                }
                if matches!(outcome, CommandOutcome::Cleared(_)) {
                    events.push(Event::Cleared { tick });
                }
            }
        }
        self.motor(tick, events);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_proto::frame::flags;
    use rig_proto::Measurement;

    fn decode(o: &Outgoing) -> Measurement {
        match Frame::decode(&o.bytes) {
            Ok(Frame::Measurement(m)) => m,
            other => panic!("{other:?}"),
        }
    }

    fn answer(e: &mut Emulator, m: &Measurement, mv: i16, ev: &mut Vec<Event>) {
        let c = Command { flags: flags::ENABLE, answers_tick: m.tick, voltage_mv: mv };
        assert!(e.on_frame(&c.encode(), ev));
    }

    #[test]
    fn ticks_answer_and_drive_the_arm() {
        let mut e = Emulator::new(EmulatorConfig::default()).unwrap();
        let (mut out, mut ev) = (Vec::new(), Vec::new());
        for k in 0..200u32 {
            out.clear();
            e.tick(&mut out, &mut ev);
            assert_eq!(out.len(), 1);
            let m = decode(&out[0]);
            assert_eq!((m.tick, m.time_us), (k, u64::from(k) * 2000));
            answer(&mut e, &m, 2000, &mut ev);
            assert!(e.answered());
        }
        assert!(e.arm().truth().theta_m > 0.01, "2 V for 0.4 s turns the joint");
        assert_eq!(ev[0], Event::Connected { tick: 0 });
        assert_eq!(ev[1], Event::Motor { motor: "enabled", tick: 0 });
        assert_eq!(e.counters.stale_commands, 0);
    }

    #[test]
    fn the_watchdog_reports_five_periods_after_the_last_command() {
        let mut e = Emulator::new(EmulatorConfig::default()).unwrap();
        let (mut out, mut ev) = (Vec::new(), Vec::new());
        for _ in 0..10 {
            out.clear();
            e.tick(&mut out, &mut ev);
            let m = decode(&out[0]);
            answer(&mut e, &m, 500, &mut ev);
        }
        ev.clear();
        for _ in 0..5 {
            e.tick(&mut out, &mut ev);
        }
        assert_eq!(ev, vec![Event::Watchdog { motor: "disabled", tick: 14, periods: 5, last_command_tick: 9 }]);
    }

    #[test]
    fn one_shot_faults_fire_at_their_time_after_the_first_command() {
        let faults = FaultSpec::parse("glitch_at_s=0.1,stuck_sensor_at_s=0.2,reboot_at_s=0.3").unwrap();
        let mut e = Emulator::new(EmulatorConfig { faults, ..EmulatorConfig::default() }).unwrap();
        let (mut out, mut ev) = (Vec::new(), Vec::new());
        let mut ms = Vec::new();
        for _ in 0..200 {
            out.clear();
            e.tick(&mut out, &mut ev);
            let m = decode(&out[0]);
            answer(&mut e, &m, 0, &mut ev);
            ms.push(m);
        }
        let faults: Vec<_> = ev.iter().filter(|e| matches!(e, Event::Fault { .. })).collect();
        assert_eq!(faults.len(), 3, "{ev:?}");
        assert!((ms[50].encoder - ms[49].encoder).abs() >= GLITCH_COUNTS - 10, "the glitch at 0.1 s");
        assert_eq!(ms[101].strain_seq, ms[150].strain_seq, "stuck from 0.2 s");
        assert_eq!(ms[150].tick, 0, "rebooted at 0.3 s");
        assert!(ms[150].status & rig_proto::frame::status::BOOTED != 0);
    }

    #[test]
    fn per_frame_faults_are_seeded() {
        let faults = FaultSpec::parse("loss=0.1,dup=0.1,reorder=0.1,corrupt=0.1").unwrap();
        let run = || {
            let mut e = Emulator::new(EmulatorConfig { faults, seed: 9, ..EmulatorConfig::default() }).unwrap();
            let (mut out, mut ev) = (Vec::new(), Vec::new());
            for _ in 0..1000 {
                e.tick(&mut out, &mut ev);
            }
            (e.counters, out.iter().map(|o| o.bytes.to_vec()).collect::<Vec<_>>())
        };
        let (a, fa) = run();
        let (b, fb) = run();
        assert_eq!(a, b);
        assert_eq!(fa, fb);
        for (n, what) in [(a.lost, "lost"), (a.duplicated, "dup"), (a.reordered, "reorder"), (a.corrupted, "corrupt")] {
            assert!((50..160).contains(&n), "{what}: {n} of 1000");
        }
    }
}

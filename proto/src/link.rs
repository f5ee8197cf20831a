//! The gateway's side: what it makes of each frame from the node, and when the link can no
//! longer be trusted ([`LinkFault`], each a safety trip with its cause).
//!
//! Sans-IO like the rest: the caller hands [`LinkMonitor::on_frame`] the bytes of one frame
//! and the time they arrived (its own monotonic clock, microseconds), tells it each command it
//! sent ([`LinkMonitor::on_sent`]) and asks [`LinkMonitor::silence`] when its receive
//! deadline passes. Tolerated conditions (an isolated lost, late, duplicated, reordered or
//! damaged frame, a stale ADC conversion) are counted in [`Counters`].

use crate::frame::{status, Command, Frame, Measurement};

/// The checks' thresholds (`hw/PROTOCOL.md`, "What the gateway checks").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// A tick step of this many or more (so this many minus one frames lost in a row) trips.
    pub max_gap: u32,
    /// No valid frame for this long trips, us.
    pub silence_us: u64,
    /// This many damaged frames among the last [`CRC_WINDOW`] trip.
    pub crc_burst: u32,
    /// This many frames in a row with the same tick but other contents trip (a stuck clock).
    pub stuck_ticks: u32,
    /// This many frames in a row with the same ADC sequence trip (a stuck strain sensor).
    pub stuck_sensor: u32,
    /// Applied and commanded voltage may differ by this much, mV (DAC resolution, offset).
    pub applied_tolerance_mv: u16,
    /// An encoder step larger than this in one tick trips (a glitch), counts.
    pub max_encoder_step: u32,
    /// A frame arriving this long after the previous one counts as late, us.
    pub late_us: u64,
}

/// Damaged frames are counted over this many frames.
pub const CRC_WINDOW: u32 = 8;
/// How many frames after a [`LinkMonitor::reset`] a latched node has to clear.
pub const CLEAR_FRAMES: u32 = 10;
/// Commands remembered for the applied-voltage check.
const HISTORY: usize = 8;

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_gap: 3,
            silence_us: 10_000,
            crc_burst: 3,
            stuck_ticks: 3,
            stuck_sensor: 5,
            applied_tolerance_mv: 50,
            // 20 rad/s at the joint with 204 800 counts per revolution is 1304 counts a tick;
            // five times the safety supervisor's velocity limit.
            max_encoder_step: 1304,
            late_us: 3_000,
        }
    }
}

/// Why the link is not to be trusted. Each is a safety trip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkFault {
    /// No valid frame for `Limits::silence_us`.
    Silence,
    /// Frames lost in a row: the tick stepped by `ticks`.
    Gap { ticks: u32 },
    /// Repeated damaged frames.
    CrcBurst,
    /// The node's tick stopped advancing.
    StuckTick,
    /// The strain ADC's sequence stopped advancing.
    StuckSensor,
    /// The node rebooted (its tick went back, or `BOOTED` reappeared).
    Rebooted,
    /// The node's watchdog is latched.
    Latched,
    /// The amplifier reports a fault.
    AmpFault,
    /// The node applied another voltage than commanded.
    AppliedMismatch { commanded_mv: i16, applied_mv: i16 },
    /// An implausible encoder step.
    Glitch { step: u32 },
}

impl LinkFault {
    /// A fault of the exchange (silence, lost or damaged frames, a reboot, the node's latch),
    /// not of the arm's hardware. While the arm is unpowered such a fault is no danger: the
    /// gateway counts it and starts afresh instead of tripping. The others (a stuck clock or
    /// sensor, a glitch, an amplifier fault, a wrong applied voltage) trip in any state.
    pub fn of_the_exchange(&self) -> bool {
        matches!(self, Self::Silence | Self::Gap { .. } | Self::CrcBurst | Self::Rebooted | Self::Latched)
    }

    /// A stable, human-readable cause (it reaches the API as the trip's detail).
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Silence => "I/O node silent: no valid frame for 10 ms",
            Self::Gap { .. } => "I/O node frames lost: a gap of 3 or more ticks",
            Self::CrcBurst => "I/O link corrupted: repeated CRC errors",
            Self::StuckTick => "I/O node clock stuck: its tick stopped advancing",
            Self::StuckSensor => "strain sensor stuck: its ADC sequence stopped advancing",
            Self::Rebooted => "I/O node rebooted",
            Self::Latched => "I/O node watchdog latched: no valid command for 5 periods",
            Self::AmpFault => "amplifier fault reported by the I/O node",
            Self::AppliedMismatch { .. } => "applied voltage differs from the command",
            Self::Glitch { .. } => "encoder glitch: an implausible step in one tick",
        }
    }
}

/// Why a frame was set aside (and not answered).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dropped {
    /// It does not decode (CRC, length, version, kind), or it is a command.
    Corrupt,
    /// The same frame again.
    Duplicate,
    /// Older than one already taken.
    Reordered,
    /// Same tick as the last, other contents (counted towards [`LinkFault::StuckTick`]).
    RepeatedTick,
}

/// What one frame was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// A new measurement: answer it.
    Fresh(Measurement),
    /// Set aside; nothing to answer.
    Dropped(Dropped),
    /// The link is not to be trusted. `Some` carries the measurement when the frame itself
    /// was sound (the sensors may still be read while the arm is brought to rest).
    Fault(LinkFault, Option<Measurement>),
}

/// Tolerated conditions, counted since the start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Frames received, of any kind.
    pub frames: u64,
    /// New measurements taken.
    pub fresh: u64,
    /// Frames never seen (from tick steps).
    pub lost: u64,
    /// Measurements that came more than `Limits::late_us` after the previous one.
    pub late: u64,
    pub duplicated: u64,
    pub reordered: u64,
    /// Frames that did not decode.
    pub corrupted: u64,
    /// Measurements whose ADC conversion was stale.
    pub stale_adc: u64,
    /// Measurements showing that the node did not apply the previous tick's command in time.
    pub late_commands: u64,
    /// Faults raised.
    pub faults: u64,
}

/// The gateway's view of the link.
#[derive(Debug, Clone)]
pub struct LinkMonitor {
    limits: Limits,
    counters: Counters,
    last: Option<Measurement>,
    last_rx_us: Option<u64>,
    /// Bit i: the i-th most recent frame was damaged.
    crc_history: u32,
    /// Damaged frames since the last measurement taken.
    damaged_since_fresh: u32,
    repeated_ticks: u32,
    same_seq: u32,
    /// Take the next measurement as a new baseline (after a start or a reset).
    baseline: bool,
    /// A measurement without `BOOTED` came since the baseline.
    running: bool,
    /// Frames left for a latched node to show that it cleared.
    clearing: u32,
    sent: [(u32, i16, bool); HISTORY],
    sent_len: usize,
    sent_at: usize,
}

impl LinkMonitor {
    pub fn new(limits: Limits) -> Self {
        Self {
            limits,
            counters: Counters::default(),
            last: None,
            last_rx_us: None,
            crc_history: 0,
            damaged_since_fresh: 0,
            repeated_ticks: 0,
            same_seq: 0,
            baseline: true,
            running: false,
            clearing: CLEAR_FRAMES,
            sent: [(0, 0, false); HISTORY],
            sent_len: 0,
            sent_at: 0,
        }
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The last measurement taken.
    pub fn last(&self) -> Option<&Measurement> {
        self.last.as_ref()
    }

    /// When the last valid measurement arrived, us.
    pub fn last_rx_us(&self) -> Option<u64> {
        self.last_rx_us
    }

    /// The commands should carry `CLEAR_LATCH`: after a start or a reset, until the node
    /// shows it is not latched.
    pub fn wants_clear(&self) -> bool {
        self.clearing > 0
    }

    /// After the fault was cleared: the next measurement is a new baseline (a rebooted node
    /// is accepted again), a latched node gets [`CLEAR_FRAMES`] frames to clear.
    pub fn reset(&mut self) {
        self.baseline = true;
        self.running = false;
        self.clearing = CLEAR_FRAMES;
        self.crc_history = 0;
        self.repeated_ticks = 0;
        self.same_seq = 0;
        self.sent_len = 0;
    }

    /// A command was sent.
    pub fn on_sent(&mut self, cmd: &Command, enabled: bool) {
        self.sent[self.sent_at] = (cmd.answers_tick, cmd.voltage_mv, enabled);
        self.sent_at = (self.sent_at + 1) % HISTORY;
        self.sent_len = (self.sent_len + 1).min(HISTORY);
    }

    /// The receive deadline passed at `now_us`: silence, if the last valid frame is older than
    /// the limit (or none came since `since_us`).
    pub fn silence(&mut self, now_us: u64, since_us: u64) -> Option<LinkFault> {
        let from = self.last_rx_us.unwrap_or(since_us).max(since_us);
        if now_us.saturating_sub(from) >= self.limits.silence_us {
            self.counters.faults += 1;
            Some(LinkFault::Silence)
        } else {
            None
        }
    }

    fn fault(&mut self, f: LinkFault, m: Option<Measurement>) -> Verdict {
        self.counters.faults += 1;
        Verdict::Fault(f, m)
    }

    /// One frame's bytes, received at `now_us`.
    pub fn on_frame(&mut self, bytes: &[u8], now_us: u64) -> Verdict {
        self.counters.frames += 1;
        self.crc_history <<= 1;
        let m = match Frame::decode(bytes) {
            Ok(Frame::Measurement(m)) => m,
            Ok(Frame::Command(_)) | Err(_) => {
                self.counters.corrupted += 1;
                self.damaged_since_fresh += 1;
                self.crc_history |= 1;
                let window = self.crc_history & ((1 << CRC_WINDOW) - 1);
                if window.count_ones() >= self.limits.crc_burst {
                    return self.fault(LinkFault::CrcBurst, None);
                }
                return Verdict::Dropped(Dropped::Corrupt);
            }
        };
        let baseline = self.baseline || self.last.is_none();
        if let (false, Some(last)) = (baseline, self.last) {
            let step = m.tick.wrapping_sub(last.tick) as i32;
            if step == 0 {
                if m == last {
                    self.counters.duplicated += 1;
                    return Verdict::Dropped(Dropped::Duplicate);
                }
                self.repeated_ticks += 1;
                if self.repeated_ticks >= self.limits.stuck_ticks {
                    return self.fault(LinkFault::StuckTick, None);
                }
                return Verdict::Dropped(Dropped::RepeatedTick);
            }
            if step < 0 {
                // A few ticks back is a reordered frame; more, or `BOOTED`, a reboot.
                let reboot = m.status & status::BOOTED != 0 || step < -(HISTORY as i32);
                if !reboot {
                    self.counters.reordered += 1;
                    self.counters.lost = self.counters.lost.saturating_sub(1);
                    return Verdict::Dropped(Dropped::Reordered);
                }
                self.take(m, now_us);
                return self.fault(LinkFault::Rebooted, Some(m));
            }
            self.repeated_ticks = 0;
            let step = step as u32;
            self.counters.lost += u64::from(step - 1);
            if let Some(rx) = self.last_rx_us {
                if now_us.saturating_sub(rx) > self.limits.late_us {
                    self.counters.late += 1;
                }
            }
            if step >= self.limits.max_gap {
                // The missing frames came, damaged: that is repeated CRC errors.
                let damaged = self.damaged_since_fresh >= step - 1;
                self.take(m, now_us);
                let f = if damaged { LinkFault::CrcBurst } else { LinkFault::Gap { ticks: step } };
                return self.fault(f, Some(m));
            }
            // `BOOTED` stays up until the node applies its first command: a reboot only if
            // it had come down since the baseline.
            if m.status & status::BOOTED != 0 && self.running {
                self.take(m, now_us);
                return self.fault(LinkFault::Rebooted, Some(m));
            }
            // The sensors.
            if m.strain_seq == last.strain_seq {
                self.same_seq += 1;
            } else {
                self.same_seq = 0;
            }
            let jump = m.encoder.wrapping_sub(last.encoder).unsigned_abs();
            if jump > self.limits.max_encoder_step {
                self.take(m, now_us);
                return self.fault(LinkFault::Glitch { step: jump }, None);
            }
        }
        self.baseline = false;
        if m.status & status::BOOTED == 0 {
            self.running = true;
        }
        self.take(m, now_us);
        if m.status & status::ADC_STALE != 0 {
            self.counters.stale_adc += 1;
        }
        if self.same_seq >= self.limits.stuck_sensor {
            return self.fault(LinkFault::StuckSensor, None);
        }
        if m.status & status::LATCHED != 0 {
            if self.clearing > 0 {
                self.clearing -= 1;
                if self.clearing > 0 {
                    return Verdict::Fresh(m);
                }
            }
            return self.fault(LinkFault::Latched, Some(m));
        }
        self.clearing = 0;
        if m.status & status::AMP_FAULT != 0 {
            return self.fault(LinkFault::AmpFault, Some(m));
        }
        if !baseline && m.applied_tick != m.tick.wrapping_sub(1) {
            self.counters.late_commands += 1;
        }
        if let Some(commanded_mv) = self.commanded(m.applied_tick) {
            let expected = if m.status & status::AMP_ENABLED != 0 { commanded_mv } else { 0 };
            if m.applied_mv.abs_diff(expected) > self.limits.applied_tolerance_mv {
                return self
                    .fault(LinkFault::AppliedMismatch { commanded_mv: expected, applied_mv: m.applied_mv }, Some(m));
            }
        }
        Verdict::Fresh(m)
    }

    fn take(&mut self, m: Measurement, now_us: u64) {
        self.counters.fresh += 1;
        self.damaged_since_fresh = 0;
        self.last = Some(m);
        self.last_rx_us = Some(now_us);
    }

    /// What was commanded for `tick` (0 if the command did not enable the amplifier).
    fn commanded(&self, tick: u32) -> Option<i16> {
        self.sent[..self.sent_len].iter().find(|s| s.0 == tick).map(|&(_, mv, en)| if en { mv } else { 0 })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::flags;
    use crate::node::Node;

    /// A node and a monitor exchanging frames in step, without I/O.
    struct Pair {
        node: Node,
        mon: LinkMonitor,
        now: u64,
        enc: i32,
        seq: u16,
    }

    impl Pair {
        fn new() -> Self {
            Self { node: Node::default(), mon: LinkMonitor::new(Limits::default()), now: 0, enc: 0, seq: 0 }
        }
        fn frame(&mut self) -> Measurement {
            self.node.begin_tick();
            self.now += 2000;
            self.seq = self.seq.wrapping_add(1);
            self.node.measurement(self.now, self.enc, 0, self.seq, 0)
        }
        fn answer(&mut self, m: &Measurement, mv: i16) {
            let fl = flags::ENABLE | if self.mon.wants_clear() { flags::CLEAR_LATCH } else { 0 };
            let c = Command { flags: fl, answers_tick: m.tick, voltage_mv: mv };
            self.mon.on_sent(&c, true);
            self.node.on_command(&c);
        }
        /// One normal period; returns the verdict.
        fn step(&mut self) -> Verdict {
            let m = self.frame();
            let v = self.mon.on_frame(&m.encode(), self.now);
            if let Verdict::Fresh(m) = v {
                self.answer(&m, 1000);
            }
            v
        }
    }

    #[test]
    fn a_clean_exchange_is_all_fresh() {
        let mut p = Pair::new();
        for _ in 0..100 {
            assert!(matches!(p.step(), Verdict::Fresh(_)));
        }
        let c = p.mon.counters();
        assert_eq!((c.fresh, c.lost, c.late_commands, c.faults), (100, 0, 0, 0));
        assert_eq!(c.frames, 100);
        assert!(!p.mon.wants_clear());
    }

    #[test]
    fn an_isolated_loss_duplicate_and_reorder_are_counted_and_tolerated() {
        let mut p = Pair::new();
        p.step();
        let lost = p.frame();
        let _ = lost;
        assert!(matches!(p.step(), Verdict::Fresh(_)), "one frame lost: a step of 2");
        let m = p.frame();
        assert!(matches!(p.mon.on_frame(&m.encode(), p.now), Verdict::Fresh(_)));
        p.answer(&m, 1000);
        assert_eq!(p.mon.on_frame(&m.encode(), p.now), Verdict::Dropped(Dropped::Duplicate));
        // Reordered: k+1 arrives before k.
        let a = p.frame();
        let b = p.frame();
        assert!(matches!(p.mon.on_frame(&b.encode(), p.now), Verdict::Fresh(_)));
        p.answer(&b, 1000);
        assert_eq!(p.mon.on_frame(&a.encode(), p.now), Verdict::Dropped(Dropped::Reordered));
        let c = *p.mon.counters();
        assert_eq!((c.lost, c.duplicated, c.reordered, c.faults), (1, 1, 1, 0));
        assert!(c.late_commands >= 2, "the node held the voltage of an older tick");
        for _ in 0..10 {
            assert!(matches!(p.step(), Verdict::Fresh(_)));
        }
    }

    #[test]
    fn a_gap_of_three_trips() {
        let mut p = Pair::new();
        p.step();
        p.frame();
        p.frame();
        let m = p.frame();
        assert_eq!(p.mon.on_frame(&m.encode(), p.now), Verdict::Fault(LinkFault::Gap { ticks: 3 }, Some(m)));
    }

    #[test]
    fn silence_trips_after_ten_ms() {
        let mut p = Pair::new();
        p.step();
        let t = p.now;
        assert_eq!(p.mon.silence(t + 9_999, 0), None);
        assert_eq!(p.mon.silence(t + 10_000, 0), Some(LinkFault::Silence));
        let mut fresh = LinkMonitor::new(Limits::default());
        assert_eq!(fresh.silence(10_000, 5_000), None, "counted from the start when nothing came");
        assert_eq!(fresh.silence(15_000, 5_000), Some(LinkFault::Silence));
    }

    #[test]
    fn isolated_crc_errors_pass_a_burst_trips() {
        let mut p = Pair::new();
        p.step();
        for _ in 0..3 {
            let mut b = p.frame().encode();
            b[17] ^= 0x40;
            assert_eq!(p.mon.on_frame(&b, p.now), Verdict::Dropped(Dropped::Corrupt));
            for _ in 0..4 {
                p.step();
            }
        }
        assert_eq!(p.mon.counters().corrupted, 3);
        let mut out = None;
        for _ in 0..3 {
            let mut b = p.frame().encode();
            b[0] = 9;
            out = Some(p.mon.on_frame(&b, p.now));
        }
        assert_eq!(out, Some(Verdict::Fault(LinkFault::CrcBurst, None)));
    }

    #[test]
    fn a_gap_made_of_damaged_frames_is_a_crc_burst() {
        let mut p = Pair::new();
        p.step();
        for _ in 0..2 {
            let mut b = p.frame().encode();
            b[5] ^= 1;
            assert_eq!(p.mon.on_frame(&b, p.now), Verdict::Dropped(Dropped::Corrupt));
        }
        assert!(matches!(p.step(), Verdict::Fault(LinkFault::CrcBurst, Some(_))));
    }

    #[test]
    fn a_stuck_tick_and_a_stuck_sensor_trip() {
        let mut p = Pair::new();
        p.step();
        let m = p.frame();
        assert!(matches!(p.mon.on_frame(&m.encode(), p.now), Verdict::Fresh(_)));
        let mut v = Verdict::Dropped(Dropped::Corrupt);
        for i in 1..=3 {
            let again = Measurement { time_us: m.time_us + i * 2000, ..m };
            v = p.mon.on_frame(&again.encode(), p.now);
        }
        assert_eq!(v, Verdict::Fault(LinkFault::StuckTick, None));

        let mut p = Pair::new();
        p.step();
        let mut v = None;
        for _ in 0..5 {
            p.seq = p.seq.wrapping_sub(1); // frame() adds it back: the sequence stays
            v = Some(p.step());
        }
        assert_eq!(v, Some(Verdict::Fault(LinkFault::StuckSensor, None)));
    }

    #[test]
    fn a_reboot_trips_and_is_accepted_after_a_reset() {
        let mut p = Pair::new();
        for _ in 0..50 {
            p.step();
        }
        p.node = Node::default();
        p.now += 1_000_000;
        let v = p.step();
        assert!(matches!(v, Verdict::Fault(LinkFault::Rebooted, Some(_))), "{v:?}");
        p.mon.reset();
        for _ in 0..10 {
            assert!(matches!(p.step(), Verdict::Fresh(_)));
        }
    }

    #[test]
    fn a_latched_node_trips_and_clears_with_clear_latch_after_a_reset() {
        let mut p = Pair::new();
        p.step();
        for _ in 0..5 {
            p.frame(); // the gateway hears nothing for 5 periods (and so answers nothing)
        }
        p.mon.reset(); // as after a silence trip cleared by a user
        p.node.begin_tick();
        assert!(p.node.latched());
        for _ in 0..3 {
            assert!(matches!(p.step(), Verdict::Fresh(_)));
        }
        assert!(!p.node.latched(), "CLEAR_LATCH went with the commands");
        assert!(!p.mon.wants_clear());
        // Latched again and nobody clears it: a fault.
        for _ in 0..6 {
            p.frame();
        }
        p.mon.reset();
        p.mon.clearing = 0;
        let v = p.step();
        assert!(matches!(v, Verdict::Fault(LinkFault::Latched, Some(_))), "{v:?}");
    }

    #[test]
    fn a_wrong_applied_voltage_and_a_glitch_trip() {
        let mut p = Pair::new();
        p.step();
        let mut m = p.frame();
        m.applied_mv += 200;
        assert_eq!(
            p.mon.on_frame(&m.encode(), p.now),
            Verdict::Fault(LinkFault::AppliedMismatch { commanded_mv: 1000, applied_mv: 1200 }, Some(m))
        );
        let mut p = Pair::new();
        p.step();
        p.enc += 5000;
        assert_eq!(p.step(), Verdict::Fault(LinkFault::Glitch { step: 5000 }, None));
    }
}

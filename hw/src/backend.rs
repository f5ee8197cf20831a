//! [`HwBackend`]: the loop's [`Backend`] for a real rig. The I/O node owns the clock: `read`
//! waits (with a deadline, never longer than the silence limit) for the node's next
//! measurement frame, and `write` answers it with one command frame. Every frame goes through
//! the protocol's [`LinkMonitor`]; what it tolerates is counted in [`HwStats`], what it does
//! not becomes a [`BackendFault`] with its cause, which the supervisor turns into a safe stop.
//!
//! Safe state: after a link fault every command disables the amplifier (0 V, `ENABLE` off,
//! the node's own safe state) until a user clears the fault; the amplifier is enabled only
//! while the loop has the arm under power (arming, running, a safe stop's hold and ramp).
//! While it is not, faults of the exchange (`LinkFault::of_the_exchange`: silence, lost or
//! damaged frames, a reboot, the node's latch) are counted and the link starts afresh; a
//! silent node makes the rig offline. Faults of the arm's hardware trip in any state.
//!
//! On the tick: no allocation, no lock, no log. The socket or port calls are the only
//! syscalls, and `read`'s wait is the loop's pacing (`Pacing::External`).

use std::sync::Arc;
use std::time::{Duration, Instant};

use rig_proto::frame::flags;
use rig_proto::link::{Limits, LinkFault, LinkMonitor, Verdict};
use rig_proto::{Command, Measurement};
use rt_core::rt::{Backend, BackendFault, Pacing, Reading};

use crate::calib::Calibration;
use crate::link::{Link, MAX_FRAME};
use crate::stats::HwStats;

/// The loop's view of a real rig.
pub struct HwBackend {
    link: Box<dyn Link>,
    mon: LinkMonitor,
    cal: Calibration,
    stats: Arc<HwStats>,
    epoch: Instant,
    /// Silence counts from here (the first read, the last silence, a clear) until a frame, us.
    since_us: Option<u64>,
    energised: bool,
    /// A link fault was raised: the amplifier stays off until a user clears it.
    tripped: bool,
    /// The measurement to answer and when it arrived.
    pending: Option<(Measurement, Instant)>,
    buf: [u8; MAX_FRAME],
}

impl std::fmt::Debug for HwBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HwBackend").field("tripped", &self.tripped).finish_non_exhaustive()
    }
}

impl HwBackend {
    pub fn new(link: Box<dyn Link>, cal: Calibration, limits: Limits, stats: Arc<HwStats>) -> Self {
        Self {
            link,
            mon: LinkMonitor::new(limits),
            cal,
            stats,
            epoch: Instant::now(),
            since_us: None,
            energised: false,
            tripped: false,
            pending: None,
            buf: [0; MAX_FRAME],
        }
    }

    fn now_us(&self, at: Instant) -> u64 {
        at.saturating_duration_since(self.epoch).as_micros() as u64
    }

    fn fault(&mut self, f: LinkFault) -> BackendFault {
        self.tripped = true;
        self.stats.publish(self.mon.counters());
        BackendFault(f.as_str())
    }

    /// A sound measurement that arrived at `rx`: the one to answer, and the loop's reading.
    fn take(&mut self, m: Measurement, rx: Instant) -> Reading {
        use std::sync::atomic::Ordering::Relaxed;
        self.pending = Some((m, rx));
        self.stats.online.store(true, Relaxed);
        self.stats.node_tick.store(u64::from(m.tick), Relaxed);
        self.stats.node_time_us.store(m.time_us, Relaxed);
        self.stats.publish(self.mon.counters());
        Reading { meas: self.cal.convert(m.encoder, m.strain), theta_t: f64::NAN }
    }

    /// A command that answers nothing: it tells a UDP node where the gateway is, and
    /// disables its amplifier (a node applies only the answer to the tick it just sent).
    fn hello(&mut self) {
        let c = Command { flags: flags::CLEAR_LATCH, answers_tick: u32::MAX, voltage_mv: 0 };
        if self.link.send(&c.encode()).is_err() {
            self.stats.send_errors.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    }
}

impl Backend for HwBackend {
    fn kind(&self) -> &'static str {
        "hardware"
    }

    fn pacing(&self) -> Pacing {
        Pacing::External
    }

    fn read(&mut self) -> Result<Reading, BackendFault> {
        use std::sync::atomic::Ordering::Relaxed;
        let limit = Duration::from_micros(self.mon.limits().silence_us);
        let now = self.now_us(Instant::now());
        let since = *self.since_us.get_or_insert(now);
        let from = self.mon.last_rx_us().map_or(since, |t| t.max(since));
        let deadline = self.epoch + Duration::from_micros(from) + limit;
        if !self.stats.online.load(Relaxed) {
            self.hello();
        }
        loop {
            match self.link.recv(&mut self.buf, deadline) {
                Ok(None) => {
                    let now = self.now_us(Instant::now());
                    // The next wait is a whole silence window again (never a spin).
                    self.since_us = Some(now);
                    self.stats.online.store(false, Relaxed);
                    if self.energised {
                        let _ = self.mon.silence(now, since);
                        return Err(self.fault(LinkFault::Silence));
                    }
                    // Unpowered: the rig is offline, not faulted. Whatever the node did
                    // meanwhile (rebooted, latched for want of commands) starts afresh.
                    self.mon.reset();
                    return Err(BackendFault("I/O node offline: no frame for 10 ms"));
                }
                Ok(Some(n)) => {
                    let rx = Instant::now();
                    let verdict = self.mon.on_frame(&self.buf[..n], self.now_us(rx));
                    match verdict {
                        Verdict::Fresh(m) => return Ok(self.take(m, rx)),
                        Verdict::Dropped(_) => continue,
                        Verdict::Fault(f, m) if !self.energised && f.of_the_exchange() => {
                            // Unpowered: counted, then a fresh start (a latch is cleared).
                            self.mon.reset();
                            self.stats.publish(self.mon.counters());
                            if let Some(m) = m {
                                return Ok(self.take(m, rx));
                            }
                        }
                        Verdict::Fault(f, m) => {
                            self.pending = m.map(|m| (m, rx));
                            return Err(self.fault(f));
                        }
                    }
                }
                Err(_) => {
                    self.stats.online.store(false, Relaxed);
                    return Err(BackendFault("I/O node link: the transport failed"));
                }
            }
        }
    }

    fn write(&mut self, voltage: f64) -> Result<f64, BackendFault> {
        use std::sync::atomic::Ordering::Relaxed;
        let Some((m, rx)) = self.pending.take() else { return Ok(0.0) };
        let enable = self.energised && !self.tripped && voltage.is_finite();
        let mv = if enable { (voltage * 1000.0).round().clamp(-32767.0, 32767.0) as i16 } else { 0 };
        let mut fl = if enable { flags::ENABLE } else { 0 };
        if self.mon.wants_clear() {
            fl |= flags::CLEAR_LATCH;
        }
        let cmd = Command { flags: fl, answers_tick: m.tick, voltage_mv: mv };
        match self.link.send(&cmd.encode()) {
            Ok(()) => {
                self.stats.record_latency(rx.elapsed().as_nanos() as u64);
                self.stats.commands_sent.fetch_add(1, Relaxed);
                self.mon.on_sent(&cmd, enable);
            }
            Err(_) => {
                self.stats.send_errors.fetch_add(1, Relaxed);
            }
        }
        Ok(f64::from(mv) / 1000.0)
    }

    fn online(&self) -> bool {
        self.stats.online.load(std::sync::atomic::Ordering::Relaxed)
    }

    fn set_energised(&mut self, on: bool) {
        self.energised = on;
    }

    fn clear(&mut self) {
        self.mon.reset();
        self.tripped = false;
        self.since_us = Some(self.now_us(Instant::now()));
    }
}

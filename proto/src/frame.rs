//! The two frames, byte for byte (little-endian; `hw/PROTOCOL.md` has the same tables).
//!
//! Measurement, node -> gateway, 36 bytes, sent on the node's 500 Hz timer:
//!
//! | off | type | field |
//! |---|---|---|
//! | 0 | u8 | version (1) |
//! | 1 | u8 | kind (1) |
//! | 2 | u16 | status bits ([`status`]) |
//! | 4 | u32 | node tick (counts from 0 at the node's boot) |
//! | 8 | u64 | node time, microseconds since boot |
//! | 16 | i32 | encoder count |
//! | 20 | i32 | strain-bridge ADC code (sign-extended) |
//! | 24 | u16 | the ADC's own sample sequence |
//! | 26 | i16 | voltage applied to the amplifier, mV |
//! | 28 | u32 | the tick whose command was applied (0 before the first) |
//! | 32 | u32 | CRC-32 of bytes 0..32 |
//!
//! Command, gateway -> node, 16 bytes, one per measurement:
//!
//! | off | type | field |
//! |---|---|---|
//! | 0 | u8 | version (1) |
//! | 1 | u8 | kind (2) |
//! | 2 | u16 | flags ([`flags`]) |
//! | 4 | u32 | the tick this command answers |
//! | 8 | i16 | voltage, mV |
//! | 10 | u16 | reserved, 0 |
//! | 12 | u32 | CRC-32 of bytes 0..12 |

use crate::crc::crc32;

/// The protocol version both frames carry.
pub const VERSION: u8 = 1;
/// Bytes of a measurement frame.
pub const MEASUREMENT_LEN: usize = 36;
/// Bytes of a command frame.
pub const COMMAND_LEN: usize = 16;
const KIND_MEASUREMENT: u8 = 1;
const KIND_COMMAND: u8 = 2;

/// Measurement status bits.
pub mod status {
    /// The amplifier is enabled.
    pub const AMP_ENABLED: u16 = 1 << 0;
    /// The node's watchdog latched safe (no valid command for 5 periods); cleared only by a
    /// command with `CLEAR_LATCH`.
    pub const LATCHED: u16 = 1 << 1;
    /// The first frames after a boot (until the first valid command).
    pub const BOOTED: u16 = 1 << 2;
    /// The amplifier reports a fault (over-current, over-temperature).
    pub const AMP_FAULT: u16 = 1 << 3;
    /// The strain ADC missed its conversion for this tick (its code is the previous one).
    pub const ADC_STALE: u16 = 1 << 4;
}

/// Command flags.
pub mod flags {
    /// Enable the amplifier (without it the node applies 0 V).
    pub const ENABLE: u16 = 1 << 0;
    /// Clear a latched watchdog.
    pub const CLEAR_LATCH: u16 = 1 << 1;
}

/// What the node measured in one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Measurement {
    pub status: u16,
    pub tick: u32,
    pub time_us: u64,
    pub encoder: i32,
    pub strain: i32,
    pub strain_seq: u16,
    pub applied_mv: i16,
    pub applied_tick: u32,
}

/// What the gateway wants applied, answering one measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Command {
    pub flags: u16,
    pub answers_tick: u32,
    pub voltage_mv: i16,
}

/// Either frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frame {
    Measurement(Measurement),
    Command(Command),
}

/// Why bytes are not a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeError {
    /// Not the length of the kind it says (or too short to say).
    Length { got: usize },
    /// Another protocol version.
    Version(u8),
    /// An unknown kind.
    Kind(u8),
    /// The CRC does not match.
    Crc,
    /// A reserved field is not zero.
    Reserved,
}

fn u16_at(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}
fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}

impl Measurement {
    pub fn encode(&self) -> [u8; MEASUREMENT_LEN] {
        let mut b = [0u8; MEASUREMENT_LEN];
        b[0] = VERSION;
        b[1] = KIND_MEASUREMENT;
        b[2..4].copy_from_slice(&self.status.to_le_bytes());
        b[4..8].copy_from_slice(&self.tick.to_le_bytes());
        b[8..16].copy_from_slice(&self.time_us.to_le_bytes());
        b[16..20].copy_from_slice(&self.encoder.to_le_bytes());
        b[20..24].copy_from_slice(&self.strain.to_le_bytes());
        b[24..26].copy_from_slice(&self.strain_seq.to_le_bytes());
        b[26..28].copy_from_slice(&self.applied_mv.to_le_bytes());
        b[28..32].copy_from_slice(&self.applied_tick.to_le_bytes());
        let crc = crc32(&b[..32]);
        b[32..36].copy_from_slice(&crc.to_le_bytes());
        b
    }
}

impl Command {
    pub fn encode(&self) -> [u8; COMMAND_LEN] {
        let mut b = [0u8; COMMAND_LEN];
        b[0] = VERSION;
        b[1] = KIND_COMMAND;
        b[2..4].copy_from_slice(&self.flags.to_le_bytes());
        b[4..8].copy_from_slice(&self.answers_tick.to_le_bytes());
        b[8..10].copy_from_slice(&self.voltage_mv.to_le_bytes());
        let crc = crc32(&b[..12]);
        b[12..16].copy_from_slice(&crc.to_le_bytes());
        b
    }
}

impl Frame {
    /// One frame from exactly its bytes (a datagram, or a COBS block decoded).
    pub fn decode(b: &[u8]) -> Result<Frame, DecodeError> {
        if b.len() < 2 {
            return Err(DecodeError::Length { got: b.len() });
        }
        if b[0] != VERSION {
            return Err(DecodeError::Version(b[0]));
        }
        let len = match b[1] {
            KIND_MEASUREMENT => MEASUREMENT_LEN,
            KIND_COMMAND => COMMAND_LEN,
            k => return Err(DecodeError::Kind(k)),
        };
        if b.len() != len {
            return Err(DecodeError::Length { got: b.len() });
        }
        if crc32(&b[..len - 4]) != u32_at(b, len - 4) {
            return Err(DecodeError::Crc);
        }
        Ok(match b[1] {
            KIND_MEASUREMENT => Frame::Measurement(Measurement {
                status: u16_at(b, 2),
                tick: u32_at(b, 4),
                time_us: u64::from(u32_at(b, 8)) | (u64::from(u32_at(b, 12)) << 32),
                encoder: u32_at(b, 16) as i32,
                strain: u32_at(b, 20) as i32,
                strain_seq: u16_at(b, 24),
                applied_mv: u16_at(b, 26) as i16,
                applied_tick: u32_at(b, 28),
            }),
            _ => {
                if u16_at(b, 10) != 0 {
                    return Err(DecodeError::Reserved);
                }
                Frame::Command(Command {
                    flags: u16_at(b, 2),
                    answers_tick: u32_at(b, 4),
                    voltage_mv: u16_at(b, 8) as i16,
                })
            }
        })
    }
}

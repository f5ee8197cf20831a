//! The codec's properties, checked exhaustively where the space is small (every byte of a
//! frame, every bit of it, every truncation) and on a seeded stream of random inputs where
//! it is not (arbitrary bytes never panic the decoders).

use rig_proto::cobs::{self, Accumulator};
use rig_proto::{Command, DecodeError, Frame, Measurement, COMMAND_LEN, MEASUREMENT_LEN};

/// xorshift64*: a deterministic stream for the random cases.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
}

fn measurement(r: &mut Rng) -> Measurement {
    Measurement {
        status: r.next() as u16,
        tick: r.next() as u32,
        time_us: r.next(),
        encoder: r.next() as i32,
        strain: r.next() as i32,
        strain_seq: r.next() as u16,
        applied_mv: r.next() as i16,
        applied_tick: r.next() as u32,
    }
}

fn command(r: &mut Rng) -> Command {
    Command { flags: r.next() as u16, answers_tick: r.next() as u32, voltage_mv: r.next() as i16 }
}

#[test]
fn every_frame_round_trips() {
    let mut r = Rng(0x9E37_79B9_7F4A_7C15);
    for _ in 0..20_000 {
        let m = measurement(&mut r);
        assert_eq!(Frame::decode(&m.encode()), Ok(Frame::Measurement(m)));
        let c = command(&mut r);
        assert_eq!(Frame::decode(&c.encode()), Ok(Frame::Command(c)));
    }
    let extremes = Measurement {
        status: u16::MAX,
        tick: u32::MAX,
        time_us: u64::MAX,
        encoder: i32::MIN,
        strain: i32::MAX,
        strain_seq: u16::MAX,
        applied_mv: i16::MIN,
        applied_tick: u32::MAX,
    };
    assert_eq!(Frame::decode(&extremes.encode()), Ok(Frame::Measurement(extremes)));
}

/// Every single byte of a frame replaced by each of the 255 other values, and every
/// single-bit flip: detected (never decoded as a different frame).
#[test]
fn every_single_corrupted_byte_is_detected() {
    let mut r = Rng(7);
    let frames: [&[u8]; 2] = [&measurement(&mut r).encode(), &command(&mut r).encode()];
    for good in frames {
        let mut bad = good.to_vec();
        for i in 0..good.len() {
            for v in 0..=255u8 {
                if v == good[i] {
                    continue;
                }
                bad[i] = v;
                assert!(Frame::decode(&bad).is_err(), "byte {i} = {v:#04x} was accepted");
            }
            bad[i] = good[i];
        }
    }
}

#[test]
fn every_truncation_and_extension_is_detected() {
    let mut r = Rng(11);
    let m = measurement(&mut r).encode();
    let c = command(&mut r).encode();
    for good in [&m[..], &c[..]] {
        for n in 0..good.len() {
            assert!(Frame::decode(&good[..n]).is_err(), "{n} of {} bytes accepted", good.len());
        }
        let mut long = good.to_vec();
        long.push(0);
        assert_eq!(Frame::decode(&long), Err(DecodeError::Length { got: good.len() + 1 }));
    }
    // A frame cut to the other kind's length, relabelled: the CRC still refuses it.
    let mut relabel = m[..COMMAND_LEN].to_vec();
    relabel[1] = 2;
    assert!(Frame::decode(&relabel).is_err());
    assert_eq!(MEASUREMENT_LEN, m.len());
}

#[test]
fn arbitrary_bytes_never_panic_the_decoders() {
    let mut r = Rng(0xDEAD_BEEF);
    let mut out = [0u8; 64];
    let mut acc = Accumulator::<64>::default();
    let mut decoded = 0u32;
    for _ in 0..200_000 {
        let n = (r.next() % 48) as usize;
        let mut buf = [0u8; 48];
        for b in buf.iter_mut().take(n) {
            *b = r.next() as u8;
        }
        // Often a valid header, to reach the deeper checks.
        if n >= 2 && r.next().is_multiple_of(2) {
            buf[0] = 1;
            buf[1] = 1 + (r.next() % 2) as u8;
        }
        if Frame::decode(&buf[..n]).is_ok() {
            decoded += 1;
        }
        let _ = cobs::decode(&buf[..n], &mut out);
        for &b in &buf[..n] {
            if let Some(block) = acc.push(b) {
                let mut f = [0u8; 64];
                if let Ok(k) = cobs::decode(block, &mut f) {
                    let _ = Frame::decode(&f[..k]);
                }
            }
        }
    }
    assert_eq!(decoded, 0, "random bytes passed as a frame (CRC-32 makes this ~2^-32 per try)");
}

/// A serial stream: frames COBS-encoded with delimiters, with garbage and a lost byte in
/// between; the receiver resynchronises at the next delimiter and loses only the hit frame.
#[test]
fn a_serial_stream_resynchronises_after_garbage_and_loss() {
    let mut r = Rng(5);
    let mut wire = Vec::new();
    let mut sent = Vec::new();
    for k in 0..100 {
        let m = measurement(&mut r);
        let mut enc = [0u8; cobs::max_encoded_len(MEASUREMENT_LEN)];
        let n = cobs::encode(&m.encode(), &mut enc).unwrap();
        let start = wire.len();
        wire.extend_from_slice(&enc[..n]);
        wire.push(0);
        if k == 40 {
            wire.remove(start + 3); // a byte lost on the line
        } else if k == 70 {
            wire.extend_from_slice(&[0x55, 0xAA, 0x13]); // line noise before a delimiter
            wire.push(0);
            sent.push(m);
        } else {
            sent.push(m);
        }
    }
    let mut acc = Accumulator::<64>::default();
    let mut got = Vec::new();
    let mut errors = 0;
    for b in wire {
        if let Some(block) = acc.push(b) {
            let mut f = [0u8; 64];
            match cobs::decode(block, &mut f).ok().and_then(|k| Frame::decode(&f[..k]).ok()) {
                Some(Frame::Measurement(m)) => got.push(m),
                _ => errors += 1,
            }
        }
    }
    assert_eq!(got, sent, "every frame but the damaged one arrives, in order");
    assert_eq!(errors, 2, "the damaged frame and the noise are refused");
}

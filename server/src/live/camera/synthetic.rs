//! The synthetic camera of a simulated rig: the arm drawn from above, from the loop's own
//! samples (the last one the drain handed over), so that a simulated rig has video too and
//! the whole camera path is testable without a camera.
//!
//! The link bends with the tip's deflection (the static cantilever's shape through the tip
//! angle theta_t), the joint shows theta_m, a dashed line the reference theta_t_ref. Along
//! the bottom, three rows of 32 cells stamp the frame: its number and the CLOCK_MONOTONIC
//! time it was drawn at, ns, black for 1 (see [`read_stamp`]), so that a viewer can tell how
//! old a frame it shows is (the latency figure in BENCHMARKS.md).

use axum::body::Bytes;

use super::draw::{Canvas, Rgb};
use super::jpeg::{self, JpegError};
use super::Pose;

/// Height of the stamp strip, pixels (3 rows of cells).
const STAMP_ROWS: u32 = 3;
const CELLS: u32 = 32;

const BACKGROUND: Rgb = [238, 241, 245];
const LINK: Rgb = [28, 78, 150];
const JOINT: Rgb = [150, 150, 150];
const REFERENCE: Rgb = [214, 96, 34];
const INK: Rgb = [30, 30, 30];

fn cell_height(height: u32) -> u32 {
    (height / 60).max(4)
}

/// One frame of the arm at `pose`, numbered `seq`, stamped `mono_ns`: (JPEG, width, height).
pub fn render(rig: &str, pose: &Pose, seq: u64, mono_ns: u64, width: u32, height: u32) -> Result<Bytes, JpegError> {
    let mut c = Canvas::new(width, height, BACKGROUND);
    let (w, h) = (f64::from(width), f64::from(height));
    let strip = f64::from(cell_height(height) * STAMP_ROWS);
    let hub = (w / 2.0, (h - strip) * 0.86);
    let len = (hub.1 * 0.8).min(w * 0.45);
    // Angles from straight up, counter-clockwise positive (as the arm is seen from above).
    let at = |angle: f64, r: f64| (hub.0 - r * angle.sin(), hub.1 - r * angle.cos());
    // The sweep of the joint's limits, a thin arc.
    for i in 0..=64 {
        let a = -1.6 + 3.2 * f64::from(i) / 64.0;
        let p = at(a, len);
        c.disc(p.0, p.1, 1.0, JOINT);
    }
    if pose.theta_t_ref.is_finite() {
        c.line(hub, at(pose.theta_t_ref, len * 1.05), 2.0, REFERENCE, 8.0);
    }
    if pose.theta_m.is_finite() {
        c.line(hub, at(pose.theta_m, len * 0.35), 6.0, JOINT, 0.0);
    }
    // The link: tangent to the joint's direction at the hub, through the tip at theta_t.
    let (tm, tt) = (finite(pose.theta_m), finite(pose.theta_t));
    let tip_offset = len * (tt - tm).sin();
    let mut last = hub;
    for i in 1..=32 {
        let x = f64::from(i) / 32.0;
        let y = tip_offset * (3.0 * x * x - x * x * x) / 2.0;
        let r = len * x;
        let p = (hub.0 - r * tm.sin() - y * tm.cos(), hub.1 - r * tm.cos() + y * tm.sin());
        c.line(last, p, 7.0, LINK, 0.0);
        last = p;
    }
    c.disc(last.0, last.1, 11.0, LINK);
    c.disc(hub.0, hub.1, 16.0, INK);
    let scale = i64::from((height / 240).max(1));
    let y0 = 8 * scale;
    c.text(8 * scale, y0, &format!("RIG {rig}"), scale, INK);
    let line2 = match pose.experiment {
        0 => "IDLE".to_string(),
        _ => format!("RUN T = {:.2} S", pose.t),
    };
    c.text(8 * scale, y0 + 10 * scale, &line2, scale, INK);
    let angles = format!("THETA M {:+.3}  THETA T {:+.3} RAD", tm, tt);
    let aw = Canvas::text_width(&angles, scale);
    c.text(i64::from(width) - aw - 8 * scale, y0, &angles, scale, INK);
    stamp(&mut c, seq, mono_ns);
    jpeg::encode_rgb(&c.rgb, width, height)
}

fn finite(x: f64) -> f64 {
    if x.is_finite() {
        x
    } else {
        0.0
    }
}

/// The stamp strip: row 0 the frame number's low 32 bits, rows 1 and 2 the monotonic time's
/// high and low 32 bits, most significant bit leftmost.
fn stamp(c: &mut Canvas, seq: u64, mono_ns: u64) {
    let ch = cell_height(c.height);
    let cw = c.width / CELLS;
    let top = c.height - ch * STAMP_ROWS;
    c.rect(0, i64::from(top), i64::from(c.width), i64::from(ch * STAMP_ROWS), [255, 255, 255]);
    let words = [seq as u32, (mono_ns >> 32) as u32, mono_ns as u32];
    for (row, word) in words.iter().enumerate() {
        for bit in 0..CELLS {
            if word & (1 << (CELLS - 1 - bit)) != 0 {
                let y = top + row as u32 * ch;
                c.rect(i64::from(bit * cw), i64::from(y), i64::from(cw), i64::from(ch), [0, 0, 0]);
            }
        }
    }
}

/// Reads the stamp back from a synthetic frame: (frame number's low 32 bits, monotonic ns).
pub fn read_stamp(jpeg_data: &[u8]) -> Result<(u32, u64), JpegError> {
    let (rgb, w, h) = jpeg::decode_rgb(jpeg_data)?;
    let ch = cell_height(h);
    let cw = w / CELLS;
    let top = h - ch * STAMP_ROWS;
    let mut words = [0u32; 3];
    for (row, word) in words.iter_mut().enumerate() {
        for bit in 0..CELLS {
            let (x, y) = (bit * cw + cw / 2, top + row as u32 * ch + ch / 2);
            let i = ((y * w + x) * 3) as usize;
            let luma = (u32::from(rgb[i]) + u32::from(rgb[i + 1]) + u32::from(rgb[i + 2])) / 3;
            if luma < 128 {
                *word |= 1 << (CELLS - 1 - bit);
            }
        }
    }
    Ok((words[0], (u64::from(words[1]) << 32) | u64::from(words[2])))
}

/// A card shown instead of a frame: a title and a line of detail, on `tint`.
pub fn card(width: u32, height: u32, title: &str, detail: &str, tint: Rgb) -> Result<Bytes, JpegError> {
    let mut c = Canvas::new(width, height, tint);
    let scale = i64::from((width / 160).max(1));
    let tw = Canvas::text_width(title, scale * 2);
    let y = i64::from(height) / 2 - 12 * scale;
    c.text((i64::from(width) - tw) / 2, y, title, scale * 2, [255, 255, 255]);
    // The detail, wrapped to the card's width.
    let per_line = ((i64::from(width) - 16) / (6 * scale)).max(8) as usize;
    let mut line = String::new();
    let mut ly = y + 22 * scale;
    for word in detail.split_whitespace() {
        if !line.is_empty() && line.len() + 1 + word.len() > per_line {
            let lw = Canvas::text_width(&line, scale);
            c.text((i64::from(width) - lw) / 2, ly, &line, scale, [235, 235, 235]);
            ly += 10 * scale;
            line.clear();
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
    }
    if !line.is_empty() {
        let lw = Canvas::text_width(&line, scale);
        c.text((i64::from(width) - lw) / 2, ly, &line, scale, [235, 235, 235]);
    }
    jpeg::encode_rgb(&c.rgb, width, height)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stamp_reads_back_at_every_size() {
        let pose = Pose { theta_m: 0.3, theta_t: 0.5, theta_t_ref: 0.6, t: 1.5, experiment: 3, wake_ns: 0 };
        for (w, h) in [(640, 480), (320, 240), (1280, 720)] {
            for (seq, mono) in [(0u64, 1u64), (123_456, 987_654_321_012_345), (u64::from(u32::MAX), u64::MAX >> 1)] {
                let j = render("sim", &pose, seq, mono, w, h).unwrap();
                assert_eq!(jpeg::dimensions(&j).unwrap(), (w, h));
                assert_eq!(read_stamp(&j).unwrap(), (seq as u32, mono), "{w}x{h}");
            }
        }
        assert!(card(320, 240, "PRIVATE RUN", "another user's experiment is running", [60, 60, 80]).is_ok());
    }
}

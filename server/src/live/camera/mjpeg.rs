//! An MJPEG-over-HTTP camera: `GET` its stream address, read the multipart/x-mixed-replace
//! body part by part (what most IP cameras, ffmpeg's `mpjpeg` and the gateway's own camera
//! route serve), each part one JPEG frame.
//!
//! The part delimiter is learned from the body's first `--...` line rather than the header's
//! `boundary=` parameter (cameras disagree on whether it includes the dashes). A part with a
//! `Content-Length` is read to that length; one without, to the next delimiter.

use std::time::Duration;

use axum::body::Bytes;
use futures::StreamExt;

use super::intake::{Intake, STALL};
use super::Camera;

/// Largest frame or part header accepted.
const MAX_PART: usize = 8 << 20;
const MAX_HEADERS: usize = 16 << 10;

/// Splits a multipart body into its parts' payloads.
#[derive(Debug, Default)]
pub struct Parser {
    buf: Vec<u8>,
    delim: Option<Vec<u8>>,
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    if needle.is_empty() || hay.len() < needle.len() {
        return None;
    }
    hay.windows(needle.len()).position(|w| w == needle)
}

impl Parser {
    pub fn push(&mut self, chunk: &[u8]) {
        self.buf.extend_from_slice(chunk);
    }

    /// The next part's payload, if the buffer holds a whole one; an error when the body is
    /// not a multipart stream at all.
    pub fn next_part(&mut self) -> Result<Option<Bytes>, String> {
        Ok(self.next_with_headers()?.map(|(_, p)| p))
    }

    /// [`Self::next_part`] with the part's headers (lower-cased).
    pub fn next_with_headers(&mut self) -> Result<Option<(String, Bytes)>, String> {
        if self.delim.is_none() {
            // The first line that starts with "--" is the delimiter.
            let Some(end) = find(&self.buf, b"\r\n").or_else(|| find(&self.buf, b"\n")) else {
                if self.buf.len() > MAX_HEADERS {
                    return Err("the stream is not multipart: no boundary line at its start".into());
                }
                return Ok(None);
            };
            let line = self.buf[..end].to_vec();
            if !line.starts_with(b"--") {
                // Leading blank lines are allowed; anything else is not a multipart stream.
                if line.iter().all(|b| b.is_ascii_whitespace()) {
                    self.buf.drain(..end + 1);
                    return self.next_with_headers();
                }
                return Err("the stream is not multipart/x-mixed-replace (no \"--boundary\" line)".into());
            }
            self.delim = Some(line);
        }
        let delim = self.delim.as_deref().unwrap_or_default();
        let Some(b) = find(&self.buf, delim) else {
            if self.buf.len() > MAX_PART {
                return Err(format!("no part boundary in {} MiB", MAX_PART >> 20));
            }
            return Ok(None);
        };
        let hs = b + delim.len();
        let (he, sep) = match find(&self.buf[hs..], b"\r\n\r\n") {
            Some(i) => (i, 4),
            None => match find(&self.buf[hs..], b"\n\n") {
                Some(i) => (i, 2),
                None => {
                    if self.buf.len() - hs > MAX_HEADERS {
                        return Err(format!("a part's headers are over {} KiB", MAX_HEADERS >> 10));
                    }
                    return Ok(None);
                }
            },
        };
        let headers = String::from_utf8_lossy(&self.buf[hs..hs + he]).to_ascii_lowercase();
        let body = hs + he + sep;
        let length = headers
            .lines()
            .find_map(|l| l.trim().strip_prefix("content-length:").map(|v| v.trim().parse::<usize>()))
            .transpose()
            .map_err(|_| "a part's Content-Length is not a number".to_string())?;
        let (payload, consumed) = match length {
            Some(n) if n > MAX_PART => return Err(format!("a frame of {n} bytes, over {} MiB", MAX_PART >> 20)),
            Some(n) => {
                if self.buf.len() < body + n {
                    return Ok(None);
                }
                (Bytes::copy_from_slice(&self.buf[body..body + n]), body + n)
            }
            None => {
                let Some(e) = find(&self.buf[body..], delim) else {
                    if self.buf.len() - body > MAX_PART {
                        return Err(format!("a frame over {} MiB", MAX_PART >> 20));
                    }
                    return Ok(None);
                };
                let mut p = &self.buf[body..body + e];
                while let Some(rest) = p.strip_suffix(b"\n").or_else(|| p.strip_suffix(b"\r")) {
                    p = rest;
                }
                (Bytes::copy_from_slice(p), body + e)
            }
        };
        self.buf.drain(..consumed);
        Ok(Some((headers, payload)))
    }
}

/// Reads the camera at `url` until it fails; why it ended.
pub async fn run(cam: &Camera, url: &str) -> String {
    // Redirects are not followed: a camera has one address, and a redirect could make the
    // gateway fetch another host for whoever controls the camera.
    let client = match reqwest::Client::builder()
        .connect_timeout(Duration::from_secs(5))
        .redirect(reqwest::redirect::Policy::none())
        .build()
    {
        Ok(c) => c,
        Err(e) => return format!("no HTTP client: {e}"),
    };
    let resp = match tokio::time::timeout(STALL, client.get(url).send()).await {
        Err(_) => return format!("the camera did not answer within {} s", STALL.as_secs()),
        Ok(Err(e)) => return format!("cannot reach the camera: {}", without_url(&e)),
        Ok(Ok(r)) => r,
    };
    if resp.status().is_redirection() {
        return format!(
            "the camera answered HTTP {} (a redirect, not followed: give its stream's own address)",
            resp.status()
        );
    }
    if !resp.status().is_success() {
        return format!("the camera answered HTTP {}", resp.status());
    }
    let ct = resp
        .headers()
        .get(reqwest::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_ascii_lowercase();
    if ct.starts_with("image/") {
        return format!("the address gives one image ({ct}), not a stream: use the camera's MJPEG stream address");
    }
    let mut parser = Parser::default();
    let mut intake = Intake::new(cam);
    let mut body = resp.bytes_stream();
    loop {
        let chunk = match tokio::time::timeout(STALL, body.next()).await {
            Err(_) => return intake.stalled(),
            Ok(None) => return "the camera closed the stream".into(),
            Ok(Some(Err(e))) => return format!("the stream broke: {}", without_url(&e)),
            Ok(Some(Ok(c))) => c,
        };
        parser.push(&chunk);
        loop {
            match parser.next_part() {
                Ok(Some(part)) => {
                    if let Err(why) = intake.offer(part) {
                        return why;
                    }
                }
                Ok(None) => break,
                Err(why) => return why,
            }
        }
        if intake.quiet_for() > STALL {
            return intake.stalled();
        }
    }
}

/// A reqwest error without the camera's address (which may hold a secret and is no
/// student's business), with its causes.
fn without_url(e: &reqwest::Error) -> String {
    let mut s = e.to_string();
    if let Some(u) = e.url() {
        s = s.replace(&format!(" for url ({u})"), "").replace(u.as_str(), "the camera");
    }
    let mut src = std::error::Error::source(e);
    while let Some(x) = src {
        s = format!("{s}: {x}");
        src = x.source();
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn part(len: bool, data: &[u8]) -> Vec<u8> {
        let mut v = b"--cam\r\nContent-Type: image/jpeg\r\n".to_vec();
        if len {
            v.extend_from_slice(format!("Content-Length: {}\r\n", data.len()).as_bytes());
        }
        v.extend_from_slice(b"\r\n");
        v.extend_from_slice(data);
        v.extend_from_slice(b"\r\n");
        v
    }

    #[test]
    fn parts_are_split_with_and_without_their_length_whatever_the_chunks() {
        let frames: Vec<Vec<u8>> = (0..5u8).map(|i| vec![0xFF, 0xD8, i, b'-', b'-', 0xFF, 0xD9]).collect();
        let mut body = Vec::new();
        for (i, f) in frames.iter().enumerate() {
            body.extend(part(i % 2 == 0, f));
        }
        body.extend_from_slice(b"--cam\r\n");
        for chunk in [1usize, 3, 7, 1000] {
            let mut p = Parser::default();
            let mut got = Vec::new();
            for c in body.chunks(chunk) {
                p.push(c);
                while let Some(x) = p.next_part().unwrap() {
                    got.push(x.to_vec());
                }
            }
            assert_eq!(got, frames, "chunks of {chunk}");
        }
    }

    #[test]
    fn a_body_that_is_not_multipart_is_refused() {
        let mut p = Parser::default();
        p.push(b"<html>hello</html>\r\n");
        assert!(p.next_part().unwrap_err().contains("not multipart"));
        let mut p = Parser::default();
        p.push(b"--b\r\nContent-Length: x\r\n\r\n");
        assert!(p.next_part().unwrap_err().contains("Content-Length"));
    }
}

//! JPEG both ways: every source's frames are JPEG by the time they are published (an MJPEG
//! camera's as they came, the others' encoded here), because that is what a browser shows
//! in an `<img>`, what an MJPEG client reads, and what Foxglove plays as a
//! `foxglove.CompressedImage`. A lower resolution for a viewer is made here too.

use axum::body::Bytes;

/// Quality of the JPEGs the gateway encodes (synthetic frames, decoded H.264, lower
/// resolutions): ~25 KB for a 640x480 frame.
pub const QUALITY: u8 = 80;

/// Why a buffer is not a frame.
#[derive(Debug, thiserror::Error)]
pub enum JpegError {
    #[error("not a JPEG image (it does not start with the JPEG start-of-image marker)")]
    NotJpeg,
    #[error("a damaged JPEG image: {0}")]
    Damaged(String),
    #[error("cannot encode JPEG: {0}")]
    Encode(String),
}

/// Encodes an RGB image (3 bytes a pixel).
pub fn encode_rgb(rgb: &[u8], width: u32, height: u32) -> Result<Bytes, JpegError> {
    let mut out = Vec::with_capacity(rgb.len() / 12);
    let w = u16::try_from(width).map_err(|_| JpegError::Encode(format!("width {width} over 65535")))?;
    let h = u16::try_from(height).map_err(|_| JpegError::Encode(format!("height {height} over 65535")))?;
    jpeg_encoder::Encoder::new(&mut out, QUALITY)
        .encode(rgb, w, h, jpeg_encoder::ColorType::Rgb)
        .map_err(|e| JpegError::Encode(e.to_string()))?;
    Ok(Bytes::from(out))
}

/// The width and height of a JPEG image, checking that its headers parse (a source's frame
/// is checked so before anyone is shown it).
pub fn dimensions(data: &[u8]) -> Result<(u32, u32), JpegError> {
    if !data.starts_with(&[0xFF, 0xD8]) {
        return Err(JpegError::NotJpeg);
    }
    let mut d = zune_jpeg::JpegDecoder::new(std::io::Cursor::new(data));
    d.decode_headers().map_err(|e| JpegError::Damaged(format!("{e:?}")))?;
    let info = d.info().ok_or_else(|| JpegError::Damaged("no frame header".into()))?;
    if info.width == 0 || info.height == 0 {
        return Err(JpegError::Damaged("an empty image".into()));
    }
    Ok((u32::from(info.width), u32::from(info.height)))
}

/// Decodes a JPEG image to RGB: (pixels, width, height).
pub fn decode_rgb(data: &[u8]) -> Result<(Vec<u8>, u32, u32), JpegError> {
    if !data.starts_with(&[0xFF, 0xD8]) {
        return Err(JpegError::NotJpeg);
    }
    let opts = zune_jpeg::zune_core::options::DecoderOptions::default()
        .jpeg_set_out_colorspace(zune_jpeg::zune_core::colorspace::ColorSpace::RGB);
    let mut d = zune_jpeg::JpegDecoder::new_with_options(std::io::Cursor::new(data), opts);
    let rgb = d.decode().map_err(|e| JpegError::Damaged(format!("{e:?}")))?;
    let info = d.info().ok_or_else(|| JpegError::Damaged("no frame header".into()))?;
    Ok((rgb, u32::from(info.width), u32::from(info.height)))
}

/// `data` at 1/`factor` of its width and height (each output pixel the mean of a
/// `factor` x `factor` block), re-encoded.
pub fn downscale(data: &[u8], factor: u32) -> Result<(Bytes, u32, u32), JpegError> {
    let (rgb, w, h) = decode_rgb(data)?;
    let f = factor.max(1) as usize;
    let (ow, oh) = ((w as usize / f).max(1), (h as usize / f).max(1));
    let mut out = vec![0u8; ow * oh * 3];
    for oy in 0..oh {
        for ox in 0..ow {
            let mut acc = [0u32; 3];
            let mut n = 0u32;
            for y in oy * f..((oy + 1) * f).min(h as usize) {
                for x in ox * f..((ox + 1) * f).min(w as usize) {
                    let i = (y * w as usize + x) * 3;
                    for c in 0..3 {
                        acc[c] += u32::from(rgb[i + c]);
                    }
                    n += 1;
                }
            }
            let o = (oy * ow + ox) * 3;
            for c in 0..3 {
                out[o + c] = (acc[c] / n.max(1)) as u8;
            }
        }
    }
    let jpeg = encode_rgb(&out, ow as u32, oh as u32)?;
    Ok((jpeg, ow as u32, oh as u32))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_round_trips_and_halves() {
        let (w, h) = (64u32, 48u32);
        let rgb: Vec<u8> = (0..w * h).flat_map(|i| [(i % 256) as u8, 128, 255 - (i % 256) as u8]).collect();
        let j = encode_rgb(&rgb, w, h).unwrap();
        assert_eq!(dimensions(&j).unwrap(), (w, h));
        let (half, hw, hh) = downscale(&j, 2).unwrap();
        assert_eq!((hw, hh), (32, 24));
        assert_eq!(dimensions(&half).unwrap(), (32, 24));
        assert!(matches!(dimensions(b"\x89PNG\r\n"), Err(JpegError::NotJpeg)));
        assert!(matches!(dimensions(&j[..20]), Err(JpegError::Damaged(_))));
    }
}

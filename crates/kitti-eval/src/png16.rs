//! 16-bit grayscale PNG maps (KITTI depth format: `depth = value / 256`, 0 = no data).

use std::path::Path;

use crate::error::{Error, Result};

/// A decoded 16-bit single-channel image, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Png16 {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Raw 16-bit values.
    pub data: Vec<u16>,
}

/// Decodes PNG bytes that must be 16-bit grayscale; `path` only names the file in errors.
pub fn decode(path: &Path, bytes: &[u8]) -> Result<Png16> {
    decode_grey(path, bytes, false, "expected a 16-bit grayscale PNG (KITTI depth: value/256, 0 = none)")
}

/// Decodes PNG bytes that must be 8- or 16-bit grayscale (8-bit samples widened to `u16`);
/// `what` is the start of the message naming what the file should be, when it is not.
pub(crate) fn decode_grey_8_or_16(path: &Path, bytes: &[u8], what: &str) -> Result<Png16> {
    decode_grey(path, bytes, true, what)
}

fn decode_grey(path: &Path, bytes: &[u8], accept_8bit: bool, what: &str) -> Result<Png16> {
    let corrupt = |e: png::DecodingError| Error::format(path, format!("truncated or corrupt PNG: {e}"));
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder.read_info().map_err(corrupt)?;
    let (color, depth) = reader.output_color_type();
    let sample_bytes = match (color, depth) {
        (png::ColorType::Grayscale, png::BitDepth::Sixteen) => 2,
        (png::ColorType::Grayscale, png::BitDepth::Eight) if accept_8bit => 1,
        _ => return Err(Error::format(path, format!("{what}, got {color:?} with {depth:?}-bit samples"))),
    };
    let mut buf = vec![0u8; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).map_err(corrupt)?;
    let (width, height) = (info.width as usize, info.height as usize);
    let line = info.line_size;
    let mut data = Vec::with_capacity(width * height);
    for r in 0..height {
        let row = &buf[r * line..r * line + sample_bytes * width];
        if sample_bytes == 2 {
            // PNG stores 16-bit samples big-endian.
            data.extend(row.chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]])));
        } else {
            data.extend(row.iter().map(|&v| u16::from(v)));
        }
    }
    Ok(Png16 { width, height, data })
}

/// Reads a 16-bit grayscale PNG file.
pub fn read(path: &Path) -> Result<Png16> {
    let bytes = crate::input::read(path)?;
    decode(path, &bytes)
}

/// Encodes a 16-bit grayscale PNG.
pub fn encode(width: usize, height: usize, data: &[u16]) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width as u32, height as u32);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        let mut w = enc.write_header().expect("in-memory PNG header");
        let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_be_bytes()).collect();
        w.write_image_data(&bytes).expect("in-memory PNG data");
    }
    out
}

/// Depth in metres from a KITTI 16-bit map: `value / 256`, 0 stays 0 (no data).
pub fn depth_from_png16(img: &Png16) -> Vec<f32> {
    img.data.iter().map(|&v| v as f32 / 256.0).collect()
}

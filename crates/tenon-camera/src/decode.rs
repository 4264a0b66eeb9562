//! Image files to grayscale frames: PNG (any colour type, 8 or 16 bits) and binary PGM/PPM
//! (P5, P6). Colour goes to gray by [`tenon_core::image::luma`], the conversion every source
//! shares.

use std::path::Path;

use tenon_core::image::GrayImage;
use tenon_core::image::luma;

use crate::error::CameraError;

/// The largest frame side read, pixels (any camera tenon drives is far below).
pub const MAX_SIDE_PX: usize = 16_384;
/// The largest decoded frame, bytes.
const MAX_FRAME_BYTES: usize = 1 << 30;

fn image_err(path: &Path, reason: impl Into<String>) -> CameraError {
    CameraError::Image {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

/// Bound on an image file's size: a 4K frame, uncompressed, in 16-bit RGBA is 66 MB.
const MAX_IMAGE_BYTES: u64 = 256 << 20;

/// Reads an image file as a grayscale frame.
pub fn read_gray(path: &Path) -> Result<GrayImage, CameraError> {
    let bytes = tenon_core::input::read_input(path, "image", MAX_IMAGE_BYTES)?;
    decode_gray(&bytes, path)
}

/// Decodes image bytes (`path` only names them in errors).
pub fn decode_gray(bytes: &[u8], path: &Path) -> Result<GrayImage, CameraError> {
    if bytes.starts_with(b"\x89PNG") {
        decode_png(bytes, path)
    } else if bytes.starts_with(b"P5") || bytes.starts_with(b"P6") {
        decode_pnm(bytes, path)
    } else {
        Err(image_err(
            path,
            "not a PNG, binary PGM (P5) or PPM (P6) file",
        ))
    }
}

/// A PNG decoder's error on `path`, kept as the source.
fn png_err(path: &Path, source: png::DecodingError) -> CameraError {
    CameraError::Png {
        path: path.display().to_string(),
        source,
    }
}

fn decode_png(bytes: &[u8], path: &Path) -> Result<GrayImage, CameraError> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().map_err(|e| png_err(path, e))?;
    // The header's size is checked before the buffer is allocated: a 100 000 x 100 000
    // header in a tiny file must be an error, not a 10 GB allocation.
    let (hw, hh) = (reader.info().width, reader.info().height);
    if hw as usize > MAX_SIDE_PX || hh as usize > MAX_SIDE_PX {
        return Err(image_err(
            path,
            format!("size {hw}x{hh}: frames up to {MAX_SIDE_PX} pixels a side"),
        ));
    }
    let size = reader
        .output_buffer_size()
        .filter(|&n| n <= MAX_FRAME_BYTES)
        .ok_or_else(|| image_err(path, "too large"))?;
    let mut buf = vec![0u8; size];
    let info = reader.next_frame(&mut buf).map_err(|e| png_err(path, e))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let data = &buf[..info.buffer_size()];
    let channels = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => return Err(image_err(path, "palette not expanded")),
    };
    if info.bit_depth != png::BitDepth::Eight {
        return Err(image_err(
            path,
            format!("{:?} bits after expansion", info.bit_depth),
        ));
    }
    let stride = info.line_size;
    let mut pixels = Vec::with_capacity(w * h);
    for y in 0..h {
        let row = data
            .get(y * stride..y * stride + w * channels)
            .ok_or_else(|| image_err(path, "short image data"))?;
        for px in row.chunks_exact(channels) {
            pixels.push(match channels {
                1 | 2 => px[0],
                _ => luma(px[0], px[1], px[2]),
            });
        }
    }
    Ok(GrayImage {
        width: w,
        height: h,
        pixels,
    })
}

/// Binary PGM/PPM: `P5|P6 <ws> width <ws> height <ws> maxval <one ws> data`, comments from `#`
/// to the end of a line in the header.
fn decode_pnm(bytes: &[u8], path: &Path) -> Result<GrayImage, CameraError> {
    let mut fields = Vec::with_capacity(3);
    let mut i = 2;
    while fields.len() < 3 {
        while i < bytes.len() && (bytes[i].is_ascii_whitespace() || bytes[i] == b'#') {
            if bytes[i] == b'#' {
                while i < bytes.len() && bytes[i] != b'\n' {
                    i += 1;
                }
            } else {
                i += 1;
            }
        }
        let start = i;
        while i < bytes.len() && bytes[i].is_ascii_digit() {
            i += 1;
        }
        let text = std::str::from_utf8(&bytes[start..i]).unwrap_or("");
        let v: usize = text
            .parse()
            .map_err(|_| image_err(path, "bad PNM header"))?;
        fields.push(v);
    }
    // Exactly one whitespace byte before the data.
    i += 1;
    let (w, h, max) = (fields[0], fields[1], fields[2]);
    if w == 0 || h == 0 || w > MAX_SIDE_PX || h > MAX_SIDE_PX {
        return Err(image_err(path, format!("size {w}x{h}")));
    }
    if max == 0 || max > 255 {
        return Err(image_err(
            path,
            format!("maxval {max}: only 8-bit PNM is read"),
        ));
    }
    let channels = if bytes[1] == b'5' { 1 } else { 3 };
    let data = bytes
        .get(i..i + w * h * channels)
        .ok_or_else(|| image_err(path, "short image data"))?;
    let scale = |v: u8| ((u32::from(v) * 255 + max as u32 / 2) / max as u32) as u8;
    let pixels = if channels == 1 {
        data.iter().map(|v| scale(*v)).collect()
    } else {
        data.chunks_exact(3)
            .map(|p| luma(scale(p[0]), scale(p[1]), scale(p[2])))
            .collect()
    };
    Ok(GrayImage {
        width: w,
        height: h,
        pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pgm_and_ppm_decode() {
        let mut pgm = b"P5\n# a comment\n3 2\n255\n".to_vec();
        pgm.extend_from_slice(&[0, 128, 255, 10, 20, 30]);
        let g = decode_gray(&pgm, Path::new("a.pgm")).unwrap();
        assert_eq!((g.width, g.height), (3, 2));
        assert_eq!(g.pixels, [0, 128, 255, 10, 20, 30]);
        let mut ppm = b"P6 1 1 255 ".to_vec();
        ppm.extend_from_slice(&[255, 0, 0]);
        assert_eq!(decode_gray(&ppm, Path::new("a.ppm")).unwrap().pixels, [76]);
        assert!(decode_gray(b"P5 3 2 255 \x00", Path::new("short.pgm")).is_err());
        assert!(decode_gray(b"GIF89a", Path::new("x.gif")).is_err());
        assert!(decode_gray(b"P5 0 2 255 ", Path::new("zero.pgm")).is_err());
    }

    /// Issue 17 item 11: a PNG whose header claims 100000x100000 is refused before any
    /// allocation.
    #[test]
    fn a_png_header_claiming_a_huge_size_is_an_error_not_an_allocation() {
        let mut png = tenon_sim::png::encode(4, 3, 1, &[7; 12]).unwrap();
        // IHDR's width and height (bytes 16..24), with the chunk's CRC made right again.
        png[16..20].copy_from_slice(&100_000u32.to_be_bytes());
        png[20..24].copy_from_slice(&100_000u32.to_be_bytes());
        let crc = crc32fast::hash(&png[12..29]);
        png[29..33].copy_from_slice(&crc.to_be_bytes());
        let e = decode_gray(&png, Path::new("huge.png"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("100000x100000"), "{e}");
    }

    #[test]
    fn our_own_png_writer_round_trips() {
        let img = GrayImage {
            width: 4,
            height: 3,
            pixels: (0..12).map(|k| k * 20).collect(),
        };
        let dir = std::env::temp_dir().join(format!("tenon-cam-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("g.png");
        std::fs::write(&p, tenon_sim::png::encode(4, 3, 1, &img.pixels).unwrap()).unwrap();
        let back = read_gray(&p).unwrap();
        assert_eq!(back, img);
        let _ = std::fs::remove_dir_all(dir);
    }
}

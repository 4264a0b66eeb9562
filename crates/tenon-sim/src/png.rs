//! PNG output of 8-bit grayscale and RGB images through the `png` crate, with deflate
//! compression (plots and renders of mostly flat colour shrink from megabytes to kilobytes).

use crate::error::SimError;

/// Encodes `pixels` (`channels` = 1 gray or 3 RGB, row-major) as a compressed PNG file.
///
/// A buffer whose length is not `width * height * channels`, or a size PNG cannot hold, is
/// an error.
pub fn encode(
    width: usize,
    height: usize,
    channels: usize,
    pixels: &[u8],
) -> Result<Vec<u8>, SimError> {
    let colour = match channels {
        1 => png::ColorType::Grayscale,
        3 => png::ColorType::Rgb,
        other => {
            return Err(SimError::Image(format!(
                "{other} channels: PNG output takes 1 or 3"
            )));
        }
    };
    let (Ok(w), Ok(h)) = (u32::try_from(width), u32::try_from(height)) else {
        return Err(SimError::Image(format!(
            "{width}x{height} is too large for a PNG"
        )));
    };
    if width
        .checked_mul(height)
        .and_then(|n| n.checked_mul(channels))
        != Some(pixels.len())
    {
        return Err(SimError::Image(format!(
            "{} bytes for a {width}x{height}x{channels} image",
            pixels.len()
        )));
    }
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, w, h);
    enc.set_color(colour);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::High);
    let mut writer = enc.write_header()?;
    writer.write_image_data(pixels)?;
    writer.finish()?;
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_through_the_png_decoder_and_compresses_flat_images() {
        let px: Vec<u8> = (0..300 * 200 * 3)
            .map(|k| if k % 3 == 0 { 255 } else { 40 })
            .collect();
        let bytes = encode(300, 200, 3, &px).unwrap();
        assert!(bytes.len() < px.len() / 20, "{} bytes", bytes.len());
        let dec = png::Decoder::new(std::io::Cursor::new(&bytes));
        let mut reader = dec.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (300, 200));
        assert_eq!(&buf[..info.buffer_size()], &px[..]);
    }

    #[test]
    fn a_wrong_buffer_length_is_an_error() {
        assert!(encode(3, 2, 1, &[0; 5]).is_err());
        assert!(encode(3, 2, 2, &[0; 12]).is_err());
        assert!(encode(usize::MAX, 2, 1, &[0; 12]).is_err());
    }
}

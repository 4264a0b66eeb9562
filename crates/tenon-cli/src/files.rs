//! Writing a command's result files: never clobbering, refusing special files before any
//! work ([`tenon_core::output`]), and the full-frame picture with its region of interest.

use anyhow::{Context, Result, bail};

/// Writes a result file without clobbering: a symlink is followed, a device, FIFO or folder
/// refused, the bytes renamed into place (see [`tenon_core::output`]).
pub fn write_output(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    tenon_core::output::OutputFile::write_all(path, bytes)
        .with_context(|| format!("writing {}", path.display()))
}

/// A grayscale frame as RGB with the region of interest's quad drawn in red.
pub fn frame_with_roi(
    full: &tenon_core::image::GrayImage,
    quad: Option<&[[f64; 2]; 4]>,
) -> Vec<u8> {
    let mut rgb: Vec<u8> = full.pixels.iter().flat_map(|p| [*p, *p, *p]).collect();
    let Some(quad) = quad else { return rgb };
    for k in 0..4 {
        let (a, b) = (quad[k], quad[(k + 1) % 4]);
        let steps = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).max(1);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (px, py) = (a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t);
            if px >= 0.0 && py >= 0.0 && (px as usize) < full.width && (py as usize) < full.height {
                let i = 3 * (py as usize * full.width + px as usize);
                rgb[i..i + 3].copy_from_slice(&[255, 40, 40]);
            }
        }
    }
    rgb
}

/// Refuses an output folder that cannot take the results, before any work is done: an
/// existing non-folder, or a folder whose result files are not regular files.
pub fn check_out_dir(dir: &std::path::Path, files: &[&str]) -> Result<()> {
    match std::fs::metadata(dir) {
        Ok(m) if !m.is_dir() => bail!("--out {} exists and is not a folder", dir.display()),
        Ok(_) => {
            for f in files {
                tenon_core::output::resolve_target(&dir.join(f))
                    .with_context(|| format!("--out {}", dir.display()))?;
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e).with_context(|| format!("--out {}", dir.display())),
    }
}

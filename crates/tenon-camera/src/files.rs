//! Frames from image files: one file (the same frame every time, for a fixed scene or a
//! test), or a folder of them in name order (a recording), optionally looping.

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::decode::read_gray;
use crate::error::CameraError;
use crate::frame::{Frame, FrameSource};

/// One image file, read once.
#[derive(Debug)]
pub struct FileSource {
    path: PathBuf,
    frame: tenon_core::image::GrayImage,
    seq: u64,
}

impl FileSource {
    /// Reads `path`.
    pub fn open(path: &Path) -> Result<Self, CameraError> {
        Ok(Self {
            frame: read_gray(path)?,
            path: path.to_owned(),
            seq: 0,
        })
    }
}

impl FrameSource for FileSource {
    fn next_frame(&mut self) -> Result<Frame, CameraError> {
        self.seq += 1;
        Ok(Frame {
            image: self.frame.clone(),
            captured: Instant::now(),
            seq: self.seq,
        })
    }

    fn describe(&self) -> String {
        format!("image file {}", self.path.display())
    }
}

/// The images of a folder (`.png`, `.pgm`, `.ppm`), in file-name order.
#[derive(Debug)]
pub struct DirSource {
    dir: PathBuf,
    files: Vec<PathBuf>,
    next: usize,
    looping: bool,
    seq: u64,
}

impl DirSource {
    /// Lists `dir`; with `looping` the sequence starts over after the last image.
    pub fn open(dir: &Path, looping: bool) -> Result<Self, CameraError> {
        let entries = std::fs::read_dir(dir).map_err(|source| CameraError::Io {
            context: format!("listing {}", dir.display()),
            source,
        })?;
        let mut files: Vec<PathBuf> = entries
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| {
                p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(e.to_ascii_lowercase().as_str(), "png" | "pgm" | "ppm")
                })
            })
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(CameraError::NoImages(dir.display().to_string()));
        }
        Ok(Self {
            dir: dir.to_owned(),
            files,
            next: 0,
            looping,
            seq: 0,
        })
    }

    /// The images, in order.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }
}

impl FrameSource for DirSource {
    fn next_frame(&mut self) -> Result<Frame, CameraError> {
        if self.next >= self.files.len() {
            if !self.looping {
                return Err(CameraError::Ended(self.dir.display().to_string()));
            }
            self.next = 0;
        }
        let image = read_gray(&self.files[self.next])?;
        self.next += 1;
        self.seq += 1;
        Ok(Frame {
            image,
            captured: Instant::now(),
            seq: self.seq,
        })
    }

    fn describe(&self) -> String {
        format!("{} images in {}", self.files.len(), self.dir.display())
    }
}

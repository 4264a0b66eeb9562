//! A full frame, the sources that give them, and the camera that crops them to the agent's
//! view.

use std::time::Instant;

use tenon_core::image::GrayImage;

use crate::error::CameraError;

/// One full frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Grayscale, full resolution.
    pub image: GrayImage,
    /// When it was captured (or read).
    pub captured: Instant,
    /// Frames delivered so far, this one included.
    pub seq: u64,
}

/// Anything that gives frames.
pub trait FrameSource {
    /// The next frame (a live camera: the newest one).
    fn next_frame(&mut self) -> Result<Frame, CameraError>;

    /// A short description (device, format, folder).
    fn describe(&self) -> String;
}

/// A frame source and the region of interest the agent sees.
pub struct RoiCamera {
    source: Box<dyn FrameSource + Send>,
    roi_px: [[f64; 2]; 4],
    /// The frame of the last [`RoiCamera::capture`] (kept, not copied).
    last: Option<Frame>,
}

impl std::fmt::Debug for RoiCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RoiCamera")
            .field("source", &self.source.describe())
            .field("roi_px", &self.roi_px)
            .finish()
    }
}

impl RoiCamera {
    /// `roi_px`: the four corners in the full frame, clockwise from top left, pixels.
    pub fn new(
        source: Box<dyn FrameSource + Send>,
        roi_px: [[f64; 2]; 4],
    ) -> Result<Self, CameraError> {
        tenon_core::image::check_quad(&roi_px)?;
        Ok(Self {
            source,
            roi_px,
            last: None,
        })
    }

    /// The agent's 100x100 view of the next frame.
    pub fn capture(&mut self) -> Result<GrayImage, CameraError> {
        let frame = self.source.next_frame()?;
        // The frame's size is known only now: a region of interest off it is an error, not
        // a crop of the frame's clamped border.
        tenon_core::image::check_quad_in(&self.roi_px, frame.image.width, frame.image.height)?;
        let crop = tenon_core::image::crop(&frame.image, &self.roi_px)?;
        self.last = Some(frame);
        Ok(crop)
    }

    /// The full frame the last [`RoiCamera::capture`] cropped, if there was one.
    pub fn last_frame(&self) -> Option<&Frame> {
        self.last.as_ref()
    }

    /// The region of interest's corners in the full frame, pixels.
    pub fn roi_px(&self) -> [[f64; 2]; 4] {
        self.roi_px
    }

    /// The next full frame, uncropped (to choose the ROI).
    pub fn full_frame(&mut self) -> Result<Frame, CameraError> {
        self.source.next_frame()
    }

    /// The source's description.
    pub fn describe(&self) -> String {
        self.source.describe()
    }
}

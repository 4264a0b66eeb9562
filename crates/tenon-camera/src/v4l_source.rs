//! A live V4L2 camera (`/dev/videoN`): a USB/UVC camera, or a RealSense's colour node.
//!
//! The device is asked for YUYV at the configured size; the Y bytes are the gray frame, so no
//! colour conversion is needed. A device that offers only GREY is taken as it is; anything
//! else (MJPEG only, say) is refused with the formats it does offer. Frames come from four
//! memory-mapped buffers; [`FrameSource::next_frame`] returns the next one the driver fills.

use std::time::Instant;

use tenon_core::image::GrayImage;
use v4l::buffer::Type;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, FourCC};

use crate::error::CameraError;
use crate::frame::{Frame, FrameSource};

/// A streaming V4L2 device.
pub struct V4lSource {
    path: String,
    width: usize,
    height: usize,
    stride: usize,
    fourcc: FourCC,
    stream: Stream<'static>,
    seq: u64,
}

impl std::fmt::Debug for V4lSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("V4lSource")
            .field("path", &self.path)
            .field("width", &self.width)
            .field("height", &self.height)
            .finish_non_exhaustive()
    }
}

fn dev_err(path: &str, e: impl std::fmt::Display) -> CameraError {
    CameraError::Device {
        device: path.into(),
        reason: e.to_string(),
    }
}

impl V4lSource {
    /// Opens `path` at `width` x `height`.
    pub fn open(path: &str, width: u32, height: u32) -> Result<Self, CameraError> {
        let dev = Device::with_path(path).map_err(|e| dev_err(path, e))?;
        let mut fmt = dev.format().map_err(|e| dev_err(path, e))?;
        fmt.width = width;
        fmt.height = height;
        fmt.fourcc = FourCC::new(b"YUYV");
        let fmt = dev.set_format(&fmt).map_err(|e| dev_err(path, e))?;
        let yuyv = FourCC::new(b"YUYV");
        let grey = FourCC::new(b"GREY");
        if fmt.fourcc != yuyv && fmt.fourcc != grey {
            let offered: Vec<String> = dev
                .enum_formats()
                .map(|v| v.iter().map(|f| f.fourcc.to_string()).collect())
                .unwrap_or_default();
            return Err(dev_err(
                path,
                format!(
                    "gives {} frames; tenon reads YUYV or GREY (the device offers {offered:?})",
                    fmt.fourcc
                ),
            ));
        }
        let stream =
            Stream::with_buffers(&dev, Type::VideoCapture, 4).map_err(|e| dev_err(path, e))?;
        tracing::info!(
            path,
            width = fmt.width,
            height = fmt.height,
            fourcc = %fmt.fourcc,
            "V4L2 capture"
        );
        Ok(Self {
            path: path.into(),
            width: fmt.width as usize,
            height: fmt.height as usize,
            stride: fmt.stride as usize,
            fourcc: fmt.fourcc,
            stream,
            seq: 0,
        })
    }
}

impl FrameSource for V4lSource {
    fn next_frame(&mut self) -> Result<Frame, CameraError> {
        let (buf, _meta) = self.stream.next().map_err(|e| dev_err(&self.path, e))?;
        let (w, h) = (self.width, self.height);
        let bytes_per_px = if self.fourcc == FourCC::new(b"YUYV") {
            2
        } else {
            1
        };
        let stride = self.stride.max(w * bytes_per_px);
        if buf.len() < stride * (h - 1) + w * bytes_per_px {
            return Err(dev_err(
                &self.path,
                format!("a frame of {} bytes for {w}x{h}", buf.len()),
            ));
        }
        let mut pixels = Vec::with_capacity(w * h);
        for y in 0..h {
            let row = &buf[y * stride..y * stride + w * bytes_per_px];
            // YUYV: Y0 U Y1 V; the Y bytes are the luma.
            pixels.extend(row.iter().step_by(bytes_per_px).copied());
        }
        self.seq += 1;
        Ok(Frame {
            image: GrayImage {
                width: w,
                height: h,
                pixels,
            },
            captured: Instant::now(),
            seq: self.seq,
        })
    }

    fn describe(&self) -> String {
        format!(
            "V4L2 {} ({}x{} {})",
            self.path, self.width, self.height, self.fourcc
        )
    }
}

//! The sensor and camera a cell file selects: the external F/T sensor (`[ft] kind`: the UR's
//! own, a Robotiq FT 300 or an ATI Net F/T) and the eye-in-hand frame source (`[camera] kind`:
//! V4L2 or recorded files; the simulator's renderer is the cell's own).

use tenon_camera::{DirSource, FileSource, FrameSource, RoiCamera};
use tenon_ft::{CalibrationSource, Ft300, Ft300Config, FtSource, NetFt, NetFtConfig};

use crate::config::{CameraKind, CameraSection, FtKind, FtSection};
use crate::error::CellError;

/// Opens the frame source of `cfg` (`v4l` or `files`), uncropped; `None` for the other kinds.
pub fn open_frame_source(
    cfg: &CameraSection,
) -> Result<Option<Box<dyn FrameSource + Send>>, CellError> {
    Ok(Some(match cfg.kind {
        CameraKind::None | CameraKind::Sim => return Ok(None),
        CameraKind::Files => {
            let path = cfg.path.as_ref().ok_or_else(|| {
                CellError::Config("camera.kind = \"files\" needs camera.path".into())
            })?;
            if path.is_dir() {
                Box::new(DirSource::open(path, cfg.loop_frames)?)
            } else {
                Box::new(FileSource::open(path)?)
            }
        }
        CameraKind::V4l => open_v4l(cfg)?,
    }))
}

/// Opens the real camera of `cfg` (`v4l` or `files`) with its region of interest; `None` for
/// the other kinds.
pub fn open_camera(cfg: &CameraSection) -> Result<Option<RoiCamera>, CellError> {
    let Some(source) = open_frame_source(cfg)? else {
        return Ok(None);
    };
    let roi = cfg.roi_px.ok_or_else(|| {
        CellError::Config(
            "camera.roi_px is required for a real camera: the four corners of the region of \
             interest in the full frame (`tenon camera-check` writes a frame to choose them)"
                .into(),
        )
    })?;
    Ok(Some(RoiCamera::new(source, roi)?))
}

#[cfg(feature = "v4l")]
fn open_v4l(cfg: &CameraSection) -> Result<Box<dyn FrameSource + Send>, CellError> {
    let device = cfg
        .device
        .as_deref()
        .ok_or_else(|| CellError::Config("camera.kind = \"v4l\" needs camera.device".into()))?;
    let [w, h] = cfg.resolution_px;
    Ok(Box::new(tenon_camera::v4l_source::V4lSource::open(
        device, w, h,
    )?))
}

#[cfg(not(feature = "v4l"))]
fn open_v4l(_cfg: &CameraSection) -> Result<Box<dyn FrameSource + Send>, CellError> {
    Err(CellError::Config(
        "camera.kind = \"v4l\": this tenon was built without V4L2 support; build it with \
         `--features v4l` (needs libclang-dev)"
            .into(),
    ))
}

/// Opens the external F/T sensor of `cfg`, if it names one.
pub fn open_ft(cfg: &FtSection) -> Result<Option<Box<dyn FtSource + Send>>, CellError> {
    let max_age = std::time::Duration::from_secs_f64(cfg.max_age_ms * 1e-3);
    match cfg.kind {
        FtKind::Ur => Ok(None),
        FtKind::Ft300 => {
            let device = cfg.device.as_deref().unwrap_or_default();
            let ft = Ft300::open(
                device,
                Ft300Config {
                    max_age,
                    ..Ft300Config::default()
                },
            )?;
            tracing::info!("{}", ft.describe());
            Ok(Some(Box::new(ft)))
        }
        FtKind::Netft => {
            let mut c = NetFtConfig::new(cfg.device.as_deref().unwrap_or_default());
            c.rdt_port = cfg.rdt_port;
            c.calibration = match &cfg.calibration_file {
                Some(p) => CalibrationSource::File(p.clone()),
                None => CalibrationSource::Http {
                    port: cfg.http_port,
                },
            };
            c.max_age = Some(max_age);
            let ft = NetFt::open(&c)?;
            tracing::info!("{}", ft.describe());
            Ok(Some(Box::new(ft)))
        }
    }
}

//! Frame sources and the shared crop: a folder plays in order, a file repeats, and the crop of
//! a full simulated frame matches the simulator's own 100x100 view, because both use the same
//! region-of-interest mapping.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;

use nalgebra::{UnitQuaternion, Vector3};
use tenon_camera::{CameraError, DirSource, FileSource, FrameSource, RoiCamera};
use tenon_core::Pose;
use tenon_core::image::GrayImage;
use tenon_sim::camera::{Camera, CameraConfig};
use tenon_sim::{ContactSim, SimConfig};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tenon-cam-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn flat(value: u8) -> GrayImage {
    GrayImage {
        width: 8,
        height: 6,
        pixels: vec![value; 48],
    }
}

fn write_png(path: &std::path::Path, img: &GrayImage) {
    std::fs::write(
        path,
        tenon_sim::png::encode(img.width, img.height, 1, &img.pixels).unwrap(),
    )
    .unwrap();
}

#[test]
fn a_folder_plays_in_name_order_and_ends_or_loops() {
    let d = dir("seq");
    for (name, v) in [("b.png", 20u8), ("a.png", 10), ("c.png", 30)] {
        write_png(&d.join(name), &flat(v));
    }
    std::fs::write(d.join("notes.txt"), "not an image").unwrap();
    let mut s = DirSource::open(&d, false).unwrap();
    assert_eq!(s.files().len(), 3);
    let got: Vec<u8> = (0..3)
        .map(|_| s.next_frame().unwrap().image.pixels[0])
        .collect();
    assert_eq!(got, [10, 20, 30]);
    assert!(matches!(s.next_frame(), Err(CameraError::Ended(_))));
    let mut l = DirSource::open(&d, true).unwrap();
    let got: Vec<u8> = (0..4)
        .map(|_| l.next_frame().unwrap().image.pixels[0])
        .collect();
    assert_eq!(got, [10, 20, 30, 10]);
    let empty = dir("empty");
    assert!(matches!(
        DirSource::open(&empty, false),
        Err(CameraError::NoImages(_))
    ));
    assert!(DirSource::open(&d.join("missing"), false).is_err());
}

#[test]
fn a_file_repeats_and_a_bad_one_is_a_clear_error() {
    let d = dir("file");
    let p = d.join("one.png");
    write_png(&p, &flat(77));
    let mut s = FileSource::open(&p).unwrap();
    assert_eq!(s.next_frame().unwrap().seq, 1);
    let f = s.next_frame().unwrap();
    assert_eq!((f.seq, f.image.pixels[5]), (2, 77));
    let bad = d.join("bad.png");
    std::fs::write(&bad, b"\x89PNG\r\n\x1a\nnot really").unwrap();
    let err = FileSource::open(&bad).unwrap_err();
    assert!(err.to_string().contains("bad.png"), "{err}");
}

#[test]
fn cropping_a_full_simulated_frame_matches_the_simulators_view() {
    let params = SimConfig::default().to_params().unwrap();
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    // The peg's tip 3 mm off the hole and 1 mm above the plate, as at an FT start.
    let sim = ContactSim::new(params, Pose::new(Vector3::new(3e-3, 0.0, 41e-3), down)).unwrap();
    let cfg = CameraConfig {
        noise: 0.0,
        blur_px: 0.0,
        exposure_jitter: 0.0,
        ..Default::default()
    };
    let mut cam = Camera::new(&cfg, &sim, 0).unwrap();
    let view = cam.render_roi(&sim);
    let full = cam.render_full(&sim);
    let d = dir("sim");
    let p = d.join("full.png");
    write_png(&p, &full);
    let mut real = RoiCamera::new(Box::new(FileSource::open(&p).unwrap()), cam.roi_px()).unwrap();
    let cropped = real.capture().unwrap();
    assert_eq!((cropped.width, cropped.height), (100, 100));
    let mad: f64 = view
        .pixels
        .iter()
        .zip(&cropped.pixels)
        .map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs())
        .sum::<f64>()
        / 10_000.0;
    eprintln!("mean absolute difference {mad:.2} grey levels");
    // Ray per output pixel against a resampled frame: edges differ by a pixel's footprint.
    assert!(mad < 2.0, "mean absolute difference {mad} grey levels");
    // And the hole is where the simulator sees it: the dark pixels agree.
    let dark = |img: &GrayImage| {
        img.pixels
            .iter()
            .map(|p| usize::from(*p < 40))
            .sum::<usize>()
    };
    let (a, b) = (dark(&view), dark(&cropped));
    eprintln!("dark pixels: simulator {a}, crop {b}");
    assert!(
        a > 100 && (a as f64 - b as f64).abs() < 0.1 * a as f64,
        "{a} vs {b}"
    );
}

#[cfg(feature = "v4l")]
#[test]
fn a_missing_v4l_device_is_a_clear_error() {
    let err =
        tenon_camera::v4l_source::V4lSource::open("/dev/tenon-no-video", 640, 480).unwrap_err();
    assert!(err.to_string().contains("/dev/tenon-no-video"), "{err}");
}

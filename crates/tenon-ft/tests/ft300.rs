//! The FT 300 driver against the emulator on a pseudo-terminal: identification, the stream,
//! the jam of a stream left running, software zero, and the faults a cable and a sensor can
//! have (CRC errors, lost bytes, a stall).
#![allow(clippy::unwrap_used)]

mod common;

use common::poll_until;

use std::time::{Duration, Instant};

use tenon_ft::ft300_driver::{Ft300, Ft300Config};
use tenon_ft::ft300_emu::{Ft300Emulator, Ft300Faults};
use tenon_ft::{FtError, FtSource};

#[test]
fn identifies_streams_and_zeroes() {
    let emu = Ft300Emulator::start().unwrap();
    emu.set_wrench([1.23, -4.56, 10.0, 0.123, -0.045, 0.001]);
    let mut ft = Ft300::open(emu.path(), Ft300Config::default()).unwrap();
    assert_eq!(ft.identity().firmware, "FTS-3.0.1");
    assert_eq!(ft.identity().serial, "F-12345");
    assert!(emu.is_streaming());
    let w = poll_until(&mut ft, |w| (w[2] - 10.0).abs() < 1e-9);
    assert!(
        (w[0] - 1.23).abs() < 1e-9 && (w[4] + 0.045).abs() < 1e-9,
        "{w:?}"
    );
    ft.zero().unwrap();
    emu.set_wrench([1.23, -4.56, 12.5, 0.123, -0.045, 0.001]);
    let w = poll_until(&mut ft, |w| w[2].abs() > 1.0);
    assert!((w[2] - 2.5).abs() < 1e-9 && w[0].abs() < 1e-9, "{w:?}");
    assert!(ft.describe().contains("FT 300"));
    let n = ft.stats().samples;
    assert!(n > 0);
    ft.stop().unwrap();
    std::thread::sleep(Duration::from_millis(50));
    assert!(!emu.is_streaming(), "the jam should stop the stream");
}

#[test]
fn a_stream_left_running_is_jammed_before_modbus() {
    let emu = Ft300Emulator::start().unwrap();
    emu.stream_now();
    let mut ft = Ft300::open(emu.path(), Ft300Config::default()).unwrap();
    assert_eq!(emu.jams(), 1);
    assert_eq!(ft.identity().firmware, "FTS-3.0.1");
    poll_until(&mut ft, |_| true);
}

#[test]
fn crc_errors_and_lost_bytes_are_skipped_and_counted() {
    let emu = Ft300Emulator::start().unwrap();
    emu.set_wrench([0.0, 0.0, 5.0, 0.0, 0.0, 0.0]);
    let mut ft = Ft300::open(emu.path(), Ft300Config::default()).unwrap();
    poll_until(&mut ft, |_| true);
    emu.set_faults(Ft300Faults {
        crc_error_every: 3,
        drop_byte_every: 5,
        stall: false,
    });
    let until = Instant::now() + Duration::from_millis(400);
    let mut good = 0;
    while Instant::now() < until {
        if let Ok(s) = ft.poll() {
            // A damaged frame is never taken for a reading.
            assert!((s.wrench.force_n.z - 5.0).abs() < 1e-9, "{s:?}");
            good += 1;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(good > 10);
    let st = ft.stats();
    assert!(st.bad_frames >= 5, "{st:?}");
    assert!(st.samples >= 15, "{st:?}");
}

#[test]
fn a_stall_is_stale_then_lost() {
    let emu = Ft300Emulator::start().unwrap();
    let mut ft = Ft300::open(emu.path(), Ft300Config::default()).unwrap();
    poll_until(&mut ft, |_| true);
    emu.set_faults(Ft300Faults {
        stall: true,
        ..Default::default()
    });
    std::thread::sleep(Duration::from_millis(40));
    // Drain what was in flight, then the newest sample is too old.
    let _ = ft.poll();
    std::thread::sleep(Duration::from_millis(30));
    let err = ft.poll().unwrap_err();
    assert!(matches!(err, FtError::Stale { .. }), "{err}");
    std::thread::sleep(Duration::from_millis(100));
    let err = ft.poll().unwrap_err();
    assert!(matches!(err, FtError::StreamLost { .. }), "{err}");
    // It recovers when the sensor does.
    emu.set_faults(Ft300Faults::default());
    std::thread::sleep(Duration::from_millis(50));
    poll_until(&mut ft, |_| true);
}

#[test]
fn a_missing_device_is_a_clear_error() {
    let err = Ft300::open("/dev/tenon-no-such-tty", Ft300Config::default()).unwrap_err();
    assert!(err.to_string().contains("/dev/tenon-no-such-tty"), "{err}");
}

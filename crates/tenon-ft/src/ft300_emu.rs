//! An FT 300 on a pseudo-terminal: Modbus mode (FC03 of the wrench, firmware and serial
//! registers; FC16 of 0x0200 to register 410 starts the stream), stream mode (a frame every
//! 10 ms; ten 0xFF bytes in a row are taken as the jam and return it to Modbus), and fault
//! injection (CRC errors, dropped bytes, a stall).
//!
//! The driver, or any serial client (`minimalmodbus`), opens [`Ft300Emulator::path`] as it
//! would a `/dev/ttyUSB*`.

use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serialport::{SerialPort, TTYPort};

use crate::crc::{crc_ok, with_crc};
use crate::error::FtError;
use crate::ft300::{self, REG_STREAM, SLAVE, STREAM_START};

/// Faults to inject.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Ft300Faults {
    /// Corrupt the CRC of every n-th stream frame (0: never).
    pub crc_error_every: u32,
    /// Drop one byte of every n-th stream frame (0: never).
    pub drop_byte_every: u32,
    /// Send no stream frames at all (a stalled sensor or a cut cable).
    pub stall: bool,
}

#[derive(Debug, Default)]
struct Shared {
    wrench: Mutex<[f64; 6]>,
    faults: Mutex<Ft300Faults>,
    stop: AtomicBool,
    streaming: AtomicBool,
    frames_sent: AtomicU64,
    jams: AtomicU64,
    modbus_requests: AtomicU64,
}

/// A running emulator. Dropping it stops it.
#[derive(Debug)]
pub struct Ft300Emulator {
    path: String,
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    // Held open so the master side never sees a hang-up between clients.
    _slave: TTYPort,
}

/// Register values the emulator serves besides the wrench.
const FIRMWARE: [u16; 3] = [0x4654, 0x5303, 0x0001]; // "FTS" 3.0.1
const SERIAL: [u16; 4] = [0x462D, 0x3132, 0x3334, 0x3500]; // "F-12345"

impl Ft300Emulator {
    /// Opens a pseudo-terminal pair and starts serving on its master side.
    pub fn start() -> Result<Self, FtError> {
        let (mut master, slave) = TTYPort::pair().map_err(|e| FtError::SerialPort {
            path: "pty pair".into(),
            source: e,
        })?;
        let path = slave.name().ok_or_else(|| FtError::Serial {
            path: "pty pair".into(),
            reason: "the slave side has no name".into(),
        })?;
        master
            .set_timeout(Duration::from_millis(2))
            .map_err(|e| FtError::SerialPort {
                path: path.clone(),
                source: e,
            })?;
        let shared = Arc::new(Shared::default());
        let s = shared.clone();
        let thread = std::thread::spawn(move || serve(master, &s));
        Ok(Self {
            path,
            shared,
            thread: Some(thread),
            _slave: slave,
        })
    }

    /// The device path to open.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// The wrench the sensor measures, `[F; M]` in N and N m.
    pub fn set_wrench(&self, w: [f64; 6]) {
        *self.shared.wrench.lock().unwrap_or_else(|p| p.into_inner()) = w;
    }

    /// Faults from now on.
    pub fn set_faults(&self, f: Ft300Faults) {
        *self.shared.faults.lock().unwrap_or_else(|p| p.into_inner()) = f;
    }

    /// Starts streaming without being asked (as a sensor left streaming by an earlier
    /// session).
    pub fn stream_now(&self) {
        self.shared.streaming.store(true, Ordering::Relaxed);
    }

    /// Whether it is streaming.
    pub fn is_streaming(&self) -> bool {
        self.shared.streaming.load(Ordering::Relaxed)
    }

    /// Stream frames sent.
    pub fn frames_sent(&self) -> u64 {
        self.shared.frames_sent.load(Ordering::Relaxed)
    }

    /// Jams seen.
    pub fn jams(&self) -> u64 {
        self.shared.jams.load(Ordering::Relaxed)
    }

    /// Modbus requests answered.
    pub fn modbus_requests(&self) -> u64 {
        self.shared.modbus_requests.load(Ordering::Relaxed)
    }
}

impl Drop for Ft300Emulator {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn register(shared: &Shared, addr: u16) -> Option<u16> {
    let w = *shared.wrench.lock().unwrap_or_else(|p| p.into_inner());
    let raw = ft300::raw_from_wrench(w);
    match addr {
        180..=185 => Some(raw[usize::from(addr - 180)] as u16),
        190..=192 => Some(0), // accelerometer
        500..=502 => Some(FIRMWARE[usize::from(addr - 500)]),
        510..=513 => Some(SERIAL[usize::from(addr - 510)]),
        514 => Some(2018),
        _ => None,
    }
}

fn exception(fc: u8, code: u8) -> Vec<u8> {
    with_crc(&[SLAVE, fc | 0x80, code])
}

/// Answers one whole request at the front of `buf`; returns the bytes used and the reply, or
/// `None` while the request is incomplete.
fn modbus(buf: &[u8], shared: &Shared) -> Option<(usize, Option<Vec<u8>>)> {
    if buf.is_empty() {
        return None;
    }
    if buf[0] != SLAVE {
        // Not for us (or line noise): skip a byte.
        return Some((1, None));
    }
    if buf.len() < 2 {
        return None;
    }
    let len = match buf[1] {
        0x03 => 8,
        0x10 => {
            if buf.len() < 7 {
                return None;
            }
            9 + usize::from(buf[6])
        }
        _ => 8,
    };
    if buf.len() < len {
        return None;
    }
    let req = &buf[..len];
    if !crc_ok(req) {
        // A real slave stays silent on a bad CRC.
        return Some((1, None));
    }
    shared.modbus_requests.fetch_add(1, Ordering::Relaxed);
    let start = u16::from_be_bytes([req[2], req[3]]);
    let count = u16::from_be_bytes([req[4], req[5]]);
    let reply = match req[1] {
        0x03 => {
            let regs: Option<Vec<u16>> = (0..count)
                .map(|k| register(shared, start.wrapping_add(k)))
                .collect();
            match regs {
                Some(r) if (1..=125).contains(&count) => {
                    let mut v = vec![SLAVE, 0x03, (2 * count) as u8];
                    for x in r {
                        v.extend_from_slice(&x.to_be_bytes());
                    }
                    with_crc(&v)
                }
                _ => exception(0x03, 2),
            }
        }
        0x10 => {
            let value = req.get(7..9).map(|b| u16::from_be_bytes([b[0], b[1]]));
            if start == REG_STREAM && count == 1 && value == Some(STREAM_START) {
                shared.streaming.store(true, Ordering::Relaxed);
                with_crc(&req[..6])
            } else {
                exception(0x10, 2)
            }
        }
        fc => exception(fc, 1),
    };
    Some((len, Some(reply)))
}

fn serve(mut port: TTYPort, shared: &Shared) {
    let period = Duration::from_secs_f64(1.0 / ft300::STREAM_HZ);
    let mut next_frame = Instant::now();
    let mut buf: Vec<u8> = Vec::new();
    let mut ff_run = 0usize;
    let mut frame_no: u64 = 0;
    let mut chunk = [0u8; 512];
    while !shared.stop.load(Ordering::Relaxed) {
        match port.read(&mut chunk) {
            Ok(n) => {
                for &b in &chunk[..n] {
                    if shared.streaming.load(Ordering::Relaxed) {
                        ff_run = if b == 0xFF { ff_run + 1 } else { 0 };
                        if ff_run >= 10 {
                            shared.streaming.store(false, Ordering::Relaxed);
                            shared.jams.fetch_add(1, Ordering::Relaxed);
                            ff_run = 0;
                            buf.clear();
                        }
                    } else if b != 0xFF || !buf.is_empty() {
                        // The rest of a jam is not a request.
                        buf.push(b);
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
        while let Some((used, reply)) = modbus(&buf, shared) {
            buf.drain(..used);
            if let Some(r) = reply
                && port.write_all(&r).is_err()
            {
                break;
            }
        }
        let streaming = shared.streaming.load(Ordering::Relaxed);
        if streaming && Instant::now() >= next_frame {
            next_frame += period;
            if Instant::now() > next_frame + period * 10 {
                next_frame = Instant::now();
            }
            let faults = *shared.faults.lock().unwrap_or_else(|p| p.into_inner());
            if faults.stall {
                continue;
            }
            frame_no += 1;
            let w = *shared.wrench.lock().unwrap_or_else(|p| p.into_inner());
            let mut f = ft300::encode_frame(ft300::raw_from_wrench(w)).to_vec();
            if faults.crc_error_every > 0
                && frame_no.is_multiple_of(u64::from(faults.crc_error_every))
            {
                f[14] ^= 0x5A;
            }
            if faults.drop_byte_every > 0
                && frame_no.is_multiple_of(u64::from(faults.drop_byte_every))
            {
                f.remove(7);
            }
            if port.write_all(&f).is_ok() {
                shared.frames_sent.fetch_add(1, Ordering::Relaxed);
            }
        } else if !streaming {
            next_frame = Instant::now();
        }
    }
}

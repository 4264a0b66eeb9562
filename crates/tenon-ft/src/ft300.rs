//! Robotiq FT 300: Modbus RTU and the 100 Hz data stream (docs/research/protocols.md 3).
//!
//! The serial line is 19200 bps, 8N1, no flow control; the sensor is Modbus slave 9.
//!
//! ```text
//! FC03 read:   09 03 <u16 start> <u16 count> CRC        -> 09 03 <u8 bytes> <u16 BE...> CRC
//! FC16 write:  09 10 <u16 start> <u16 count> <u8 bytes> <u16 BE...> CRC -> 09 10 <start> <count> CRC
//! exception:   09 <fc | 0x80> <u8 code> CRC
//! stream:      20 4E <Fx Fy Fz Mx My Mz: i16 LE> CRC (over the first 14 bytes), 16 bytes
//!              F = v / 100 N, M = v / 1000 N m
//! ```
//!
//! Writing 0x0200 to register 410 starts the stream; about 50 bytes of 0xFF (the "jam")
//! stop it, and the sensor answers Modbus again. The stream parser scans for the `20 4E`
//! header and checks the CRC; a bad frame costs one byte of resynchronisation, never a panic.

use crate::crc::{crc_ok, with_crc};
use crate::error::FtError;

/// The sensor's Modbus slave id.
pub const SLAVE: u8 = 9;
/// Line rate, bits/s.
pub const BAUD: u32 = 19_200;
/// Fx, Fy, Fz, Mx, My, Mz (i16, N x 100 and N m x 1000).
pub const REG_WRENCH: u16 = 180;
/// Stream control: write [`STREAM_START`] to start.
pub const REG_STREAM: u16 = 410;
/// The value that starts the stream.
pub const STREAM_START: u16 = 0x0200;
/// Firmware, three registers of ASCII pairs ("FTS" and the version bytes).
pub const REG_FIRMWARE: u16 = 500;
/// Serial number, four registers.
pub const REG_SERIAL: u16 = 510;
/// Bytes of 0xFF that stop the stream.
pub const JAM_LEN: usize = 50;
/// Bytes of a stream frame.
pub const FRAME_LEN: usize = 16;
/// The stream frame header.
pub const FRAME_HEADER: [u8; 2] = [0x20, 0x4E];
/// Stream rate, Hz.
pub const STREAM_HZ: f64 = 100.0;

/// Function codes.
const FC_READ: u8 = 0x03;
const FC_WRITE: u8 = 0x10;

/// An FC03 request for `count` registers from `start`.
pub fn read_request(start: u16, count: u16) -> Vec<u8> {
    let [s0, s1] = start.to_be_bytes();
    let [c0, c1] = count.to_be_bytes();
    with_crc(&[SLAVE, FC_READ, s0, s1, c0, c1])
}

/// An FC16 request writing `values` from `start`.
pub fn write_request(start: u16, values: &[u16]) -> Vec<u8> {
    let [s0, s1] = start.to_be_bytes();
    // At most 123 registers in one FC16; the driver writes one.
    let count = values.len().min(123) as u16;
    let [c0, c1] = count.to_be_bytes();
    let mut v = vec![SLAVE, FC_WRITE, s0, s1, c0, c1, (count * 2) as u8];
    for x in values.iter().take(count as usize) {
        v.extend_from_slice(&x.to_be_bytes());
    }
    with_crc(&v)
}

/// Bytes of the reply to an FC03 request for `count` registers.
pub fn read_reply_len(count: u16) -> usize {
    5 + 2 * usize::from(count)
}

/// Bytes of the reply to an FC16 request.
pub const WRITE_REPLY_LEN: usize = 8;

/// Bytes of an exception reply.
pub const EXCEPTION_LEN: usize = 5;

fn check_exception(reply: &[u8], fc: u8) -> Result<(), FtError> {
    if reply.len() >= EXCEPTION_LEN && reply[1] == fc | 0x80 && crc_ok(&reply[..EXCEPTION_LEN]) {
        return Err(FtError::ModbusException {
            function: fc,
            code: reply[2],
        });
    }
    Ok(())
}

/// Parses the reply to an FC03 request for `count` registers.
pub fn parse_read_reply(reply: &[u8], count: u16) -> Result<Vec<u16>, FtError> {
    check_exception(reply, FC_READ)?;
    let n = read_reply_len(count);
    if reply.len() < n {
        return Err(FtError::Frame(format!(
            "FC03 reply of {} bytes, expected {n}",
            reply.len()
        )));
    }
    let r = &reply[..n];
    if r[0] != SLAVE || r[1] != FC_READ || usize::from(r[2]) != 2 * usize::from(count) {
        return Err(FtError::Frame(format!(
            "FC03 reply header {:02x?}",
            &r[..3]
        )));
    }
    if !crc_ok(r) {
        return Err(FtError::Crc("FC03 reply".into()));
    }
    Ok(r[3..n - 2]
        .chunks_exact(2)
        .map(|c| u16::from_be_bytes([c[0], c[1]]))
        .collect())
}

/// Parses the echo of an FC16 request.
pub fn parse_write_reply(reply: &[u8], start: u16, count: u16) -> Result<(), FtError> {
    check_exception(reply, FC_WRITE)?;
    if reply.len() < WRITE_REPLY_LEN {
        return Err(FtError::Frame(format!(
            "FC16 reply of {} bytes, expected {WRITE_REPLY_LEN}",
            reply.len()
        )));
    }
    let r = &reply[..WRITE_REPLY_LEN];
    let [s0, s1] = start.to_be_bytes();
    let [c0, c1] = count.to_be_bytes();
    if r[..6] != [SLAVE, FC_WRITE, s0, s1, c0, c1] {
        return Err(FtError::Frame(format!("FC16 reply {:02x?}", &r[..6])));
    }
    if !crc_ok(r) {
        return Err(FtError::Crc("FC16 reply".into()));
    }
    Ok(())
}

/// The wrench of raw register or stream values: `[N x 100; N m x 1000]`.
pub fn wrench_from_raw(raw: [i16; 6]) -> [f64; 6] {
    std::array::from_fn(|k| f64::from(raw[k]) / if k < 3 { 100.0 } else { 1000.0 })
}

/// Raw values of a wrench (saturating at the i16 range: +-327 N, +-32.7 N m).
pub fn raw_from_wrench(w: [f64; 6]) -> [i16; 6] {
    std::array::from_fn(|k| {
        let scale = if k < 3 { 100.0 } else { 1000.0 };
        (w[k] * scale)
            .round()
            .clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    })
}

/// One stream frame for `raw`.
pub fn encode_frame(raw: [i16; 6]) -> [u8; FRAME_LEN] {
    let mut f = [0u8; FRAME_LEN];
    f[..2].copy_from_slice(&FRAME_HEADER);
    for (k, v) in raw.iter().enumerate() {
        f[2 + 2 * k..4 + 2 * k].copy_from_slice(&v.to_le_bytes());
    }
    let crc = crate::crc::crc16(&f[..14]);
    f[14..].copy_from_slice(&crc.to_le_bytes());
    f
}

/// Counts of what the stream parser saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamStats {
    /// Valid frames.
    pub frames: u64,
    /// Frames with a header but a bad CRC.
    pub crc_errors: u64,
    /// Bytes skipped to find a header.
    pub skipped_bytes: u64,
}

/// Finds frames in the byte stream.
#[derive(Debug, Default)]
pub struct StreamParser {
    buf: Vec<u8>,
    /// What was seen so far.
    pub stats: StreamStats,
}

impl StreamParser {
    /// A parser with nothing buffered.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds bytes; returns the raw values of the whole valid frames among them, in order.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<[i16; 6]> {
        self.buf.extend_from_slice(bytes);
        let mut out = Vec::new();
        let mut i = 0;
        while self.buf.len() - i >= FRAME_LEN {
            let f = &self.buf[i..i + FRAME_LEN];
            if f[..2] != FRAME_HEADER {
                i += 1;
                self.stats.skipped_bytes += 1;
                continue;
            }
            if !crc_ok(f) {
                // A header inside noise, or a damaged frame: resynchronise one byte on.
                self.stats.crc_errors += 1;
                i += 1;
                self.stats.skipped_bytes += 1;
                continue;
            }
            out.push(std::array::from_fn(|k| {
                i16::from_le_bytes([f[2 + 2 * k], f[3 + 2 * k]])
            }));
            self.stats.frames += 1;
            i += FRAME_LEN;
        }
        self.buf.drain(..i);
        out
    }

    /// Drops what is buffered (after a jam or a reconnect).
    pub fn clear(&mut self) {
        self.buf.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_match_the_manuals_bytes() {
        assert_eq!(
            read_request(REG_WRENCH, 6),
            [0x09, 0x03, 0x00, 0xB4, 0x00, 0x06, 0x84, 0xA6]
        );
        assert_eq!(
            write_request(REG_STREAM, &[STREAM_START]),
            [
                0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x02, 0x02, 0x00, 0xCD, 0xCA
            ]
        );
        parse_write_reply(&[0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x21, 0x52], 410, 1).unwrap();
        // The stream example of protocols.md 3.
        let raw = raw_from_wrench([1.23, -4.56, 10.0, 0.123, -0.045, 0.001]);
        let f = encode_frame(raw);
        assert_eq!(
            f,
            [
                0x20, 0x4e, 0x7b, 0x00, 0x38, 0xfe, 0xe8, 0x03, 0x7b, 0x00, 0xd3, 0xff, 0x01, 0x00,
                0x30, 0xfb
            ]
        );
        let w = wrench_from_raw(raw);
        assert!((w[1] + 4.56).abs() < 1e-12 && (w[4] + 0.045).abs() < 1e-12);
    }

    #[test]
    fn read_replies_and_exceptions() {
        let mut r = vec![0x09, 0x03, 0x04, 0x46, 0x54, 0x53, 0x03];
        r = with_crc(&r);
        assert_eq!(parse_read_reply(&r, 2).unwrap(), [0x4654, 0x5303]);
        let mut bad = r.clone();
        bad[4] ^= 1;
        assert!(matches!(parse_read_reply(&bad, 2), Err(FtError::Crc(_))));
        assert!(parse_read_reply(&r[..5], 2).is_err());
        let exc = with_crc(&[0x09, 0x83, 0x02]);
        assert!(matches!(
            parse_read_reply(&exc, 2),
            Err(FtError::ModbusException {
                function: 3,
                code: 2
            })
        ));
    }

    #[test]
    fn the_parser_resynchronises_after_noise_and_damage() {
        let a = encode_frame([100, 200, 300, 1, 2, 3]);
        let b = encode_frame([-1, -2, -3, -4, -5, -6]);
        let mut damaged = a;
        damaged[5] ^= 0x10;
        let mut bytes = vec![0x4e, 0x20, 0xff, 0x20];
        bytes.extend_from_slice(&damaged);
        bytes.extend_from_slice(&a);
        bytes.extend_from_slice(&b[..7]);
        let mut p = StreamParser::new();
        let got = p.push(&bytes);
        assert_eq!(got, [[100, 200, 300, 1, 2, 3]]);
        assert_eq!(p.stats.crc_errors, 1);
        // The rest of b arrives later.
        assert_eq!(p.push(&b[7..]), [[-1, -2, -3, -4, -5, -6]]);
        assert_eq!(p.stats.frames, 2);
    }
}

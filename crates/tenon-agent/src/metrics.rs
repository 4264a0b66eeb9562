//! The one metrics sink: every scalar goes to `metrics.csv` and to a TensorBoard event file in
//! the run folder, keyed as cleanrl does (`charts/episode_reward`, `losses/td_loss`).
//!
//! A TensorBoard event file is a TFRecord stream of `Event` protocol buffers:
//! ```text
//! record = length u64 LE | masked CRC-32C of length u32 LE | data | masked CRC-32C of data u32 LE
//! masked(c) = ((c >> 15) | (c << 17)) + 0xa282ead8
//! Event   { double wall_time = 1; int64 step = 2; string file_version = 3; Summary summary = 5; }
//! Summary { repeated Value value = 1; }   Value { string tag = 1; float simple_value = 2; }
//! ```
//! The first event carries `file_version = "brain.Event:2"`, as TensorBoard expects.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::error::AgentError;

/// CRC-32C (Castagnoli), bitwise; event records are small.
pub fn crc32c(bytes: &[u8]) -> u32 {
    let mut crc = !0_u32;
    for b in bytes {
        crc ^= u32::from(*b);
        for _ in 0..8 {
            let mask = (crc & 1).wrapping_neg();
            crc = (crc >> 1) ^ (0x82f6_3b78 & mask);
        }
    }
    !crc
}

fn masked_crc(bytes: &[u8]) -> u32 {
    let c = crc32c(bytes);
    c.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn key(out: &mut Vec<u8>, field: u64, wire: u64) {
    varint(out, (field << 3) | wire);
}

fn bytes_field(out: &mut Vec<u8>, field: u64, data: &[u8]) {
    key(out, field, 2);
    varint(out, data.len() as u64);
    out.extend_from_slice(data);
}

/// One `Event` with a wall time, a step and either a file version or one scalar.
pub fn encode_event(wall_time_s: f64, step: u64, body: EventBody<'_>) -> Vec<u8> {
    let mut e = Vec::new();
    key(&mut e, 1, 1);
    e.extend_from_slice(&wall_time_s.to_le_bytes());
    key(&mut e, 2, 0);
    varint(&mut e, step);
    match body {
        EventBody::FileVersion(v) => bytes_field(&mut e, 3, v.as_bytes()),
        EventBody::Scalar { tag, value } => {
            let mut val = Vec::new();
            bytes_field(&mut val, 1, tag.as_bytes());
            key(&mut val, 2, 5);
            val.extend_from_slice(&value.to_le_bytes());
            let mut summary = Vec::new();
            bytes_field(&mut summary, 1, &val);
            bytes_field(&mut e, 5, &summary);
        }
    }
    e
}

/// What an event carries.
#[derive(Debug, Clone, Copy)]
pub enum EventBody<'a> {
    /// The file's first event.
    FileVersion(&'a str),
    /// A scalar summary.
    Scalar {
        /// Its tag, `section/name`.
        tag: &'a str,
        /// Its value.
        value: f32,
    },
}

/// Frames one TFRecord.
pub fn encode_record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc(data).to_le_bytes());
    out
}

fn now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// CSV and TensorBoard, appended to.
#[derive(Debug)]
pub struct MetricsSink {
    csv: BufWriter<File>,
    events: BufWriter<File>,
    csv_path: PathBuf,
}

impl MetricsSink {
    /// Opens (appending) `metrics.csv` and a new event file in `dir`.
    pub fn open(dir: &Path) -> Result<Self, AgentError> {
        let csv_path = dir.join("metrics.csv");
        let new = !csv_path.exists();
        let csv = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&csv_path)
            .map_err(|e| AgentError::io(format!("opening {}", csv_path.display()), e))?;
        let mut csv = BufWriter::new(csv);
        if new {
            csv.write_all(b"step,wall_time_s,key,value\n")
                .map_err(|e| AgentError::io(format!("writing {}", csv_path.display()), e))?;
        }
        let wall = now_s();
        // A new file per process, as TensorBoard's own writers do; it reads them all.
        let secs = wall as u64;
        let ev_path = dir.join(format!(
            "events.out.tfevents.{secs}.tenon.{}",
            std::process::id()
        ));
        let events = File::create(&ev_path)
            .map_err(|e| AgentError::io(format!("creating {}", ev_path.display()), e))?;
        let mut sink = Self {
            csv,
            events: BufWriter::new(events),
            csv_path,
        };
        let first = encode_record(&encode_event(
            wall,
            0,
            EventBody::FileVersion("brain.Event:2"),
        ));
        sink.events
            .write_all(&first)
            .map_err(|e| AgentError::io("writing the event file", e))?;
        Ok(sink)
    }

    /// Records one scalar.
    pub fn scalar(&mut self, step: u64, tag: &str, value: f64) -> Result<(), AgentError> {
        let wall = now_s();
        writeln!(self.csv, "{step},{wall:.3},{tag},{value}")
            .map_err(|e| AgentError::io(format!("writing {}", self.csv_path.display()), e))?;
        let value = value as f32;
        let rec = encode_record(&encode_event(wall, step, EventBody::Scalar { tag, value }));
        self.events
            .write_all(&rec)
            .map_err(|e| AgentError::io("writing the event file", e))
    }

    /// Pushes buffered lines to the files.
    pub fn flush(&mut self) -> Result<(), AgentError> {
        self.csv
            .flush()
            .and_then(|()| self.events.flush())
            .map_err(|e| AgentError::io("flushing metrics", e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_matches_the_standard_check_value() {
        assert_eq!(crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(crc32c(b""), 0);
    }

    /// Golden bytes worked out by hand from the protobuf encoding rules.
    #[test]
    fn a_scalar_event_encodes_as_protobuf() {
        let e = encode_event(
            1.0,
            3,
            EventBody::Scalar {
                tag: "a/b",
                value: 1.5,
            },
        );
        let mut want = vec![0x09];
        want.extend_from_slice(&1.0_f64.to_le_bytes());
        want.extend_from_slice(&[0x10, 0x03]); // step = 3
        // summary (field 5) { value (field 1) { tag "a/b", simple_value 1.5 } }
        want.extend_from_slice(&[0x2a, 0x0c, 0x0a, 0x0a, 0x0a, 0x03, b'a', b'/', b'b', 0x15]);
        want.extend_from_slice(&1.5_f32.to_le_bytes());
        assert_eq!(e, want);
    }

    #[test]
    fn records_frame_with_masked_crcs() {
        let r = encode_record(b"abc");
        assert_eq!(&r[..8], &3_u64.to_le_bytes());
        let len_crc = u32::from_le_bytes([r[8], r[9], r[10], r[11]]);
        assert_eq!(
            len_crc,
            crc32c(&3_u64.to_le_bytes())
                .rotate_right(15)
                .wrapping_add(0xa282_ead8)
        );
        assert_eq!(&r[12..15], b"abc");
        assert_eq!(r.len(), 8 + 4 + 3 + 4);
    }

    #[test]
    fn the_sink_writes_csv_rows_and_events() {
        let dir = std::env::temp_dir().join(format!("tenon-metrics-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let mut m = MetricsSink::open(&dir).unwrap_or_else(|e| panic!("{e}"));
        m.scalar(7, "losses/td_loss", 0.25)
            .unwrap_or_else(|e| panic!("{e}"));
        m.flush().unwrap_or_else(|e| panic!("{e}"));
        let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap_or_default();
        assert!(csv.starts_with("step,wall_time_s,key,value\n7,"), "{csv}");
        assert!(csv.trim_end().ends_with(",losses/td_loss,0.25"), "{csv}");
        let ev = std::fs::read_dir(&dir)
            .map(|d| {
                d.flatten()
                    .filter(|e| e.file_name().to_string_lossy().starts_with("events.out"))
                    .count()
            })
            .unwrap_or(0);
        assert_eq!(ev, 1);
    }
}

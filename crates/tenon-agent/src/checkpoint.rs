//! Checkpoint files: the learner's whole state (online and target networks, Nadam) and the
//! trainer's metadata (resolved configuration, counters, RNG states, where the experience log
//! stood), behind a format version and a CRC-32.
//!
//! The replay contents are the experience log's first `log_records` records (the metadata says
//! how many); the log is append-only, so a checkpoint never copies the 1 GB buffer and the
//! buffer is rebuilt from the log, bit for bit, on resume.
//!
//! ```text
//! file    = magic "TENONCK1" | version u32 LE | payload length u64 LE | CRC-32 u32 LE | payload
//! payload = meta length u32 | meta (JSON) | params (online) | params (target) | nadam
//! params  = count u32 | (rank u8 | dims u32 x rank | values f32 x prod(dims))*
//! nadam   = step u64 | mu_product f64 | count u32 | (0u8 | 1u8 | n u32 | m f32 x n | v f32 x n)*
//! ```
//!
//! Writing is atomic: a temporary file in the same folder, `fsync`, `rename` over the old
//! checkpoint, `fsync` of the folder. A crash at any moment leaves either the old or the new
//! checkpoint, never a half-written one.

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;
use tenon_core::input::{MAX_CHECKPOINT_BYTES, read_input};

use crate::error::AgentError;
use crate::learner::LearnerState;
use crate::nadam::NadamState;

const MAGIC: &[u8; 8] = b"TENONCK1";
/// Format version written and read.
pub const FORMAT_VERSION: u32 = 1;
const HEADER_LEN: usize = 8 + 4 + 8 + 4;

use crate::network::HostParams as Params;

fn put_u32(out: &mut Vec<u8>, v: usize) -> Result<(), AgentError> {
    let v = u32::try_from(v)
        .map_err(|_| AgentError::Checkpoint(format!("{v} does not fit the format")))?;
    out.extend_from_slice(&v.to_le_bytes());
    Ok(())
}

fn put_f32s(out: &mut Vec<u8>, values: &[f32]) {
    out.reserve(values.len() * 4);
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

fn put_params(out: &mut Vec<u8>, params: &Params) -> Result<(), AgentError> {
    put_u32(out, params.len())?;
    for (dims, values) in params {
        let rank = u8::try_from(dims.len())
            .map_err(|_| AgentError::Checkpoint("tensor rank over 255".into()))?;
        out.push(rank);
        for d in dims {
            put_u32(out, *d)?;
        }
        put_f32s(out, values);
    }
    Ok(())
}

/// Serialises a checkpoint.
pub fn encode<M: Serialize>(meta: &M, learner: &LearnerState) -> Result<Vec<u8>, AgentError> {
    let meta = serde_json::to_vec(meta)
        .map_err(|e| AgentError::because("checkpoint: encoding the metadata", e))?;
    let mut payload = Vec::new();
    put_u32(&mut payload, meta.len())?;
    payload.extend_from_slice(&meta);
    put_params(&mut payload, &learner.online)?;
    put_params(&mut payload, &learner.target)?;
    let opt = &learner.optimizer;
    payload.extend_from_slice(&opt.step.to_le_bytes());
    payload.extend_from_slice(&opt.mu_product.to_le_bytes());
    put_u32(&mut payload, opt.moments.len())?;
    for slot in &opt.moments {
        match slot {
            None => payload.push(0),
            Some((m, v)) => {
                payload.push(1);
                put_u32(&mut payload, m.len())?;
                put_f32s(&mut payload, m);
                put_f32s(&mut payload, v);
            }
        }
    }
    let mut out = Vec::with_capacity(HEADER_LEN + payload.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    out.extend_from_slice(&payload);
    Ok(out)
}

/// A cursor that never reads past the end or allocates more than the bytes left.
struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], AgentError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|e| *e <= self.bytes.len())
            .ok_or_else(|| {
                AgentError::Checkpoint(format!(
                    "truncated: {n} bytes wanted at byte {} of {}",
                    self.at,
                    self.bytes.len()
                ))
            })?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, AgentError> {
        Ok(self.take(1)?[0])
    }

    fn u32(&mut self) -> Result<usize, AgentError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    }

    fn u64(&mut self) -> Result<u64, AgentError> {
        let b = self.take(8)?;
        let mut a = [0; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    fn f32s(&mut self, n: usize) -> Result<Vec<f32>, AgentError> {
        let bytes = self.take(n.checked_mul(4).ok_or_else(|| {
            AgentError::Checkpoint(format!("a tensor of {n} values is too large"))
        })?)?;
        Ok(bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    fn params(&mut self) -> Result<Params, AgentError> {
        let count = self.u32()?;
        let mut out = Vec::new();
        for _ in 0..count {
            let rank = self.u8()?;
            let mut dims = Vec::with_capacity(usize::from(rank));
            for _ in 0..rank {
                dims.push(self.u32()?);
            }
            let n = dims
                .iter()
                .try_fold(1_usize, |a, d| a.checked_mul(*d))
                .ok_or_else(|| {
                    AgentError::Checkpoint(format!("tensor shape {dims:?} overflows"))
                })?;
            out.push((dims, self.f32s(n)?));
        }
        Ok(out)
    }
}

/// Parses a checkpoint; every way a file can be wrong is an error that says which.
pub fn decode<M: DeserializeOwned>(bytes: &[u8]) -> Result<(M, LearnerState), AgentError> {
    if bytes.len() < HEADER_LEN || &bytes[..8] != MAGIC {
        return Err(AgentError::Checkpoint("not a tenon checkpoint".into()));
    }
    let mut head = Cursor { bytes, at: 8 };
    let version = head.u32()?;
    if version != FORMAT_VERSION as usize {
        return Err(AgentError::Checkpoint(format!(
            "format version {version}; this tenon reads version {FORMAT_VERSION}"
        )));
    }
    let len = head.u64()?;
    let crc = head.u32()?;
    let payload = &bytes[HEADER_LEN..];
    if payload.len() as u64 != len {
        return Err(AgentError::Checkpoint(format!(
            "truncated or padded: the header says {len} payload bytes, the file has {}",
            payload.len()
        )));
    }
    if crc32fast::hash(payload) as usize != crc {
        return Err(AgentError::Checkpoint(
            "checksum mismatch: the file is corrupt".into(),
        ));
    }
    let mut c = Cursor {
        bytes: payload,
        at: 0,
    };
    let meta_len = c.u32()?;
    let meta: M = serde_json::from_slice(c.take(meta_len)?)
        .map_err(|e| AgentError::because("checkpoint: metadata", e))?;
    let online = c.params()?;
    let target = c.params()?;
    let step = c.u64()?;
    let mu_product = f64::from_bits(c.u64()?);
    let count = c.u32()?;
    let mut moments = Vec::new();
    for _ in 0..count {
        moments.push(match c.u8()? {
            0 => None,
            1 => {
                let n = c.u32()?;
                Some((c.f32s(n)?, c.f32s(n)?))
            }
            other => {
                return Err(AgentError::Checkpoint(format!(
                    "optimizer slot tag {other}"
                )));
            }
        });
    }
    if c.at != payload.len() {
        return Err(AgentError::Checkpoint(format!(
            "{} unexpected bytes after the optimizer state",
            payload.len() - c.at
        )));
    }
    Ok((
        meta,
        LearnerState {
            online,
            target,
            optimizer: NadamState {
                step,
                mu_product,
                moments,
            },
        },
    ))
}

/// Writes `bytes` to `path` atomically (temporary file, fsync, rename, fsync of the folder),
/// through [`tenon_core::output`]: a symlink is followed, a special file refused.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), AgentError> {
    tenon_core::output::OutputFile::write_all(path, bytes)
        .map_err(|e| AgentError::io(format!("writing {}", path.display()), e))
}

/// Saves a checkpoint atomically.
pub fn save<M: Serialize>(path: &Path, meta: &M, learner: &LearnerState) -> Result<(), AgentError> {
    write_atomic(path, &encode(meta, learner)?)
}

/// Loads a checkpoint.
pub fn load<M: DeserializeOwned>(path: &Path) -> Result<(M, LearnerState), AgentError> {
    let bytes = read_input(path, "checkpoint", MAX_CHECKPOINT_BYTES)?;
    decode(&bytes).map_err(|e| match e {
        AgentError::Checkpoint(m) => AgentError::Checkpoint(format!("{}: {m}", path.display())),
        other => other,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Meta {
        steps: u64,
        name: String,
    }

    fn state() -> LearnerState {
        LearnerState {
            online: vec![
                (vec![2, 3], vec![1.0, -2.0, 3.5, 0.0, 1e-9, f32::MAX]),
                (vec![3], vec![0.5; 3]),
            ],
            target: vec![(vec![2, 3], vec![0.0; 6]), (vec![3], vec![-0.5; 3])],
            optimizer: NadamState {
                step: 7,
                mu_product: 0.123_456_789,
                moments: vec![Some((vec![0.1; 6], vec![0.2; 6])), None],
            },
        }
    }

    fn meta() -> Meta {
        Meta {
            steps: 42,
            name: "run".into(),
        }
    }

    #[test]
    fn a_checkpoint_round_trips_bit_exactly() {
        let bytes = encode(&meta(), &state()).unwrap_or_default();
        let (m, s): (Meta, LearnerState) = decode(&bytes).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m, meta());
        assert_eq!(s, state());
        assert_eq!(
            s.optimizer.mu_product.to_bits(),
            0.123_456_789_f64.to_bits()
        );
    }

    #[test]
    fn every_truncation_and_every_flipped_byte_is_a_clear_error() {
        let bytes = encode(&meta(), &state()).unwrap_or_default();
        for cut in 0..bytes.len() {
            let r = decode::<Meta>(&bytes[..cut]);
            assert!(r.is_err(), "cut at {cut} was accepted");
        }
        for at in 0..bytes.len() {
            let mut bad = bytes.clone();
            bad[at] ^= 0x40;
            let r = decode::<Meta>(&bad);
            assert!(r.is_err(), "flip at {at} was accepted");
        }
        let mut long = bytes.clone();
        long.push(0);
        assert!(decode::<Meta>(&long).is_err());
    }

    #[test]
    fn the_errors_say_what_is_wrong() {
        let bytes = encode(&meta(), &state()).unwrap_or_default();
        let msg = |b: &[u8]| decode::<Meta>(b).map(|_| ()).unwrap_err().to_string();
        assert!(msg(&bytes[..bytes.len() - 3]).contains("truncated"));
        let mut bad = bytes.clone();
        let last = bad.len() - 1;
        bad[last] ^= 1;
        assert!(msg(&bad).contains("checksum"));
        let mut v2 = bytes.clone();
        v2[8] = 2;
        assert!(msg(&v2).contains("version 2"));
        assert!(msg(b"hello").contains("not a tenon checkpoint"));
    }

    #[test]
    fn atomic_write_replaces_the_file_and_leaves_no_temporary() {
        let dir = std::env::temp_dir().join(format!("tenon-ckpt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let path = dir.join("checkpoint.bin");
        save(&path, &meta(), &state()).unwrap_or_else(|e| panic!("{e}"));
        let mut s2 = state();
        s2.optimizer.step = 8;
        save(&path, &meta(), &s2).unwrap_or_else(|e| panic!("{e}"));
        let (_, back): (Meta, _) = load(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.optimizer.step, 8);
        let names: Vec<_> = std::fs::read_dir(&dir)
            .map(|d| d.flatten().map(|e| e.file_name()).collect())
            .unwrap_or_default();
        assert_eq!(names.len(), 1, "{names:?}");
    }
}

//! The experience log: every reset and step, appended to a file as it happens.
//!
//! Robot time is the scarce thing, so experience is written before anything else uses it: the
//! trainer appends a record, then feeds the replay buffer. A crash (even SIGKILL) loses at most
//! the record being written: each record is one `write` call, so the kernel has every earlier
//! one; a torn last record fails its length or CRC and is cut off when the log is reopened.
//! (Power loss needs `fsync`: [`ExperienceLog::sync`] runs at every checkpoint.)
//!
//! ```text
//! file   = magic "TENONXP1" | version u32 LE (5) | run id u64 LE | record*
//!          (version 4, still read and appended to: no success flag;
//!           version 3, still read and appended to: no taught steps either;
//!           version 2, still read and appended to: obs of 11 floats, no Mz;
//!           version 1, still read: no run id either)
//! record = payload length u32 LE | CRC-32 of payload u32 LE | payload
//! payload (reset) = 0u8 | obs
//! payload (step)  = 1u8 | action u8 | flags u8 (1 terminated, 2 truncated, 4 demo, 8 taught,
//!                   16 success: only with 1)
//!                   | reward f32 LE | [taught action u8, when flag 8] | obs
//! obs    = 12 x f32 LE (pose, wrench with Mz; SI) | 10 000 pixels u8
//!          (11 x f32 in a record of an older tenon: no Mz, read as 0; the length says which)
//! ```
//!
//! Appending to a version-2, -3 or -4 log writes version 5 into its header first (the header's
//! length is the same), so that an older tenon refuses the file instead of calling its new
//! records corrupt. A run that old never takes `Mz` (its network configuration has no `mz_scale`), so
//! the 0 it reads back is never used.
//!
//! The run id ties the log to its run's checkpoints (a checkpoint of another run is refused),
//! and a checkpoint also holds the digest of the records it covers ([`LogContents::digest`]),
//! so a checkpoint and a log that were not written together never resume. Reading never
//! changes the file: a torn tail is cut only by [`ExperienceLog::open_for_append`], once the
//! caller has checked everything.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use tenon_core::Action;
use tenon_core::input::read_input;

use crate::error::AgentError;
use crate::network::{IMAGE_PIXELS, VECTOR_LEN};
use crate::replay::{Experience, StoredObs};

const MAGIC: &[u8; 8] = b"TENONXP1";
/// Bound on the size of a log read whole: 16 GiB, about 1.6 million steps of 100x100 images.
const MAX_LOG_BYTES: u64 = 16 << 30;
const VERSION: u32 = 5;
const HEADER_LEN_V1: usize = 12;
const HEADER_LEN_V2: usize = 20;
const OBS_LEN: usize = VECTOR_LEN * 4 + IMAGE_PIXELS;
/// An observation of a record before `Mz` was stored.
const OBS_LEN_NO_MZ: usize = OBS_LEN - 4;
const RESET_LEN: usize = 1 + OBS_LEN;
const STEP_LEN: usize = 1 + 1 + 1 + 4 + OBS_LEN;
/// A step record with the teacher's label.
const TAUGHT_STEP_LEN: usize = STEP_LEN + 1;
/// The flag of a step with the teacher's label.
const TAUGHT: u8 = 8;
/// The flag of the step that ended its episode in success (version 5; only with flag 1).
const SUCCESS: u8 = 16;

/// Encodes one record's payload.
pub fn encode(record: &Experience) -> Vec<u8> {
    let mut out = Vec::with_capacity(STEP_LEN);
    let obs = match record {
        Experience::Reset(obs) => {
            out.push(0);
            obs
        }
        Experience::Step {
            action,
            reward,
            terminated,
            truncated,
            success,
            demo,
            taught,
            next,
        } => {
            out.push(1);
            out.push(u8::from(*action));
            out.push(
                u8::from(*terminated)
                    | (u8::from(*truncated) << 1)
                    | (u8::from(*demo) << 2)
                    | (u8::from(taught.is_some()) * TAUGHT)
                    | (u8::from(*success) * SUCCESS),
            );
            out.extend_from_slice(&reward.to_le_bytes());
            if let Some(t) = taught {
                out.push(u8::from(*t));
            }
            next
        }
    };
    for v in &obs.vector {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&obs.image);
    out
}

fn f32_at(bytes: &[u8], at: usize) -> Option<f32> {
    let b: [u8; 4] = bytes.get(at..at + 4)?.try_into().ok()?;
    Some(f32::from_le_bytes(b))
}

fn decode_obs(bytes: &[u8]) -> Option<StoredObs> {
    let floats = match bytes.len() {
        OBS_LEN => VECTOR_LEN,
        OBS_LEN_NO_MZ => VECTOR_LEN - 1,
        _ => return None,
    };
    let mut vector = [0.0; VECTOR_LEN];
    for (i, v) in vector.iter_mut().take(floats).enumerate() {
        *v = f32_at(bytes, 4 * i)?;
    }
    Some(StoredObs {
        image: bytes.get(floats * 4..)?.to_vec(),
        vector,
    })
}

/// Decodes one record's payload; `None` when it is not a well-formed record.
pub fn decode(payload: &[u8]) -> Option<Experience> {
    let old = OBS_LEN - OBS_LEN_NO_MZ;
    match (payload.first()?, payload.len()) {
        (0, n) if n == RESET_LEN || n == RESET_LEN - old => {
            Some(Experience::Reset(decode_obs(payload.get(1..)?)?))
        }
        (1, n) if n == STEP_LEN || n == STEP_LEN - old || n == TAUGHT_STEP_LEN => {
            let flags = *payload.get(2)?;
            let has_label = flags & TAUGHT != 0;
            // The flags say whether the label is there, and the length must agree; a label
            // is the teacher's, never on a step the teacher took; success ends an episode.
            if flags > 31
                || has_label != (n == TAUGHT_STEP_LEN)
                || (has_label && flags & 4 != 0)
                || (flags & SUCCESS != 0 && flags & 1 == 0)
            {
                return None;
            }
            let taught = if has_label {
                Some(Action::new(usize::from(*payload.get(7)?)).ok()?)
            } else {
                None
            };
            Some(Experience::Step {
                action: Action::new(usize::from(*payload.get(1)?)).ok()?,
                terminated: flags & 1 != 0,
                truncated: flags & 2 != 0,
                success: flags & SUCCESS != 0,
                demo: flags & 4 != 0,
                taught,
                reward: f32_at(payload, 3)?,
                next: decode_obs(payload.get(7 + usize::from(has_label)..)?)?,
            })
        }
        _ => None,
    }
}

/// What reading a log found.
#[derive(Debug)]
pub struct LogContents {
    /// Every whole record, in order.
    pub records: Vec<Experience>,
    /// Bytes after the last whole record (a record torn by a crash); 0 for a clean log.
    pub torn_tail_bytes: u64,
    /// Byte length of the whole records with the header.
    pub good_len: u64,
    /// The run id of the header (`None` in a version-1 log).
    pub run_id: Option<u64>,
    /// The header's format version.
    pub version: u32,
    /// Each whole record's CRC-32, in order (for [`LogContents::digest`]).
    pub record_crcs: Vec<u32>,
}

impl LogContents {
    /// The digest of the first `n` records: a CRC-32 over their CRCs. A checkpoint stores it
    /// for the records it covers.
    pub fn digest(&self, n: u64) -> Option<u32> {
        let n = usize::try_from(n).ok()?;
        Some(digest_of(self.record_crcs.get(..n)?))
    }
}

/// A CRC-32 over a sequence of record CRCs.
pub fn digest_of(crcs: &[u32]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    for c in crcs {
        h.update(&c.to_le_bytes());
    }
    h.finalize()
}

/// An open log, appending.
#[derive(Debug)]
pub struct ExperienceLog {
    path: PathBuf,
    file: File,
    records: u64,
    /// The running digest of every record appended or read.
    digest: crc32fast::Hasher,
}

/// The header of a log (its first bytes, at least the header's): where the records start and
/// the run id (none in version 1). An error for another file, a cut header or an unknown
/// version.
fn parse_header(bytes: &[u8], path: &Path) -> Result<(usize, Option<u64>), AgentError> {
    let name = path.display();
    if bytes.len() < HEADER_LEN_V1 || &bytes[..8] != MAGIC {
        return Err(AgentError::ExperienceLog(format!(
            "{name} is not a tenon experience log"
        )));
    }
    let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    match version {
        1 => Ok((HEADER_LEN_V1, None)),
        2..=5 => match bytes.get(12..HEADER_LEN_V2) {
            Some(b) => Ok((
                HEADER_LEN_V2,
                Some(u64::from_le_bytes(b.try_into().unwrap_or([0; 8]))),
            )),
            None => Err(AgentError::ExperienceLog(format!(
                "{name}: the header is cut short"
            ))),
        },
        _ => Err(AgentError::ExperienceLog(format!(
            "{name} has format version {version}; this tenon reads versions 1 to 5"
        ))),
    }
}

impl ExperienceLog {
    /// Creates a new, empty log of run `run_id`; an error if the file exists.
    pub fn create(path: &Path, run_id: u64) -> Result<Self, AgentError> {
        let mut file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|e| AgentError::io(format!("creating {}", path.display()), e))?;
        let mut header = Vec::with_capacity(HEADER_LEN_V2);
        header.extend_from_slice(MAGIC);
        header.extend_from_slice(&VERSION.to_le_bytes());
        header.extend_from_slice(&run_id.to_le_bytes());
        file.write_all(&header)
            .and_then(|()| file.sync_all())
            .map_err(|e| AgentError::io(format!("writing {}", path.display()), e))?;
        Ok(Self {
            path: path.to_owned(),
            file,
            records: 0,
            digest: crc32fast::Hasher::new(),
        })
    }

    /// The run id in the header of the log at `path` (`None` for a version-1 log), reading
    /// only the header.
    pub fn read_run_id(path: &Path) -> Result<Option<u64>, AgentError> {
        let (f, _) = tenon_core::input::open_input(path, "experience log", MAX_LOG_BYTES)?;
        let mut header = Vec::with_capacity(HEADER_LEN_V2);
        f.take(HEADER_LEN_V2 as u64)
            .read_to_end(&mut header)
            .map_err(|e| AgentError::io(format!("reading {}", path.display()), e))?;
        Ok(parse_header(&header, path)?.1)
    }

    /// Reads every whole record of the log at `path`. A torn tail is reported, not an error;
    /// a bad header, or a bad record followed by more data, is.
    pub fn read(path: &Path) -> Result<LogContents, AgentError> {
        let bytes = read_input(path, "experience log", MAX_LOG_BYTES)?;
        let (mut at, run_id) = parse_header(&bytes, path)?;
        let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
        let name = path.display();
        let mut records = Vec::new();
        let mut record_crcs = Vec::new();
        while at < bytes.len() {
            let whole = bytes.get(at..at + 8).and_then(|h| {
                let len = u32::from_le_bytes([h[0], h[1], h[2], h[3]]) as usize;
                let crc = u32::from_le_bytes([h[4], h[5], h[6], h[7]]);
                let payload = bytes.get(at + 8..at + 8 + len)?;
                (crc32fast::hash(payload) == crc).then_some((len, crc, payload))
            });
            let decoded = whole.and_then(|(len, crc, p)| decode(p).map(|r| (len, crc, r)));
            match decoded {
                Some((len, crc, record)) => {
                    records.push(record);
                    record_crcs.push(crc);
                    at += 8 + len;
                }
                None => {
                    // Only the last record can be torn: a record a crash cut short is followed
                    // by nothing. Anything else is damage, and refusing it loses nothing.
                    let tail = bytes.len() - at;
                    if tail > 8 + TAUGHT_STEP_LEN {
                        return Err(AgentError::ExperienceLog(format!(
                            "{name}: record {} at byte {at} is corrupt, with {tail} bytes after it",
                            records.len()
                        )));
                    }
                    break;
                }
            }
        }
        Ok(LogContents {
            records,
            torn_tail_bytes: (bytes.len() - at) as u64,
            good_len: at as u64,
            run_id,
            version,
            record_crcs,
        })
    }

    /// Opens an existing log to append, cutting a torn tail; returns its records too.
    pub fn open(path: &Path) -> Result<(Self, LogContents), AgentError> {
        let contents = Self::read(path)?;
        let log = Self::open_for_append(path, &contents)?;
        Ok((log, contents))
    }

    /// Opens the log that [`read`](Self::read) gave `contents` of, to append after its last
    /// whole record: only here is a torn tail cut off. Call it once everything else checked.
    pub fn open_for_append(path: &Path, contents: &LogContents) -> Result<Self, AgentError> {
        let mut file = OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(|e| AgentError::io(format!("opening {}", path.display()), e))?;
        if contents.torn_tail_bytes > 0 {
            tracing::warn!(
                bytes = contents.torn_tail_bytes,
                "cutting a torn record off the end of {}",
                path.display()
            );
            file.set_len(contents.good_len)
                .and_then(|()| file.sync_all())
                .map_err(|e| AgentError::io(format!("truncating {}", path.display()), e))?;
        }
        if (2..VERSION).contains(&contents.version) {
            file.seek(SeekFrom::Start(8))
                .and_then(|_| file.write_all(&VERSION.to_le_bytes()))
                .and_then(|()| file.sync_all())
                .map_err(|e| AgentError::io(format!("upgrading {}", path.display()), e))?;
        }
        file.seek(SeekFrom::Start(contents.good_len))
            .map_err(|e| AgentError::io(format!("seeking {}", path.display()), e))?;
        let mut digest = crc32fast::Hasher::new();
        for c in &contents.record_crcs {
            digest.update(&c.to_le_bytes());
        }
        Ok(Self {
            path: path.to_owned(),
            file,
            records: contents.records.len() as u64,
            digest,
        })
    }

    /// Appends one record with a single write.
    pub fn append(&mut self, record: &Experience) -> Result<(), AgentError> {
        let payload = encode(record);
        let mut buf = Vec::with_capacity(payload.len() + 8);
        // Payloads are 10 kB; the length always fits.
        buf.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        let crc = crc32fast::hash(&payload);
        buf.extend_from_slice(&crc.to_le_bytes());
        buf.extend_from_slice(&payload);
        self.file
            .write_all(&buf)
            .map_err(|e| AgentError::io(format!("appending to {}", self.path.display()), e))?;
        self.records += 1;
        self.digest.update(&crc.to_le_bytes());
        Ok(())
    }

    /// The digest of every record in the log ([`LogContents::digest`] of all of them).
    pub fn digest(&self) -> u32 {
        self.digest.clone().finalize()
    }

    /// Flushes the log to the disk.
    pub fn sync(&mut self) -> Result<(), AgentError> {
        self.file
            .sync_data()
            .map_err(|e| AgentError::io(format!("syncing {}", self.path.display()), e))
    }

    /// Records in the log.
    pub fn records(&self) -> u64 {
        self.records
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(tag: u8) -> StoredObs {
        StoredObs {
            image: (0..IMAGE_PIXELS)
                .map(|i| (i as u8).wrapping_add(tag))
                .collect(),
            vector: [f32::from(tag) * 0.5; VECTOR_LEN],
        }
    }

    fn records() -> Vec<Experience> {
        vec![
            Experience::Reset(obs(1)),
            Experience::Step {
                action: Action::wrapping(14),
                reward: -0.25,
                terminated: false,
                truncated: true,
                success: false,
                demo: true,
                taught: None,
                next: obs(2),
            },
            Experience::Step {
                action: Action::wrapping(3),
                reward: 1.5,
                terminated: true,
                truncated: false,
                success: true,
                demo: false,
                taught: Some(Action::wrapping(20)),
                next: obs(3),
            },
        ]
    }

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("tenon-explog-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        dir.join("experience.log")
    }

    #[test]
    fn records_round_trip() {
        for r in records() {
            assert_eq!(decode(&encode(&r)), Some(r));
        }
    }

    #[test]
    fn success_decodes_only_on_a_step_that_ends_its_episode() {
        let done = encode(&records()[2]);
        assert_eq!(done[2] & SUCCESS, SUCCESS);
        let mut not_ended = done.clone();
        not_ended[2] &= !1;
        assert_eq!(decode(&not_ended), None);
        let mut unknown = done.clone();
        unknown[2] |= 32;
        assert_eq!(decode(&unknown), None);
        // A step of an older log, without the flag, is no success.
        let mut older = done;
        older[2] &= !SUCCESS;
        assert!(matches!(
            decode(&older),
            Some(Experience::Step {
                success: false,
                terminated: true,
                ..
            })
        ));
    }

    #[test]
    fn a_step_with_an_action_outside_the_33_does_not_decode() {
        let mut bytes = encode(&records()[1]);
        assert!(decode(&bytes).is_some());
        bytes[1] = 33;
        assert_eq!(decode(&bytes), None);
    }

    #[test]
    fn a_label_decodes_only_where_its_flag_and_the_length_agree() {
        let taught = encode(&records()[2]);
        assert_eq!(taught.len(), TAUGHT_STEP_LEN);
        assert_eq!(taught[7], 20);
        // The flag without the byte, the byte without the flag, a label on a demonstration,
        // a label that is no action: none decodes.
        let mut no_flag = taught.clone();
        no_flag[2] &= !TAUGHT;
        let mut no_byte = taught.clone();
        no_byte.remove(7);
        let mut on_demo = taught.clone();
        on_demo[2] |= 4;
        let mut bad = taught.clone();
        bad[7] = 33;
        for b in [no_flag, no_byte, on_demo, bad] {
            assert_eq!(decode(&b), None);
        }
        // An unlabelled step is the size it always was.
        assert_eq!(encode(&records()[1]).len(), STEP_LEN);
    }

    #[test]
    fn a_log_reads_back_what_was_appended_and_appends_after_reopening() {
        let path = temp("roundtrip");
        let mut log = ExperienceLog::create(&path, 7).unwrap_or_else(|e| panic!("{e}"));
        for r in &records()[..2] {
            log.append(r).unwrap_or_else(|e| panic!("{e}"));
        }
        drop(log);
        let (mut log, got) = ExperienceLog::open(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(got.records, records()[..2]);
        log.append(&records()[2]).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(log.records(), 3);
        let all = ExperienceLog::read(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(all.records, records());
        assert_eq!(all.torn_tail_bytes, 0);
        assert!(
            ExperienceLog::create(&path, 7).is_err(),
            "never overwrites a log"
        );
    }

    #[test]
    fn a_torn_last_record_is_cut_and_the_rest_kept() {
        let path = temp("torn");
        let mut log = ExperienceLog::create(&path, 7).unwrap_or_else(|e| panic!("{e}"));
        for r in &records() {
            log.append(r).unwrap_or_else(|e| panic!("{e}"));
        }
        drop(log);
        let full = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        // Cut the last record at every kind of place: in its header, in its payload.
        for cut in [1_u64, 7, 9, 500, 10_000] {
            let f = OpenOptions::new()
                .write(true)
                .open(&path)
                .unwrap_or_else(|e| panic!("{e}"));
            f.set_len(full - cut).unwrap_or_else(|e| panic!("{e}"));
            let got = ExperienceLog::read(&path).unwrap_or_else(|e| panic!("cut {cut}: {e}"));
            assert_eq!(got.records, records()[..2], "cut {cut}");
            assert!(got.torn_tail_bytes > 0);
        }
        let (_, got) = ExperienceLog::open(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(got.records.len(), 2);
        let after = ExperienceLog::read(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(after.torn_tail_bytes, 0, "open cut the tail");
    }

    #[test]
    fn damage_in_the_middle_and_foreign_files_are_errors() {
        let path = temp("damage");
        let mut log = ExperienceLog::create(&path, 7).unwrap_or_else(|e| panic!("{e}"));
        for r in &records() {
            log.append(r).unwrap_or_else(|e| panic!("{e}"));
        }
        drop(log);
        let mut bytes = std::fs::read(&path).unwrap_or_default();
        bytes[12 + 8 + 100] ^= 0xff;
        std::fs::write(&path, &bytes).unwrap_or_else(|e| panic!("{e}"));
        let err = ExperienceLog::read(&path)
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(err.contains("corrupt"), "{err}");
        std::fs::write(&path, b"not a log at all").unwrap_or_else(|e| panic!("{e}"));
        assert!(ExperienceLog::read(&path).is_err());
        let mut bytes = Vec::from(&MAGIC[..]);
        bytes.extend_from_slice(&9_u32.to_le_bytes());
        std::fs::write(&path, &bytes).unwrap_or_else(|e| panic!("{e}"));
        let err = ExperienceLog::read(&path)
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(err.contains("version 9"), "{err}");
    }

    /// A record as a tenon before `Mz` wrote it: the observation's 11 floats.
    fn encode_without_mz(record: &Experience) -> Vec<u8> {
        let mut bytes = encode(record);
        let obs_at = bytes.len() - OBS_LEN;
        bytes.drain(obs_at + 4 * (VECTOR_LEN - 1)..obs_at + 4 * VECTOR_LEN);
        bytes
    }

    #[test]
    fn a_version_2_log_reads_with_mz_zero_and_is_upgraded_when_appended_to() {
        let path = temp("v2");
        let mut bytes = Vec::from(&MAGIC[..]);
        bytes.extend_from_slice(&2_u32.to_le_bytes());
        bytes.extend_from_slice(&7_u64.to_le_bytes());
        let no_mz = |mut r: Experience| {
            match &mut r {
                Experience::Reset(o) | Experience::Step { next: o, .. } => {
                    o.vector[VECTOR_LEN - 1] = 0.0;
                }
            }
            r
        };
        for r in &records()[..2] {
            let payload = encode_without_mz(r);
            assert_eq!(decode(&payload), Some(no_mz(r.clone())));
            bytes.extend_from_slice(&(payload.len() as u32).to_le_bytes());
            bytes.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
            bytes.extend_from_slice(&payload);
        }
        std::fs::write(&path, &bytes).unwrap_or_else(|e| panic!("{e}"));
        let (mut log, got) = ExperienceLog::open(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(got.version, 2);
        assert_eq!(got.run_id, Some(7));
        let want: Vec<Experience> = records()[..2].iter().cloned().map(no_mz).collect();
        assert_eq!(got.records, want);
        log.append(&records()[2]).unwrap_or_else(|e| panic!("{e}"));
        drop(log);
        let all = ExperienceLog::read(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(all.version, VERSION);
        assert_eq!(all.records[..2], want[..]);
        assert_eq!(all.records[2], records()[2]);
        // The old records' digests are untouched: a checkpoint of the old run still matches.
        assert_eq!(all.digest(2), got.digest(2));
    }
}

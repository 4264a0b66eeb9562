//! Seek points into the experience log, and the log read as a stream: what lets a resume read
//! the replay's window and the records since the checkpoint, not the whole log.
//!
//! ```text
//! index = magic "TENONXI1" | version u32 LE (1) | run id u64 LE (0: a version-1 log) | point*
//! point = record u64 LE | steps u64 LE | segment u32 LE | byte offset u64 LE | digest u32 LE
//!         | CRC-32 of the 32 bytes before it u32 LE | 0u32 (reserved)
//! ```
//!
//! A point names a reset record of the log: its number, the step records before it, the
//! segment and byte it starts at, and the digest of the records before it
//! ([`super::LogContents::digest`]). The writer puts one at the first reset of each segment
//! and then at the first reset [`SEEK_INTERVAL`] or more records after the last point. The
//! rule depends on the records and the segments alone, so a survey that rebuilds points from
//! the log rebuilds the very ones the writer wrote.
//!
//! A stream over the log reads its segments in turn ([`super::segment_path`]): each is a
//! whole log file of its own, header and records, of the same run; only the last may end in a
//! torn record.
//!
//! The side file (`experience.log.idx`) is derived; the log is the truth. A missing, foreign,
//! torn or damaged index costs time, never data: its points up to the first bad one are kept
//! and the rest are rebuilt from the log. A point the log does not bear out (no whole reset at
//! its byte, or a digest that does not chain into the records after it) sends the resume to a
//! survey of the whole log, from its first record.
//!
//! Written by hand: the format is a fixed 32-byte record with its own CRC, which no crate
//! does better, and resume must read back the exact points written.

use std::fs::{File, OpenOptions};
use std::io::{BufReader, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use super::{TAUGHT_STEP_LEN, decode};
use crate::error::AgentError;
use crate::replay::{Experience, ReplayBuffer, ReplayConfig};

/// Records between seek points, at least: a resume reads at most this many records (and the
/// rest of an episode) more than it needs.
pub const SEEK_INTERVAL: u64 = 1024;
const MAGIC: &[u8; 8] = b"TENONXI1";
const VERSION: u32 = 1;
const HEADER_LEN: usize = 20;
const POINT_LEN: usize = 40;
/// An index larger than this is not one tenon wrote (27 million points: 27 billion records).
const MAX_INDEX_BYTES: u64 = 1 << 30;
/// The read buffer of a stream over the log.
const STREAM_BUFFER: usize = 1 << 20;

/// A place to start reading the log: a reset record and what precedes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SeekPoint {
    /// The record's number (0 is the first).
    pub record: u64,
    /// Step records before it.
    pub steps: u64,
    /// The segment it is in (0: the log's first file).
    pub segment: u32,
    /// The byte of its segment it starts at.
    pub offset: u64,
    /// The digest of the records before it.
    pub digest: u32,
}

impl SeekPoint {
    fn to_bytes(self) -> [u8; POINT_LEN] {
        let mut b = [0; POINT_LEN];
        b[..8].copy_from_slice(&self.record.to_le_bytes());
        b[8..16].copy_from_slice(&self.steps.to_le_bytes());
        b[16..20].copy_from_slice(&self.segment.to_le_bytes());
        b[20..28].copy_from_slice(&self.offset.to_le_bytes());
        b[28..32].copy_from_slice(&self.digest.to_le_bytes());
        let crc = crc32fast::hash(&b[..32]);
        b[32..36].copy_from_slice(&crc.to_le_bytes());
        b
    }

    fn from_bytes(b: &[u8]) -> Option<Self> {
        let u64_at = |i: usize| Some(u64::from_le_bytes(b.get(i..i + 8)?.try_into().ok()?));
        let u32_at = |i: usize| Some(u32::from_le_bytes(b.get(i..i + 4)?.try_into().ok()?));
        if b.len() != POINT_LEN || crc32fast::hash(b.get(..32)?) != u32_at(32)? || u32_at(36)? != 0
        {
            return None;
        }
        Some(Self {
            record: u64_at(0)?,
            steps: u64_at(8)?,
            segment: u32_at(16)?,
            offset: u64_at(20)?,
            digest: u32_at(28)?,
        })
    }

    /// Where it is in the log: segment, then byte.
    fn place(&self) -> (u32, u64) {
        (self.segment, self.offset)
    }
}

/// Whether the writer puts a point at a reset numbered `record` in `segment`, `last` being the
/// last point.
pub(super) fn due(last: Option<&SeekPoint>, record: u64, segment: u32) -> bool {
    last.is_none_or(|p| p.segment != segment || record >= p.record.saturating_add(SEEK_INTERVAL))
}

/// The index of the log at `log`: the same name with `.idx` added.
pub fn index_path(log: &Path) -> PathBuf {
    let mut name = log.as_os_str().to_owned();
    name.push(".idx");
    PathBuf::from(name)
}

fn index_header(run_id: Option<u64>) -> [u8; HEADER_LEN] {
    let mut h = [0; HEADER_LEN];
    h[..8].copy_from_slice(MAGIC);
    h[8..12].copy_from_slice(&VERSION.to_le_bytes());
    h[12..].copy_from_slice(&run_id.unwrap_or(0).to_le_bytes());
    h
}

/// The good points of the index of the log at `log` (of run `run_id`, its records starting at
/// byte `first`), and whether the file is exactly those: none of a missing or foreign index,
/// those before the first damaged one or one the writer would not have put there.
fn read_points(log: &Path, run_id: Option<u64>, first: u64) -> (Vec<SeekPoint>, bool) {
    let Ok(bytes) = tenon_core::input::read_input(&index_path(log), "index", MAX_INDEX_BYTES)
    else {
        return (Vec::new(), false);
    };
    if bytes.get(..HEADER_LEN) != Some(&index_header(run_id)[..]) {
        return (Vec::new(), false);
    }
    let mut points: Vec<SeekPoint> = Vec::new();
    for chunk in bytes[HEADER_LEN..].chunks(POINT_LEN) {
        let Some(p) = SeekPoint::from_bytes(chunk) else {
            return (points, false);
        };
        let follows = match points.last() {
            None => p.place() == (0, first) && p.record == 0 && p.steps == 0 && p.digest == 0,
            Some(q) => {
                due(Some(q), p.record, p.segment)
                    && p.record > q.record
                    && p.steps >= q.steps
                    && p.place() > q.place()
            }
        };
        if !follows || p.steps > p.record {
            return (points, false);
        }
        points.push(p);
    }
    (points, true)
}

/// The open index of a log being appended to.
#[derive(Debug)]
pub(super) struct IndexWriter {
    path: PathBuf,
    file: File,
    last: Option<SeekPoint>,
}

impl IndexWriter {
    /// Writes the index of the log at `log` afresh, holding `points` (through a temporary
    /// file renamed over the old one, so a crash leaves one or the other), open to append.
    pub(super) fn create(
        log: &Path,
        run_id: Option<u64>,
        points: &[SeekPoint],
    ) -> Result<Self, AgentError> {
        let path = index_path(log);
        let mut tmp_name = path.as_os_str().to_owned();
        tmp_name.push(".tmp");
        let tmp = PathBuf::from(tmp_name);
        let mut bytes = Vec::with_capacity(HEADER_LEN + POINT_LEN * points.len());
        bytes.extend_from_slice(&index_header(run_id));
        for p in points {
            bytes.extend_from_slice(&p.to_bytes());
        }
        let io = |what: &str, p: &Path| {
            let context = format!("{what} {}", p.display());
            move |e| AgentError::io(context, e)
        };
        File::create(&tmp)
            .and_then(|mut f| f.write_all(&bytes).and_then(|()| f.sync_all()))
            .map_err(io("writing", &tmp))?;
        std::fs::rename(&tmp, &path).map_err(io("renaming to", &path))?;
        Self::open(log, points.last().copied())
    }

    /// Opens the index of the log at `log`, which holds exactly the points up to `last`, to
    /// append.
    pub(super) fn open(log: &Path, last: Option<SeekPoint>) -> Result<Self, AgentError> {
        let path = index_path(log);
        let file = OpenOptions::new()
            .append(true)
            .open(&path)
            .map_err(|e| AgentError::io(format!("opening {}", path.display()), e))?;
        Ok(Self { path, file, last })
    }

    /// The last point.
    pub(super) fn last(&self) -> Option<&SeekPoint> {
        self.last.as_ref()
    }

    /// Appends `p`, with a single write.
    pub(super) fn add(&mut self, p: SeekPoint) -> Result<(), AgentError> {
        self.file
            .write_all(&p.to_bytes())
            .map_err(|e| AgentError::io(format!("appending to {}", self.path.display()), e))?;
        self.last = Some(p);
        Ok(())
    }

    /// Flushes the index to the disk.
    pub(super) fn sync(&mut self) -> Result<(), AgentError> {
        self.file
            .sync_data()
            .map_err(|e| AgentError::io(format!("syncing {}", self.path.display()), e))
    }
}

/// The log read forward from a record, one record at a time, segment after segment, through a
/// bounded buffer.
struct Stream {
    /// The log's first segment (its name).
    base: PathBuf,
    /// The run id every segment's header holds (0 for none).
    run_id: u64,
    segment: u32,
    name: String,
    reader: BufReader<File>,
    /// The byte of the segment the next record starts at.
    at: u64,
    len: u64,
    /// Where the stream stops (a survey's end), if not at the last segment's end.
    end: Option<(u32, u64)>,
    payload: Vec<u8>,
    /// Bytes after the last whole record, once the stream has ended at a torn one.
    torn: u64,
    /// Where the record `next` gave last started: segment, then byte.
    started: (u32, u64),
}

impl Stream {
    /// The log whose first segment is `base` (of run `run_id`), from byte `at` of `segment`.
    fn open(base: &Path, run_id: Option<u64>, segment: u32, at: u64) -> Result<Self, AgentError> {
        let path = super::segment_path(base, segment);
        let (file, len) = tenon_core::input::open_input(&path, "experience log", u64::MAX)?;
        let mut reader = BufReader::with_capacity(STREAM_BUFFER, file);
        reader
            .seek(SeekFrom::Start(at))
            .map_err(|e| AgentError::io(format!("seeking {}", path.display()), e))?;
        Ok(Self {
            base: base.to_owned(),
            run_id: run_id.unwrap_or(0),
            segment,
            name: path.display().to_string(),
            reader,
            at,
            len,
            end: None,
            payload: Vec::with_capacity(TAUGHT_STEP_LEN),
            torn: 0,
            started: (segment, at),
        })
    }

    /// Stops the stream at byte `at` of `segment`.
    fn stop_at(&mut self, segment: u32, at: u64) {
        self.end = Some((segment, at));
        if segment == self.segment {
            self.len = self.len.min(at);
        }
    }

    /// Where the next record starts: segment, then byte.
    fn place(&self) -> (u32, u64) {
        (self.segment, self.at)
    }

    /// Whether the log has a segment after this one that the stream may read.
    fn has_next_segment(&self) -> bool {
        self.end.is_none_or(|(s, _)| s > self.segment)
            && std::fs::symlink_metadata(super::segment_path(&self.base, self.segment + 1)).is_ok()
    }

    /// Goes on to the next segment, checking its header; false when there is none.
    fn advance(&mut self) -> Result<bool, AgentError> {
        if !self.has_next_segment() {
            return Ok(false);
        }
        let path = super::segment_path(&self.base, self.segment + 1);
        let (file, len) = tenon_core::input::open_input(&path, "experience log", u64::MAX)?;
        let mut reader = BufReader::with_capacity(STREAM_BUFFER, file);
        let mut header = Vec::with_capacity(super::HEADER_LEN_V2);
        reader
            .by_ref()
            .take(super::HEADER_LEN_V2 as u64)
            .read_to_end(&mut header)
            .map_err(|e| AgentError::io(format!("reading {}", path.display()), e))?;
        let (first, id) = super::parse_header(&header, &path)?;
        if id.unwrap_or(0) != self.run_id {
            return Err(AgentError::ExperienceLog(format!(
                "{} belongs to another run (id {:016x}, the log's first segment is {:016x})",
                path.display(),
                id.unwrap_or(0),
                self.run_id
            )));
        }
        reader
            .seek(SeekFrom::Start(first as u64))
            .map_err(|e| AgentError::io(format!("seeking {}", path.display()), e))?;
        self.reader = reader;
        self.segment += 1;
        self.name = path.display().to_string();
        self.at = first as u64;
        self.len = len;
        if let Some((s, e)) = self.end
            && s == self.segment
        {
            self.len = self.len.min(e);
        }
        Ok(true)
    }

    fn io(&self, e: std::io::Error) -> AgentError {
        AgentError::io(format!("reading {}", self.name), e)
    }

    /// The next whole record, numbered `index`: its CRC, and its payload with the CRC checked
    /// and a record's length and kind (not decoded: [`Stream::next_decoded`] does that).
    /// `None` at the end of the log or at a torn last record; an error for damage, as
    /// [`super::ExperienceLog::read`] rules.
    fn next(&mut self, index: u64) -> Result<Option<(u32, &[u8])>, AgentError> {
        while self.at >= self.len {
            if self.torn > 0 || !self.advance()? {
                return Ok(None);
            }
        }
        self.started = self.place();
        if self.len - self.at >= 8 {
            let mut h = [0; 8];
            self.reader.read_exact(&mut h).map_err(|e| self.io(e))?;
            let len = u32::from_le_bytes([h[0], h[1], h[2], h[3]]) as usize;
            let crc = u32::from_le_bytes([h[4], h[5], h[6], h[7]]);
            if len <= TAUGHT_STEP_LEN && self.at + 8 + len as u64 <= self.len {
                self.payload.resize(len, 0);
                self.reader
                    .read_exact(&mut self.payload)
                    .map_err(|e| self.io(e))?;
                if crc32fast::hash(&self.payload) == crc
                    && self.payload.first().is_some_and(|k| *k <= 3)
                {
                    self.at += 8 + len as u64;
                    return Ok(Some((crc, &self.payload)));
                }
            }
        }
        self.bad(index)?;
        Ok(None)
    }

    /// The next whole record decoded; a record whose CRC holds but whose fields do not decode
    /// is damage.
    fn next_decoded(&mut self, index: u64) -> Result<Option<(u32, Experience)>, AgentError> {
        let Some((crc, payload)) = self.next(index)? else {
            return Ok(None);
        };
        match decode(payload) {
            Some(r) => Ok(Some((crc, r))),
            None => Err(self.corrupt(index, self.started.1)),
        }
    }

    fn corrupt(&self, index: u64, at: u64) -> AgentError {
        AgentError::ExperienceLog(format!(
            "{}: record {index} at byte {at} is corrupt, with {} bytes after it",
            self.name,
            self.len - at
        ))
    }

    /// The record at `self.at` is not whole: a torn tail (the stream ends) or damage.
    fn bad(&mut self, index: u64) -> Result<(), AgentError> {
        let tail = self.len - self.at;
        if tail > (8 + TAUGHT_STEP_LEN) as u64 {
            return Err(self.corrupt(index, self.at));
        }
        // The tail is short: read it whole and rule on it as `read` does. Only the last
        // segment's last record can be torn: one the writer went on from is damage.
        let mut bytes = Vec::with_capacity(tail as usize);
        self.reader
            .seek(SeekFrom::Start(self.at))
            .and_then(|_| self.reader.by_ref().take(tail).read_to_end(&mut bytes))
            .map_err(|e| self.io(e))?;
        if super::is_damage(&bytes) || self.has_next_segment() {
            return Err(self.corrupt(index, self.at));
        }
        self.torn = tail;
        self.len = self.at;
        Ok(())
    }
}

/// What a survey of a log found: its length, counts and digests, from its seek points and the
/// records after the one it started at, every one of them read and its CRC checked.
#[derive(Debug, Clone)]
pub struct LogSurvey {
    /// The header's format version.
    pub version: u32,
    /// The run id of the header (`None` in a version-1 log).
    pub run_id: Option<u64>,
    /// Whole records.
    pub records: u64,
    /// Step records among them.
    pub steps: u64,
    /// The last segment (0: the log has one file), where records are appended.
    pub segment: u32,
    /// Byte length of the last segment's whole records with its header.
    pub good_len: u64,
    /// Bytes after the last whole record (a record torn by a crash); 0 for a clean log.
    pub torn_tail_bytes: u64,
    /// The digest of every whole record.
    pub digest: u32,
    /// The digest of the first `at` records the survey was asked for, when there are as many.
    pub digest_at: Option<u32>,
    /// Every seek point, the ones the log would have after its last record.
    pub(super) points: Vec<SeekPoint>,
    /// Whether the index on disk holds exactly `points`.
    pub(super) index_current: bool,
    /// The point the survey read on from: the points after it are rebuilt from the log.
    scanned_from: SeekPoint,
}

/// The replay a log's records rebuild, and what a resume needs besides.
#[derive(Debug)]
pub struct Window {
    /// The replay, as the whole log pushed into it would leave it.
    pub replay: ReplayBuffer,
    /// The records from the last reset on (the episode the log ends in).
    pub tail: Vec<Experience>,
    /// The number of `tail`'s first record.
    pub tail_start: u64,
    /// Step records after the first `covered` (the restore's argument).
    pub steps_after: u64,
    /// Episodes that ended among them.
    pub episodes_after: u64,
    /// Records read, from the seek point the window started at.
    pub records_read: u64,
}

/// Whether the log (first segment `path`, run `run_id`) has a whole reset record at `p`.
fn bears_out(path: &Path, run_id: Option<u64>, p: &SeekPoint) -> bool {
    let Ok(mut s) = Stream::open(path, run_id, p.segment, p.offset) else {
        return false;
    };
    s.stop_at(p.segment, u64::MAX);
    matches!(s.next(p.record), Ok(Some((_, payload))) if payload[0] & 1 == 0)
}

impl LogSurvey {
    /// Surveys the log at `path`, with the digest of its first `at` records: from the last
    /// seek point of its index at or before `at` (from its first record when `use_index` is
    /// false, or the index has none), reading every record after that point. An error for a
    /// file that is not a log or a log damaged after that point; a torn tail is reported.
    pub fn new(path: &Path, at: u64, use_index: bool) -> Result<Self, AgentError> {
        let (head, _) = tenon_core::input::open_input(path, "experience log", u64::MAX)?;
        let mut header = Vec::with_capacity(super::HEADER_LEN_V2);
        head.take(super::HEADER_LEN_V2 as u64)
            .read_to_end(&mut header)
            .map_err(|e| AgentError::io(format!("reading {}", path.display()), e))?;
        let (first, run_id) = super::parse_header(&header, path)?;
        let version = u32::from_le_bytes([header[8], header[9], header[10], header[11]]);
        let first = first as u64;
        let (mut points, whole) = if use_index {
            read_points(path, run_id, first)
        } else {
            (Vec::new(), false)
        };
        let indexed = points.clone();
        // The last point at or before `at` that the log bears out.
        while let Some(p) = points
            .iter()
            .rposition(|p| p.record <= at)
            .map(|i| points[i])
        {
            if bears_out(path, run_id, &p) {
                break;
            }
            points.retain(|q| q.record < p.record);
        }
        points.retain(|q| q.record <= at);
        let start = points.last().copied().unwrap_or(SeekPoint {
            record: 0,
            steps: 0,
            segment: 0,
            offset: first,
            digest: 0,
        });
        let mut stream = Stream::open(path, run_id, start.segment, start.offset)?;
        let (mut record, mut steps) = (start.record, start.steps);
        let mut digest = crc32fast::Hasher::new_with_initial(start.digest);
        let mut digest_at = (at == record).then_some(start.digest);
        loop {
            let Some((crc, payload)) = stream.next(record)? else {
                break;
            };
            let reset = payload[0] & 1 == 0;
            if reset && due(points.last(), record, stream.segment) {
                let (segment, offset) = stream.started;
                points.push(SeekPoint {
                    record,
                    steps,
                    segment,
                    offset,
                    digest: digest.clone().finalize(),
                });
            }
            digest.update(&crc.to_le_bytes());
            record += 1;
            steps += u64::from(!reset);
            if record == at {
                digest_at = Some(digest.clone().finalize());
            }
        }
        Ok(Self {
            version,
            run_id,
            records: record,
            steps,
            segment: stream.segment,
            good_len: stream.at,
            torn_tail_bytes: stream.torn,
            digest: digest.finalize(),
            digest_at,
            index_current: whole && points == indexed,
            points,
            scanned_from: start,
        })
    }

    /// [`LogSurvey::new`] from the index, checked against `expected`, the digest of the
    /// first `at` records a checkpoint holds: when the index's points do not chain to it, the
    /// log is surveyed again from its first record. With no digest to check against, the
    /// whole log is surveyed.
    pub fn checked(path: &Path, at: u64, expected: Option<u32>) -> Result<Self, AgentError> {
        let Some(expected) = expected else {
            return Self::new(path, at, false);
        };
        let survey = Self::new(path, at, true)?;
        if survey.digest_at == Some(expected) || survey.scanned_from.record == 0 {
            return Ok(survey);
        }
        tracing::warn!(
            "the index of {} does not agree with the log: reading the whole log",
            path.display()
        );
        Self::new(path, at, false)
    }

    /// Whether this survey read the whole log (started from its first record).
    pub fn read_whole_log(&self) -> bool {
        self.scanned_from.record == 0
    }

    /// Rebuilds the replay of configuration `cfg` from the log at `path` (the one surveyed):
    /// the records it still holds, the episode the log ends in, and the `covered` first ones
    /// of a checkpoint counted apart from those after. It reads from the last seek point at
    /// or before both the oldest state a full replay still holds and record `covered`, and
    /// decodes every record from there. `None` when the index's points before the survey's
    /// do not chain into it (survey the whole log, then call again); an error for damage or
    /// records that do not make a replay.
    pub fn restore_window(
        &self,
        path: &Path,
        cfg: ReplayConfig,
        covered: u64,
    ) -> Result<Option<Window>, AgentError> {
        let oldest_state = self.records.saturating_sub(cfg.states() as u64);
        let want = oldest_state.min(covered);
        let Some(start) = self.points.iter().rev().find(|p| p.record <= want).copied() else {
            if self.records == 0 {
                return Ok(Some(Window {
                    replay: ReplayBuffer::new(cfg)?,
                    tail: Vec::new(),
                    tail_start: 0,
                    steps_after: 0,
                    episodes_after: 0,
                    records_read: 0,
                }));
            }
            return Ok(None);
        };
        let mut stream = Stream::open(path, self.run_id, start.segment, start.offset)?;
        stream.stop_at(self.segment, self.good_len);
        let mut replay = ReplayBuffer::starting_at(cfg, start.record, start.steps)?;
        let mut digest = crc32fast::Hasher::new_with_initial(start.digest);
        let (mut record, mut steps) = (start.record, start.steps);
        let mut tail = Vec::new();
        let mut tail_start = start.record;
        let (mut steps_after, mut episodes_after) = (0, 0);
        while record < self.records {
            // Before the survey's point the records are read on the index's word alone: what
            // goes wrong there says the index is wrong (a survey of the whole log then finds
            // any damage in them).
            let unverified = record < self.scanned_from.record;
            let next = match stream.next_decoded(record) {
                Err(_) if unverified => return Ok(None),
                next => next?,
            };
            let Some((crc, r)) = next else {
                return Ok(None);
            };
            let (segment, offset) = stream.started;
            if record == self.scanned_from.record {
                let here = SeekPoint {
                    record,
                    steps,
                    segment,
                    offset,
                    digest: digest.clone().finalize(),
                };
                if here != self.scanned_from {
                    return Ok(None);
                }
            }
            let ended = match &r {
                Experience::Reset(_) => {
                    tail.clear();
                    tail_start = record;
                    None
                }
                Experience::Step {
                    terminated,
                    truncated,
                    ..
                } => Some(*terminated || *truncated),
            };
            if record == start.record && ended.is_some() {
                return Ok(None);
            }
            let pushed = replay.push(&r);
            if pushed.is_err() && unverified {
                return Ok(None);
            }
            pushed.map_err(|e| {
                AgentError::ExperienceLog(format!(
                    "{}: record {record} at byte {offset} does not follow the records \
                     before it ({e})",
                    super::segment_path(path, segment).display()
                ))
            })?;
            if let Some(ended) = ended {
                steps += 1;
                if record >= covered {
                    steps_after += 1;
                    episodes_after += u64::from(ended);
                }
            }
            tail.push(r);
            digest.update(&crc.to_le_bytes());
            record += 1;
        }
        Ok(Some(Window {
            replay,
            tail,
            tail_start,
            steps_after,
            episodes_after,
            records_read: record - start.record,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::explog::ExperienceLog;

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("tenon-seek-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        dir.join("experience.log")
    }

    /// Episodes of 1 to 60 steps, the last one left open ([`crate::replay::test_history`]).
    fn history(records: usize) -> Vec<Experience> {
        crate::replay::test_history(records, 5, 60)
    }

    fn write(path: &Path, records: &[Experience]) {
        let mut log = ExperienceLog::create(path, 77).unwrap_or_else(|e| panic!("{e}"));
        for r in records {
            log.append(r).unwrap_or_else(|e| panic!("{e}"));
        }
        log.sync().unwrap_or_else(|e| panic!("{e}"));
    }

    fn survey(path: &Path, at: u64, use_index: bool) -> LogSurvey {
        LogSurvey::new(path, at, use_index).unwrap_or_else(|e| panic!("{e}"))
    }

    const CFG: ReplayConfig = ReplayConfig {
        capacity: 600,
        n_step: 4,
        gamma: 0.95,
        self_imitation: true,
        hindsight_aim_mm: None,
    };

    #[test]
    fn the_writer_and_a_survey_of_the_whole_log_put_the_same_points() {
        let path = temp("points");
        let h = history(5_000);
        write(&path, &h);
        let whole = survey(&path, u64::MAX, false);
        let (on_disk, exact) = read_points(&path, Some(77), 20);
        assert!(exact);
        assert!(on_disk.len() >= 4, "{} points", on_disk.len());
        assert_eq!(whole.points, on_disk);
        let contents = ExperienceLog::read(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(whole.records, 5_000);
        assert_eq!(
            whole.steps,
            h.iter()
                .filter(|r| matches!(r, Experience::Step { .. }))
                .count() as u64
        );
        assert_eq!(Some(whole.digest), contents.digest(5_000));
        assert_eq!(whole.good_len, contents.good_len);
        for p in &on_disk {
            assert!(matches!(h[p.record as usize], Experience::Reset(_)));
            assert_eq!(Some(p.digest), contents.digest(p.record));
        }
    }

    #[test]
    fn a_survey_from_the_index_reads_only_past_its_last_point_and_agrees() {
        let path = temp("agrees");
        write(&path, &history(5_000));
        let contents = ExperienceLog::read(&path).unwrap_or_else(|e| panic!("{e}"));
        for at in [0, 1, 1_500, 4_000, 5_000, 6_000] {
            let whole = survey(&path, at, false);
            let fast = survey(&path, at, true);
            assert!(fast.index_current);
            let last = whole.points.iter().rev().find(|p| p.record <= at);
            assert_eq!(fast.scanned_from.record, last.map_or(0, |p| p.record));
            assert_eq!(
                (fast.records, fast.steps, fast.good_len, fast.digest),
                (whole.records, whole.steps, whole.good_len, whole.digest)
            );
            assert_eq!(fast.points, whole.points);
            assert_eq!(fast.digest_at, contents.digest(at), "at {at}");
            assert_eq!(whole.digest_at, contents.digest(at), "at {at}");
        }
    }

    #[test]
    fn the_window_rebuilds_the_replay_every_record_makes_reading_only_the_tail() {
        let path = temp("window");
        let h = history(5_000);
        write(&path, &h);
        let mut whole = ReplayBuffer::new(CFG).unwrap_or_else(|e| panic!("{e}"));
        for r in &h {
            whole.push(r).unwrap_or_else(|e| panic!("{e}"));
        }
        let last_reset = h
            .iter()
            .rposition(|r| matches!(r, Experience::Reset(_)))
            .unwrap_or(0);
        for covered in [5_000, 4_990, 4_200, 2_500, 0] {
            let s = LogSurvey::checked(
                &path,
                covered,
                ExperienceLog::read(&path)
                    .unwrap_or_else(|e| panic!("{e}"))
                    .digest(covered),
            )
            .unwrap_or_else(|e| panic!("{e}"));
            let w = s
                .restore_window(&path, CFG, covered)
                .unwrap_or_else(|e| panic!("{e}"))
                .unwrap_or_else(|| panic!("the index chains"));
            assert_eq!(w.replay.held_view(), whole.held_view(), "covered {covered}");
            assert_eq!(w.tail_start, last_reset as u64);
            assert_eq!(w.tail, h[last_reset..]);
            let after = &h[covered as usize..];
            let steps_after = after
                .iter()
                .filter(|r| matches!(r, Experience::Step { .. }))
                .count();
            let ended_after = after
                .iter()
                .filter(|r| {
                    matches!(r, Experience::Step { terminated, truncated, .. } if *terminated || *truncated)
                })
                .count();
            assert_eq!(w.steps_after, steps_after as u64);
            assert_eq!(w.episodes_after, ended_after as u64);
            // From the last point at or before both the oldest state held and `covered`.
            let want = (5_000 - CFG.states() as u64).min(covered);
            let start = s.points.iter().rev().find(|p| p.record <= want);
            assert_eq!(w.records_read, 5_000 - start.map_or(0, |p| p.record));
            if covered >= 4_200 {
                assert!(w.records_read < 5_000 - 2_000, "read {}", w.records_read);
            }
        }
    }

    /// Every kind of bad index: the survey is right anyway, and appending rewrites it.
    #[test]
    fn a_missing_torn_damaged_or_foreign_index_is_rebuilt_from_the_log() {
        let path = temp("rebuilt");
        write(&path, &history(5_000));
        let idx = index_path(&path);
        let good = std::fs::read(&idx).unwrap_or_default();
        let truth = survey(&path, 5_000, false);
        let mut foreign = good.clone();
        foreign[12] ^= 1;
        let mut flipped = good.clone();
        flipped[HEADER_LEN + POINT_LEN + 5] ^= 0x40;
        let mut longer = good.clone();
        longer.extend_from_slice(&[1, 2, 3]);
        let cases: Vec<(&str, Option<Vec<u8>>)> = vec![
            ("missing", None),
            ("empty", Some(Vec::new())),
            ("torn", Some(good[..good.len() - 9].to_vec())),
            ("flipped", Some(flipped)),
            ("foreign", Some(foreign)),
            ("a torn point after the last", Some(longer)),
            ("header only", Some(good[..HEADER_LEN].to_vec())),
        ];
        for (what, bytes) in cases {
            match &bytes {
                Some(b) => std::fs::write(&idx, b).unwrap_or_else(|e| panic!("{e}")),
                None => std::fs::remove_file(&idx).unwrap_or_else(|e| panic!("{e}")),
            }
            let s = LogSurvey::checked(&path, 5_000, Some(truth.digest))
                .unwrap_or_else(|e| panic!("{what}: {e}"));
            assert!(!s.index_current, "{what}");
            assert_eq!(
                (s.records, s.steps, s.digest, s.digest_at, &s.points),
                (
                    truth.records,
                    truth.steps,
                    truth.digest,
                    Some(truth.digest),
                    &truth.points
                ),
                "{what}"
            );
            drop(ExperienceLog::open_for_append(&path, &s).unwrap_or_else(|e| panic!("{e}")));
            assert_eq!(std::fs::read(&idx).unwrap_or_default(), good, "{what}");
        }
    }

    /// A point whose CRC holds but which the log does not bear out: at a byte that is not a
    /// reset, or with a digest that does not chain into the records after it.
    #[test]
    fn a_point_the_log_does_not_bear_out_is_found_out() {
        let path = temp("bear-out");
        write(&path, &history(5_000));
        let idx = index_path(&path);
        let good = std::fs::read(&idx).unwrap_or_default();
        let truth = survey(&path, 5_000, false);
        let n = truth.points.len();
        let rewrite = |k: usize, p: SeekPoint| {
            let mut b = good.clone();
            let at = HEADER_LEN + k * POINT_LEN;
            b[at..at + POINT_LEN].copy_from_slice(&p.to_bytes());
            std::fs::write(&idx, b).unwrap_or_else(|e| panic!("{e}"));
        };
        // The last point 8 bytes off: dropped, the survey reads on from the one before.
        let last = truth.points[n - 1];
        rewrite(
            n - 1,
            SeekPoint {
                offset: last.offset + 8,
                ..last
            },
        );
        let s = survey(&path, 5_000, true);
        assert_eq!(s.scanned_from, truth.points[n - 2]);
        assert_eq!((s.digest, &s.points), (truth.digest, &truth.points));
        // The last point's digest wrong: the checked survey reads the whole log.
        rewrite(
            n - 1,
            SeekPoint {
                digest: last.digest ^ 1,
                ..last
            },
        );
        assert_ne!(survey(&path, 5_000, true).digest_at, Some(truth.digest));
        let s =
            LogSurvey::checked(&path, 5_000, Some(truth.digest)).unwrap_or_else(|e| panic!("{e}"));
        assert!(s.read_whole_log());
        assert_eq!(s.digest_at, Some(truth.digest));
        // A point before the survey's with a wrong digest: the window does not chain.
        let p = truth.points[1];
        rewrite(
            1,
            SeekPoint {
                digest: p.digest ^ 1,
                ..p
            },
        );
        let s = survey(&path, 5_000, true);
        assert_eq!(s.digest_at, Some(truth.digest));
        assert!(
            s.restore_window(&path, CFG, p.record)
                .unwrap_or_else(|e| panic!("{e}"))
                .is_none()
        );
        // ... or at a byte that is no record's: not an error of the log. (A point past the
        // next one's byte ends the index there, and the survey rebuilds the rest.)
        for offset in [p.offset + 8, p.offset + 3, truth.good_len - 40] {
            rewrite(1, SeekPoint { offset, ..p });
            let s = survey(&path, 5_000, true);
            let w = s
                .restore_window(&path, CFG, p.record)
                .unwrap_or_else(|e| panic!("offset {offset}: {e}"));
            assert!(w.is_none() || s.read_whole_log(), "offset {offset}");
        }
    }

    #[test]
    fn a_torn_tail_is_reported_and_damage_in_the_records_read_is_refused() {
        let path = temp("torn");
        write(&path, &history(3_000));
        let mut bytes = std::fs::read(&path).unwrap_or_default();
        let whole_len = bytes.len();
        bytes.extend_from_slice(&[9, 0, 0, 0, 1, 2]);
        std::fs::write(&path, &bytes).unwrap_or_else(|e| panic!("{e}"));
        let s = survey(&path, 3_000, true);
        assert_eq!((s.records, s.torn_tail_bytes), (3_000, 6));
        assert_eq!(s.good_len, whole_len as u64);
        // A flipped byte in a record after the last point is an error, from the index too.
        let mut damaged = bytes[..whole_len].to_vec();
        let near_end = whole_len - 3_000;
        damaged[near_end] ^= 0x10;
        std::fs::write(&path, &damaged).unwrap_or_else(|e| panic!("{e}"));
        for use_index in [true, false] {
            let e = LogSurvey::new(&path, 3_000, use_index)
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default();
            assert!(e.contains("is corrupt"), "{e}");
        }
    }

    fn write_segmented(path: &Path, records: &[Experience], segment_bytes: u64) {
        let mut log = ExperienceLog::create(path, 77).unwrap_or_else(|e| panic!("{e}"));
        log.set_segment_bytes(segment_bytes);
        for r in records {
            log.append(r).unwrap_or_else(|e| panic!("{e}"));
        }
        log.sync().unwrap_or_else(|e| panic!("{e}"));
    }

    /// Every segment file's bytes, and the index's.
    fn files(path: &Path) -> Vec<Vec<u8>> {
        let mut out = vec![std::fs::read(index_path(path)).unwrap_or_default()];
        let mut k = 0;
        while let Ok(b) = std::fs::read(crate::explog::segment_path(path, k)) {
            out.push(b);
            k += 1;
        }
        out
    }

    #[test]
    fn segments_read_survey_and_restore_as_one_log_and_a_reopened_log_writes_the_same_bytes() {
        let path = temp("segments");
        let h = history(5_000);
        write_segmented(&path, &h, 40_000);
        let segments = files(&path).len() - 1;
        assert!(segments >= 4, "{segments} segments");
        for k in 0..segments as u32 {
            // Each segment is a log of its own, starting with a reset.
            let alone = ExperienceLog::read(&crate::explog::segment_path(&path, k))
                .unwrap_or_else(|e| panic!("{e}"));
            assert!(matches!(alone.records.first(), Some(Experience::Reset(_))));
            assert_eq!(alone.run_id, Some(77));
        }
        let contents = ExperienceLog::read(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(contents.records, h);
        assert_eq!(contents.segments as usize, segments);
        let whole = survey(&path, 5_000, false);
        let fast = survey(&path, 5_000, true);
        assert!(fast.index_current);
        assert!(!fast.read_whole_log());
        assert_eq!(fast.points, whole.points);
        assert_eq!(
            (fast.records, fast.segment, fast.good_len, fast.digest_at),
            (
                5_000,
                segments as u32 - 1,
                contents.good_len,
                contents.digest(5_000)
            )
        );
        for k in 0..segments as u32 {
            assert!(whole.points.iter().any(|p| p.segment == k), "segment {k}");
        }
        let mut all = ReplayBuffer::new(CFG).unwrap_or_else(|e| panic!("{e}"));
        for r in &h {
            all.push(r).unwrap_or_else(|e| panic!("{e}"));
        }
        let w = fast
            .restore_window(&path, CFG, 5_000)
            .unwrap_or_else(|e| panic!("{e}"))
            .unwrap_or_else(|| panic!("the index chains"));
        assert_eq!(w.replay.held_view(), all.held_view());
        assert!(w.records_read < 2_000);

        // Written in two goes, reopened between: the same files.
        let again = temp("segments-again");
        write_segmented(&again, &h[..2_345], 40_000);
        let s = survey(&again, u64::MAX, true);
        let mut log = ExperienceLog::open_for_append(&again, &s).unwrap_or_else(|e| panic!("{e}"));
        log.set_segment_bytes(40_000);
        for r in &h[2_345..] {
            log.append(r).unwrap_or_else(|e| panic!("{e}"));
        }
        log.sync().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(files(&again), files(&path));
    }

    #[test]
    fn a_torn_segment_before_the_last_or_one_of_another_run_is_refused() {
        let path = temp("bad-segments");
        write_segmented(&path, &history(3_000), 40_000);
        let seg1 = crate::explog::segment_path(&path, 1);
        let good = std::fs::read(&seg1).unwrap_or_default();
        let refused = |what: &str| {
            let read = ExperienceLog::read(&path).err().map(|e| e.to_string());
            let surveyed = LogSurvey::new(&path, 3_000, false)
                .err()
                .map(|e| e.to_string());
            assert!(
                read.is_some() && surveyed.is_some(),
                "{what}: {read:?} {surveyed:?}"
            );
            read.unwrap_or_default()
        };
        std::fs::write(&seg1, &good[..good.len() - 5]).unwrap_or_else(|e| panic!("{e}"));
        assert!(refused("torn").contains("is corrupt"));
        let mut foreign = good.clone();
        foreign[12] ^= 1;
        std::fs::write(&seg1, &foreign).unwrap_or_else(|e| panic!("{e}"));
        assert!(refused("foreign").contains("another run"));
        // A torn record at the end of the last segment is a torn tail, as in one file.
        std::fs::write(&seg1, &good).unwrap_or_else(|e| panic!("{e}"));
        let last = crate::explog::segment_path(&path, survey(&path, 0, false).segment);
        let mut b = std::fs::read(&last).unwrap_or_default();
        b.extend_from_slice(&[40, 0, 0, 0, 7]);
        std::fs::write(&last, &b).unwrap_or_else(|e| panic!("{e}"));
        let s = survey(&path, 3_000, true);
        assert_eq!((s.records, s.torn_tail_bytes), (3_000, 5));
    }

    /// A crash between a new segment's header and its first record leaves it with its header
    /// alone: the log goes on in it.
    #[test]
    fn a_segment_left_with_its_header_alone_is_written_on() {
        let path = temp("header-only");
        let h = history(3_000);
        write_segmented(&path, &h[..2_000], 40_000);
        let s = survey(&path, u64::MAX, true);
        let header = std::fs::read(&path).unwrap_or_default()[..20].to_vec();
        std::fs::write(crate::explog::segment_path(&path, s.segment + 1), header)
            .unwrap_or_else(|e| panic!("{e}"));
        let s2 = survey(&path, u64::MAX, true);
        assert_eq!(
            (s2.records, s2.segment, s2.good_len),
            (2_000, s.segment + 1, 20)
        );
        let mut log = ExperienceLog::open_for_append(&path, &s2).unwrap_or_else(|e| panic!("{e}"));
        let from = h[2_000..]
            .iter()
            .position(|r| matches!(r, Experience::Reset(_)))
            .map_or(3_000, |i| 2_000 + i);
        // The records of the episode cut at 2 000 are left out: the log goes on at a reset.
        for r in &h[from..] {
            log.append(r).unwrap_or_else(|e| panic!("{e}"));
        }
        drop(log);
        let back = ExperienceLog::read(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.records[..2_000], h[..2_000]);
        assert_eq!(back.records[2_000..], h[from..]);
        let whole = survey(&path, u64::MAX, false);
        assert_eq!(survey(&path, u64::MAX, true).points, whole.points);
    }
}

//! The experience log: every reset and step, appended to a file as it happens.
//!
//! Robot time is the scarce thing, so experience is written before anything else uses it: the
//! trainer appends a record, then feeds the replay buffer. A crash (even SIGKILL) loses at most
//! the record being written: each record is one `write` call, so the kernel has every earlier
//! one; a torn last record fails its length or CRC and is cut off when the log is reopened.
//! (Power loss needs `fsync`: [`ExperienceLog::sync`] runs at every checkpoint.)
//!
//! ```text
//! file   = magic "TENONXP1" | version u32 LE (6) | run id u64 LE | record*
//!          (version 5, still read and appended to: no compact records;
//!           version 4, still read and appended to: no success flag either;
//!           version 3, still read and appended to: no taught steps either;
//!           version 2, still read and appended to: obs of 11 floats, no Mz;
//!           version 1, still read: no run id either)
//! record = payload length u32 LE | CRC-32 of payload u32 LE | payload
//! payload (reset) = 0u8 | obs            (compact, version 6: 2u8 | cobs)
//! payload (step)  = 1u8 | action u8 | flags u8 (1 terminated, 2 truncated, 4 demo, 8 taught,
//!                   16 success: only with 1)
//!                   | reward f32 LE | [taught action u8, when flag 8] | obs
//!                                        (compact, version 6: 3u8 | the same | cobs)
//! obs    = 12 x f32 LE (pose, wrench with Mz; SI) | 10 000 pixels u8
//!          (11 x f32 in a record of an older tenon: no Mz, read as 0; the length says which)
//! cobs   = 12 x f32 LE | zlib stream of the 10 000 pixels, each row less the row above it
//!          (the first row as it is; bytes wrap)
//! ```
//!
//! **Compact records.** The image is 10 kB of a record's 10.06; it is stored losslessly as a
//! zlib stream (the `flate2` crate, level 6) of the rows' differences, PNG's "up" filter, which
//! measured smaller than the raw pixels or the difference from the previous frame on the main
//! job's images (4.5 kB against 5.6 and 5.1: docs/benchmarks.md). A record whose image does not
//! get smaller is written in the full form, so no record is longer than a full one, the bound
//! the torn-tail rule relies on. The pixels read back are the pixels written, so resume stays
//! bit-exact. A pixel's own camera noise is what is left: it is incompressible, and it bounds
//! what any lossless codec can do.
//!
//! Appending to a version-2 to -5 log writes version 6 into its header first (the header's
//! length is the same), so that an older tenon refuses the file instead of calling its new
//! records corrupt. A run that old never takes `Mz` (its network configuration has no `mz_scale`), so
//! the 0 it reads back is never used.
//!
//! **Segments.** So that no file grows without bound, the writer closes a segment at the
//! first reset once it holds [`SEGMENT_BYTES`] and goes on in the next file
//! ([`segment_path`]: `experience.log`, then `experience.log.000001`, ...). Each segment is a
//! whole log of its own, header (the run's id) and records, starting with a reset; the log is
//! their records in order, and only the last segment may end in a torn record.
//!
//! **Seek points.** Beside the log, `experience.log.idx` names a reset record every
//! [`SEEK_INTERVAL`] records or so, with what precedes it ([`SeekPoint`]). A resume surveys the log
//! from the last point before the checkpoint's records end ([`LogSurvey`]) and rebuilds the
//! replay from the last point before the oldest state the replay still holds
//! ([`LogSurvey::restore_window`]), streaming: its time and memory are the replay's, whatever
//! the log's length. [`ExperienceLog::read`] still reads a whole log into memory, for tools
//! and tests.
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

mod seek;
use seek::{IndexWriter, due};
pub use seek::{LogSurvey, SEEK_INTERVAL, SeekPoint, Window, index_path};

const MAGIC: &[u8; 8] = b"TENONXP1";
/// Bound on the size of a log read whole: 16 GiB, about 1.6 million steps of full records (3.5
/// million compact ones).
const MAX_LOG_BYTES: u64 = 16 << 30;
const VERSION: u32 = 6;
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

/// The kind byte of a compact record: the full form's plus this.
const COMPACT: u8 = 2;

/// The image's rows less the rows above them, as a zlib stream (the module doc's `cobs`).
fn compress_image(image: &[u8]) -> Vec<u8> {
    let mut filtered = Vec::with_capacity(image.len());
    filtered.extend_from_slice(&image[..image.len().min(IMAGE_ROW)]);
    for (px, above) in image.iter().skip(IMAGE_ROW).zip(image) {
        filtered.push(px.wrapping_sub(*above));
    }
    let mut z = flate2::write::ZlibEncoder::new(
        Vec::with_capacity(image.len() / 2),
        flate2::Compression::new(6),
    );
    // Writing into a Vec cannot fail; were it to, the empty stream makes `encode` write the
    // full form.
    z.write_all(&filtered)
        .and_then(|()| z.finish())
        .unwrap_or_default()
}

/// The image of a `cobs` stream; `None` unless it is a whole zlib stream of exactly
/// [`IMAGE_PIXELS`] bytes.
fn decompress_image(stream: &[u8]) -> Option<Vec<u8>> {
    let mut filtered = Vec::with_capacity(IMAGE_PIXELS);
    // At most one byte more than an image: a longer stream is refused without inflating it.
    let mut z = flate2::read::ZlibDecoder::new(stream).take(IMAGE_PIXELS as u64 + 1);
    z.read_to_end(&mut filtered).ok()?;
    if filtered.len() != IMAGE_PIXELS || z.into_inner().total_in() != stream.len() as u64 {
        return None;
    }
    let mut image = filtered;
    for i in IMAGE_ROW..IMAGE_PIXELS {
        image[i] = image[i].wrapping_add(image[i - IMAGE_ROW]);
    }
    Some(image)
}

/// Pixels in a row of the image.
const IMAGE_ROW: usize = 100;

/// Encodes one record's payload, in its compact form when that is shorter (the module doc).
pub fn encode(record: &Experience) -> Vec<u8> {
    let full = encode_full(record);
    let obs = match record {
        Experience::Reset(obs) => obs,
        Experience::Step { next, .. } => next,
    };
    if obs.image.len() != IMAGE_PIXELS {
        return full;
    }
    let stream = compress_image(&obs.image);
    let head = full.len() - IMAGE_PIXELS;
    if stream.is_empty() || head + stream.len() >= full.len() {
        return full;
    }
    let mut out = Vec::with_capacity(head + stream.len());
    out.extend_from_slice(&full[..head]);
    out[0] += COMPACT;
    out.extend_from_slice(&stream);
    out
}

/// Encodes one record's payload in the full form (version 5's).
pub fn encode_full(record: &Experience) -> Vec<u8> {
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

/// Decodes one record's payload, full or compact; `None` when it is not a well-formed record.
pub fn decode(payload: &[u8]) -> Option<Experience> {
    let kind = *payload.first()?;
    if kind < COMPACT {
        return decode_full(payload);
    }
    if kind > 1 + COMPACT {
        return None;
    }
    // The fixed part of the record, then the 12 floats, then the image's stream: rebuilt
    // into the full form, which then checks the fields as it always has.
    let head = if kind == COMPACT {
        1
    } else {
        7 + usize::from(payload.get(2)? & TAUGHT != 0)
    } + VECTOR_LEN * 4;
    let stream = payload.get(head..)?;
    if stream.len() >= IMAGE_PIXELS {
        // Never written: a compact record is shorter than its full form.
        return None;
    }
    let image = decompress_image(stream)?;
    let mut full = Vec::with_capacity(head + IMAGE_PIXELS);
    full.extend_from_slice(payload.get(..head)?);
    full[0] -= COMPACT;
    full.extend_from_slice(&image);
    decode_full(&full)
}

fn decode_full(payload: &[u8]) -> Option<Experience> {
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
    /// Byte length of the last segment's whole records with its header.
    pub good_len: u64,
    /// The run id of the header (`None` in a version-1 log).
    pub run_id: Option<u64>,
    /// The header's format version.
    pub version: u32,
    /// Each whole record's CRC-32, in order (for [`LogContents::digest`]).
    pub record_crcs: Vec<u32>,
    /// The log's files ([`segment_path`]); `good_len` and `torn_tail_bytes` are the last's.
    pub segments: u32,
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

/// The whole, well-formed record at byte `at` of a log: (payload length, CRC, record).
fn record_at(bytes: &[u8], at: usize) -> Option<(usize, u32, Experience)> {
    let h = bytes.get(at..at + 8)?;
    let len = u32::from_le_bytes([h[0], h[1], h[2], h[3]]) as usize;
    let crc = u32::from_le_bytes([h[4], h[5], h[6], h[7]]);
    if len > TAUGHT_STEP_LEN {
        return None;
    }
    let payload = bytes.get(at + 8..at + 8 + len)?;
    if crc32fast::hash(payload) != crc {
        return None;
    }
    decode(payload).map(|r| (len, crc, r))
}

/// Reads the whole records of one segment's `bytes`, from byte `at`, onto `records` and
/// `crcs`; returns where the whole records end. A torn tail is allowed in the `last` segment
/// only.
fn read_segment(
    bytes: &[u8],
    mut at: usize,
    path: &Path,
    last: bool,
    records: &mut Vec<Experience>,
    crcs: &mut Vec<u32>,
) -> Result<u64, AgentError> {
    while at < bytes.len() {
        if let Some((len, crc, record)) = record_at(bytes, at) {
            records.push(record);
            crcs.push(crc);
            at += 8 + len;
            continue;
        }
        let tail = bytes.len() - at;
        if !last || is_damage(&bytes[at..]) {
            return Err(AgentError::ExperienceLog(format!(
                "{}: record {} at byte {at} is corrupt, with {tail} bytes after it",
                path.display(),
                records.len()
            )));
        }
        break;
    }
    Ok(at as u64)
}

/// One record as the log holds it (its payload's length, its CRC, the payload), and the CRC.
pub fn frame(record: &Experience) -> (Vec<u8>, u32) {
    let payload = encode(record);
    let mut buf = Vec::with_capacity(payload.len() + 8);
    // Payloads are 10 kB; the length always fits.
    buf.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    let crc = crc32fast::hash(&payload);
    buf.extend_from_slice(&crc.to_le_bytes());
    buf.extend_from_slice(&payload);
    (buf, crc)
}

/// Whether `tail`, the bytes of a log from a record that is not whole to the end, is damage
/// rather than a record torn by a crash. Only the last record can be torn: a record a crash
/// cut short is followed by nothing. Anything else is damage, and refusing it loses nothing:
/// more than a whole record after it, or a whole good record right after where it says it
/// ends (compact records are short, so a damaged one can have a good one inside the bound).
/// (A torn record in a segment the log goes on from is damage too: the callers say so.)
fn is_damage(tail: &[u8]) -> bool {
    let declared = tail
        .get(..4)
        .map(|h| u32::from_le_bytes([h[0], h[1], h[2], h[3]]) as usize);
    let good_after = declared
        .is_some_and(|len| len > 0 && 8 + len < tail.len() && record_at(tail, 8 + len).is_some());
    tail.len() > 8 + TAUGHT_STEP_LEN || good_after
}

/// The file of segment `k` of the log whose first segment is `log`: `log` itself for 0, then
/// its name with `.000001`, `.000002`, ... added.
pub fn segment_path(log: &Path, k: u32) -> PathBuf {
    if k == 0 {
        return log.to_owned();
    }
    let mut name = log.as_os_str().to_owned();
    name.push(format!(".{k:06}"));
    PathBuf::from(name)
}

/// A segment is closed at the first reset once it holds this many bytes (about 230 000 of
/// the main job's steps).
pub const SEGMENT_BYTES: u64 = 1 << 30;

/// An open log, appending.
#[derive(Debug)]
pub struct ExperienceLog {
    path: PathBuf,
    file: File,
    records: u64,
    /// Step records among them.
    steps: u64,
    /// The segment being written, `file`.
    segment: u32,
    /// The byte of the segment the next record starts at.
    offset: u64,
    /// Where the segment's records start (its header's length).
    segment_start: u64,
    /// A segment is closed at the first reset once it is this long.
    segment_bytes: u64,
    /// The run id, for each new segment's header (0: none).
    run_id: u64,
    /// The running digest of every record appended or read.
    digest: crc32fast::Hasher,
    /// The seek points' side file.
    index: IndexWriter,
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
        2..=6 => match bytes.get(12..HEADER_LEN_V2) {
            Some(b) => Ok((
                HEADER_LEN_V2,
                Some(u64::from_le_bytes(b.try_into().unwrap_or([0; 8]))),
            )),
            None => Err(AgentError::ExperienceLog(format!(
                "{name}: the header is cut short"
            ))),
        },
        _ => Err(AgentError::ExperienceLog(format!(
            "{name} has format version {version}; this tenon reads versions 1 to 6"
        ))),
    }
}

impl ExperienceLog {
    /// Creates a new, empty log of run `run_id`; an error if the file exists.
    pub fn create(path: &Path, run_id: u64) -> Result<Self, AgentError> {
        if std::fs::symlink_metadata(segment_path(path, 1)).is_ok() {
            return Err(AgentError::ExperienceLog(format!(
                "{} is left of another log: remove it, or start the run in another folder",
                segment_path(path, 1).display()
            )));
        }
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
            steps: 0,
            segment: 0,
            offset: HEADER_LEN_V2 as u64,
            segment_start: HEADER_LEN_V2 as u64,
            segment_bytes: SEGMENT_BYTES,
            run_id,
            digest: crc32fast::Hasher::new(),
            index: IndexWriter::create(path, Some(run_id), &[])?,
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

    /// Reads every whole record of the log at `path`, segment after segment, into memory. A
    /// torn tail is reported, not an error; a bad header, a segment of another run, or a bad
    /// record followed by more data (in its segment or a later one), is.
    pub fn read(path: &Path) -> Result<LogContents, AgentError> {
        let mut records = Vec::new();
        let mut record_crcs = Vec::new();
        let mut total = 0u64;
        let mut first = None;
        let mut segment = 0;
        loop {
            let seg_path = segment_path(path, segment);
            let bytes = read_input(&seg_path, "experience log", MAX_LOG_BYTES - total)?;
            total += bytes.len() as u64;
            let (at, seg_run_id) = parse_header(&bytes, &seg_path)?;
            let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
            let (run_id, version) = *first.get_or_insert((seg_run_id, version));
            if seg_run_id.unwrap_or(0) != run_id.unwrap_or(0) {
                return Err(AgentError::ExperienceLog(format!(
                    "{} belongs to another run than {}",
                    seg_path.display(),
                    path.display()
                )));
            }
            let last = std::fs::symlink_metadata(segment_path(path, segment + 1)).is_err();
            let good_len =
                read_segment(&bytes, at, &seg_path, last, &mut records, &mut record_crcs)?;
            if last {
                return Ok(LogContents {
                    records,
                    torn_tail_bytes: bytes.len() as u64 - good_len,
                    good_len,
                    run_id,
                    version,
                    record_crcs,
                    segments: segment + 1,
                });
            }
            segment += 1;
        }
    }

    /// Opens an existing log to append, cutting a torn tail; returns its records too (all of
    /// them in memory: a resume reads only what it needs, through [`LogSurvey`]).
    pub fn open(path: &Path) -> Result<(Self, LogContents), AgentError> {
        let contents = Self::read(path)?;
        let survey = LogSurvey::new(path, u64::MAX, true)?;
        let log = Self::open_for_append(path, &survey)?;
        Ok((log, contents))
    }

    /// Opens the log of which `survey` was made, to append after its last whole record: only
    /// here is a torn tail cut off, and the index rewritten when it was not the log's. Call it
    /// once everything else checked.
    pub fn open_for_append(path: &Path, contents: &LogSurvey) -> Result<Self, AgentError> {
        let last = segment_path(path, contents.segment);
        let mut file = OpenOptions::new()
            .write(true)
            .open(&last)
            .map_err(|e| AgentError::io(format!("opening {}", last.display()), e))?;
        if contents.torn_tail_bytes > 0 {
            tracing::warn!(
                bytes = contents.torn_tail_bytes,
                "cutting a torn record off the end of {}",
                last.display()
            );
            file.set_len(contents.good_len)
                .and_then(|()| file.sync_all())
                .map_err(|e| AgentError::io(format!("truncating {}", last.display()), e))?;
        }
        if (2..VERSION).contains(&contents.version) {
            // The first segment's header is the one an older tenon reads.
            OpenOptions::new()
                .write(true)
                .open(path)
                .and_then(|mut f| {
                    f.seek(SeekFrom::Start(8))?;
                    f.write_all(&VERSION.to_le_bytes())?;
                    f.sync_all()
                })
                .map_err(|e| AgentError::io(format!("upgrading {}", path.display()), e))?;
        }
        file.seek(SeekFrom::Start(contents.good_len))
            .map_err(|e| AgentError::io(format!("seeking {}", last.display()), e))?;
        let index = if contents.index_current {
            IndexWriter::open(path, contents.points.last().copied())?
        } else {
            IndexWriter::create(path, contents.run_id, &contents.points)?
        };
        let segment_start = if contents.segment == 0 && contents.version == 1 {
            HEADER_LEN_V1
        } else {
            HEADER_LEN_V2
        } as u64;
        Ok(Self {
            path: path.to_owned(),
            file,
            records: contents.records,
            steps: contents.steps,
            segment: contents.segment,
            offset: contents.good_len,
            segment_start,
            segment_bytes: SEGMENT_BYTES,
            run_id: contents.run_id.unwrap_or(0),
            digest: crc32fast::Hasher::new_with_initial(contents.digest),
            index,
        })
    }

    /// Closes segments at `bytes` instead of [`SEGMENT_BYTES`] (tests and tools: a run's
    /// segments are the default's).
    pub fn set_segment_bytes(&mut self, bytes: u64) {
        self.segment_bytes = bytes;
    }

    /// Closes the segment being written (synced) and starts the next, with its header.
    fn next_segment(&mut self) -> Result<(), AgentError> {
        self.sync()?;
        let next = segment_path(&self.path, self.segment + 1);
        let mut file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&next)
            .map_err(|e| AgentError::io(format!("creating {}", next.display()), e))?;
        let mut header = Vec::with_capacity(HEADER_LEN_V2);
        header.extend_from_slice(MAGIC);
        header.extend_from_slice(&VERSION.to_le_bytes());
        header.extend_from_slice(&self.run_id.to_le_bytes());
        file.write_all(&header)
            .and_then(|()| file.sync_all())
            .map_err(|e| AgentError::io(format!("writing {}", next.display()), e))?;
        // The folder holds the new file's name.
        if let Some(dir) = next.parent().filter(|d| !d.as_os_str().is_empty()) {
            File::open(dir)
                .and_then(|d| d.sync_all())
                .map_err(|e| AgentError::io(format!("syncing {}", dir.display()), e))?;
        }
        self.file = file;
        self.segment += 1;
        self.offset = HEADER_LEN_V2 as u64;
        self.segment_start = self.offset;
        Ok(())
    }

    /// Appends one record with a single write.
    pub fn append(&mut self, record: &Experience) -> Result<(), AgentError> {
        let reset = matches!(record, Experience::Reset(_));
        if reset && self.offset >= self.segment_bytes && self.offset > self.segment_start {
            self.next_segment()?;
        }
        let (buf, crc) = frame(record);
        self.file.write_all(&buf).map_err(|e| {
            let seg = segment_path(&self.path, self.segment);
            AgentError::io(format!("appending to {}", seg.display()), e)
        })?;
        if reset && due(self.index.last(), self.records, self.segment) {
            // After the record: a point never names a byte the log does not have yet.
            self.index.add(SeekPoint {
                record: self.records,
                steps: self.steps,
                segment: self.segment,
                offset: self.offset,
                digest: self.digest(),
            })?;
        }
        self.records += 1;
        self.steps += u64::from(!reset);
        self.offset += buf.len() as u64;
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
            .map_err(|e| AgentError::io(format!("syncing {}", self.path.display()), e))?;
        self.index.sync()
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
    fn compact_records_hold_the_same_pixels_and_are_refused_when_damaged() {
        // A smooth image is written compact; camera noise with nothing to predict it, in the
        // full form; both read back bit for bit.
        let mut noise = obs(9);
        let mut rng = tenon_core::Rng::seed_from_u64(3);
        for p in &mut noise.image {
            *p = rng.below(256) as u8;
        }
        let smooth = records()[2].clone();
        let noisy = Experience::Reset(noise);
        let (c, f) = (encode(&smooth), encode(&noisy));
        assert_eq!(c[0], 1 + COMPACT);
        assert!(c.len() < 2_000, "{}", c.len());
        assert_eq!(f[0], 0);
        assert_eq!(f, encode_full(&noisy));
        assert_eq!(decode(&c), Some(smooth.clone()));
        assert_eq!(decode(&f), Some(noisy));
        // A damaged stream, a stream of more or fewer pixels, bytes after the stream, an
        // unknown kind: none decodes.
        let head = 8 + VECTOR_LEN * 4;
        let mut damaged = c.clone();
        damaged[head + 3] ^= 0x55;
        let mut trailing = c.clone();
        trailing.push(0);
        let mut kind = c.clone();
        kind[0] = 4;
        let image = |n: usize| {
            let mut bytes = c[..head].to_vec();
            bytes.extend_from_slice(&compress_image(&vec![7; n]));
            bytes
        };
        for (what, b) in [
            ("damaged", damaged),
            ("trailing", trailing),
            ("kind", kind),
            ("short", image(IMAGE_PIXELS - 1)),
            ("long", image(IMAGE_PIXELS + 1)),
            ("bomb", image(50 * IMAGE_PIXELS)),
        ] {
            assert_eq!(decode(&b), None, "{what}");
        }
        assert!(decode(&image(IMAGE_PIXELS)).is_some());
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
        let taught = encode_full(&records()[2]);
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
        assert_eq!(encode_full(&records()[1]).len(), STEP_LEN);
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
        let last = 8 + encode(&records()[2]).len() as u64;
        // Cut the last record at every kind of place: in its header, in its payload.
        for cut in [1_u64, 7, 9, last / 2, last - 9, last - 1] {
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
        let mut bytes = encode_full(record);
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

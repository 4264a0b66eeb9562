"""Reading tenon's experience log (a run folder's ``experience.log``) into numpy arrays, and
exporting it as a Minari dataset (Farama's offline-RL format).

    from tenon.explog import read
    log = read("train-run/experience.log")
    log.image.shape, log.pose.shape, log.action[:10]
    for ep in log.episodes(): ...

The format is ``tenon_agent::explog``'s (versions 1 to 6): a header, then records of a length,
a CRC-32 and a payload, each a reset (its first observation) or a step (action, flags,
reward, the teacher's label when flag 8 says there is one, the observation after it; flag
16, from version 5, marks the step that ended its episode in success). From version 6 a
record may be compact (kind 2 or 3 instead of 0 or 1): its image is a zlib stream of the
rows less the rows above them, which this reader inflates back to the same pixels. Reading never changes the file. As tenon does, a torn last
record (a crash while writing it) is left out and reported in ``torn_tail_bytes``; a bad
record with more data after it is damage, and an error.

A long run's log is in segments: ``experience.log``, then ``experience.log.000001``, ... (each
a whole log of its own, of the same run, starting with a reset; only the last may end torn).
``read`` reads them all into memory; for a log larger than memory, ``chunks`` yields it a few
thousand records at a time, each chunk whole episodes, and ``to_minari`` given a path writes
the dataset chunk by chunk:

    for part in chunks("train-run/experience.log", records=4096):
        for ep in part.episodes(): ...
"""

from __future__ import annotations

import dataclasses
import mmap
import os
import struct
import zlib
from typing import Iterator

import numpy as np

from ._files import open_input

MAGIC = b"TENONXP1"
#: Bound on a log's size, as tenon's reader's: 16 GiB.
MAX_LOG_BYTES = 16 << 30
IMAGE_PIXELS = 100 * 100
VECTOR_LEN = 12
OBS_LEN = VECTOR_LEN * 4 + IMAGE_PIXELS
OBS_LEN_NO_MZ = OBS_LEN - 4
RESET_LEN = 1 + OBS_LEN
STEP_LEN = 7 + OBS_LEN
TAUGHT_STEP_LEN = STEP_LEN + 1
OLD = OBS_LEN - OBS_LEN_NO_MZ
TAUGHT = 8
#: The flag of the step that ended its episode in success (version 5; only with flag 1).
SUCCESS = 16
#: Added to a record's kind in its compact form (version 6).
COMPACT = 2


class ExperienceLogError(ValueError):
    """The file is not a tenon experience log, or it is damaged."""


@dataclasses.dataclass
class ExperienceLog:
    """Every whole record of a log, one row per record, in order.

    ``kind`` is 0 for a reset (the first observation of an episode) and 1 for a step; for a
    step, ``action``, ``reward``, ``terminated``, ``truncated``, ``success`` (the step
    ended its episode with the peg in the hole; always false in a log older than version 5),
    ``demo`` (a
    demonstration's step) and ``taught`` (the teacher's action in the step's state, when the
    agent acted and the teacher labelled it; -1 otherwise) are the step's and the observation
    is the one after it; a reset has action -1 and reward 0. Observations: ``image`` ``[n, 1, 100, 100]`` uint8, ``pose``
    ``[n, 6]`` (m, rad) and ``wrench`` ``[n, 6]`` (N, N m, with ``Mz``; 0 in a log written
    before ``Mz`` was stored), float32, as the agent saw them.
    """

    version: int
    run_id: int | None
    kind: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    success: np.ndarray
    demo: np.ndarray
    taught: np.ndarray
    image: np.ndarray
    pose: np.ndarray
    wrench: np.ndarray
    torn_tail_bytes: int

    def __len__(self) -> int:
        return len(self.kind)

    def episodes(self) -> Iterator[dict]:
        """The episodes, each from its reset to the record before the next reset (or the end):
        ``observations`` (a dict of ``image``, ``pose``, ``wrench``, one more than the steps),
        ``actions``, ``rewards``, ``terminations``, ``truncations``, ``success``, ``demo``,
        ``taught`` and ``ended``
        (whether its last step terminated or truncated it; an episode that a stopped training
        left open has not). Steps before the log's first reset are skipped."""
        starts = np.flatnonzero(self.kind == 0)
        ends = np.append(starts[1:], len(self.kind))
        for s, e in zip(starts, ends):
            steps = slice(s + 1, e)
            yield {
                "observations": {
                    "image": self.image[s:e],
                    "pose": self.pose[s:e],
                    "wrench": self.wrench[s:e],
                },
                "actions": self.action[steps].astype(np.int64),
                "rewards": self.reward[steps],
                "terminations": self.terminated[steps],
                "truncations": self.truncated[steps],
                "success": self.success[steps],
                "demo": self.demo[steps],
                "taught": self.taught[steps].astype(np.int64),
                "ended": bool(e - s > 1 and (self.terminated[e - 1] or self.truncated[e - 1])),
            }


def _header(buf, name: str) -> tuple[int, int | None, int]:
    """The header's version and run id, and where the records start."""
    if len(buf) < 12 or buf[:8] != MAGIC:
        raise ExperienceLogError(f"{name} is not a tenon experience log")
    (version,) = struct.unpack_from("<I", buf, 8)
    if version == 1:
        return version, None, 12
    if version in (2, 3, 4, 5, 6):
        if len(buf) < 20:
            raise ExperienceLogError(f"{name}: the header is cut short")
        (run_id,) = struct.unpack_from("<Q", buf, 12)
        return version, run_id, 20
    raise ExperienceLogError(f"{name} has format version {version}; this reads versions 1 to 6")


def _scan(buf, name: str, at: int, last: bool, torn: list, inflate: bool = True):
    """Each whole record's (payload offset, payload length, payload in full form), from byte
    ``at``; a torn tail (allowed in the ``last`` segment only) is appended to ``torn``. With
    ``inflate`` false, only each record's frame and CRC are checked, and no payload is given:
    ``read`` inflates each record once, as it fills its arrays."""
    n = len(buf)
    count = 0
    while at < n:
        whole = _record_at(buf, at) if inflate else _frame_at(buf, at)
        if whole is None:
            # Only the last record can be torn; damage is more than a whole record after it,
            # a whole good record right after where it says it ends, or a later segment.
            tail = n - at
            good_after = False
            if at + 4 <= n:
                (declared,) = struct.unpack_from("<I", buf, at)
                after = at + 8 + declared
                good_after = declared > 0 and after < n and _record_at(buf, after) is not None
            if tail > 8 + TAUGHT_STEP_LEN or good_after or not last:
                raise ExperienceLogError(
                    f"{name}: record {count} at byte {at} is corrupt, with {tail} bytes after it"
                )
            torn.append(tail)
            return
        yield whole
        count += 1
        at = whole[0] + whole[1]


def segments(path: str) -> list[str]:
    """The files of the log whose first segment is ``path``: it, then ``path.000001``, ...
    as long as they follow on."""
    path = os.fspath(path)
    out = [path]
    while os.path.lexists(f"{path}.{len(out):06d}"):
        out.append(f"{path}.{len(out):06d}")
    return out


class _Segment:
    """One segment, opened and mapped: its header, checked against the first's run id."""

    def __init__(self, path: str, budget: int, run_id=False):
        self.path = path
        self.file = open_input(path, "experience log", budget)
        self.size = self.file.seek(0, 2)
        if self.size == 0:
            self.file.close()
            raise ExperienceLogError(f"{path} is not a tenon experience log (empty)")
        self.buf = mmap.mmap(self.file.fileno(), 0, access=mmap.ACCESS_READ)
        self.version, self.run_id, self.first = _header(self.buf, path)
        if run_id is not False and (self.run_id or 0) != (run_id or 0):
            self.close()
            raise ExperienceLogError(f"{path} belongs to another run than the log's first segment")

    def close(self):
        self.buf.close()
        self.file.close()


class _Rows:
    """The arrays of ``n`` records, filled one full-form payload at a time."""

    def __init__(self, n: int):
        self.kind = np.zeros(n, np.uint8)
        self.action = np.full(n, -1, np.int16)
        self.reward = np.zeros(n, np.float32)
        self.flags = np.zeros(n, np.uint8)
        self.taught = np.full(n, -1, np.int16)
        self.vector = np.zeros((n, VECTOR_LEN), np.float32)
        self.image = np.zeros((n, 1, 100, 100), np.uint8)

    def put(self, i: int, rec: bytes):
        length = len(rec)
        k = rec[0]
        self.kind[i] = k
        obs_at = 1
        if k == 1:
            self.action[i] = rec[1]
            self.flags[i] = rec[2]
            (self.reward[i],) = struct.unpack_from("<f", rec, 3)
            obs_at = 7
            if length == TAUGHT_STEP_LEN:
                self.taught[i] = rec[7]
                obs_at = 8
        full = (RESET_LEN, STEP_LEN, TAUGHT_STEP_LEN)
        floats = VECTOR_LEN if length in full else VECTOR_LEN - 1
        self.vector[i, :floats] = np.frombuffer(rec, "<f4", floats, obs_at)
        self.image[i, 0] = np.frombuffer(
            rec, np.uint8, IMAGE_PIXELS, obs_at + 4 * floats
        ).reshape(100, 100)

    def log(self, version: int, run_id: int | None, torn: int, n: int | None = None):
        """The first ``n`` rows (all by default) as an ``ExperienceLog``."""
        n = len(self.kind) if n is None else n
        flags = self.flags[:n]
        return ExperienceLog(
            version=version,
            run_id=run_id,
            kind=self.kind[:n],
            action=self.action[:n],
            reward=self.reward[:n],
            terminated=(flags & 1) != 0,
            truncated=(flags & 2) != 0,
            success=(flags & SUCCESS) != 0,
            demo=(flags & 4) != 0,
            taught=self.taught[:n],
            image=self.image[:n],
            pose=self.vector[:n, :6].copy(),
            wrench=self.vector[:n, 6:].copy(),
            torn_tail_bytes=torn,
        )


def _inflate(stream) -> bytes | None:
    """The pixels of a compact record's stream, or None unless it is one whole zlib stream of
    exactly one image."""
    d = zlib.decompressobj()
    try:
        filtered = d.decompress(bytes(stream), IMAGE_PIXELS + 1)
    except zlib.error:
        return None
    if len(filtered) != IMAGE_PIXELS or not d.eof or d.unused_data or d.unconsumed_tail:
        return None
    rows = np.frombuffer(filtered, np.uint8).reshape(100, 100)
    return np.cumsum(rows, axis=0, dtype=np.uint8).tobytes()


def _full(payload) -> bytes | None:
    """A record's payload in its full form (a compact one's image inflated), or None when it
    is not a well-formed record."""
    kind = payload[0]
    if kind < COMPACT:
        return bytes(payload)
    if kind > 1 + COMPACT or len(payload) < 2:
        return None
    head = (1 if kind == COMPACT else 7 + (1 if payload[2] & TAUGHT else 0)) + 4 * VECTOR_LEN
    if len(payload) <= head or len(payload) - head >= IMAGE_PIXELS:
        return None
    image = _inflate(payload[head:])
    if image is None:
        return None
    return bytes([kind - COMPACT]) + bytes(payload[1:head]) + image


def _frame_at(buf, at: int):
    """(payload offset, payload length) of the record at byte ``at`` when its frame and CRC
    hold and its kind is a record's, or None; the payload is not inflated."""
    n = len(buf)
    if at + 8 > n:
        return None
    length, crc = struct.unpack_from("<II", buf, at)
    end = at + 8 + length
    if end > n or length == 0 or length > TAUGHT_STEP_LEN:
        return None
    payload = buf[at + 8 : end]
    if zlib.crc32(payload) != crc or payload[0] > 1 + COMPACT:
        return None
    return at + 8, length


def _well_formed(full) -> bool:
    """Whether a payload in full form is a reset or a step as tenon writes them."""
    length = len(full)
    if full[0] == 0:
        return length in (RESET_LEN, RESET_LEN - OLD)
    if full[0] != 1:
        return False
    flags = full[2]
    labelled = flags & TAUGHT != 0
    # The flag and the length agree, a label is an action, and a demonstration's step has none
    # (its label is its action); success ends an episode.
    return (
        length in (STEP_LEN, STEP_LEN - OLD, TAUGHT_STEP_LEN)
        and full[1] < 33
        and flags <= 31
        and not (flags & SUCCESS and not flags & 1)
        and labelled == (length == TAUGHT_STEP_LEN)
        and not (labelled and (flags & 4 or full[7] >= 33))
    )


def _record_at(buf, at: int):
    """(payload offset, payload length, the payload in full form) of the whole, well-formed
    record at byte ``at``, or None."""
    frame = _frame_at(buf, at)
    if frame is None:
        return None
    full = _full(buf[frame[0] : frame[0] + frame[1]])
    if full is None or not _well_formed(full):
        return None
    return (*frame, full)


def read(path: str) -> ExperienceLog:
    """Every whole record of the experience log at ``path`` (all its segments), in memory."""
    opened = []
    try:
        budget = MAX_LOG_BYTES
        files = segments(path)
        positions = []
        torn = []
        for k, p in enumerate(files):
            seg = _Segment(p, budget, opened[0].run_id if opened else False)
            opened.append(seg)
            budget -= seg.size
            last = k + 1 == len(files)
            # Framing and CRCs here; each record is inflated and checked once, as it is filled.
            positions.append(list(_scan(seg.buf, p, seg.first, last, torn if last else [], False)))
        n = sum(len(x) for x in positions)
        rows = _Rows(n)
        i = 0
        for k, (seg, recs) in enumerate(zip(opened, positions)):
            for j, (at, length) in enumerate(recs):
                full = _full(seg.buf[at : at + length])
                if full is None or not _well_formed(full):
                    if k + 1 == len(opened) and j + 1 == len(recs):
                        # The log's last record, whole but not well formed: as tenon rules,
                        # a torn tail.
                        return rows.log(
                            opened[0].version, opened[0].run_id, seg.size - (at - 8), n - 1
                        )
                    raise ExperienceLogError(
                        f"{seg.path}: record {i} at byte {at - 8} is corrupt, with "
                        f"{seg.size - (at - 8)} bytes after it"
                    )
                rows.put(i, full)
                i += 1
        return rows.log(opened[0].version, opened[0].run_id, torn[0] if torn else 0)
    finally:
        for seg in opened:
            seg.close()


def chunks(path: str, records: int = 4096) -> Iterator[ExperienceLog]:
    """The log at ``path`` (all its segments) a chunk at a time: each chunk whole episodes,
    from a reset to the record before a later one, of at least ``records`` records where the
    log goes on (an episode is never split; a chunk never spans two segments), so that a log
    larger than memory can be read through. Damage raises when the reading reaches it; the
    last chunk has the log's ``torn_tail_bytes``."""
    if records < 1:
        raise ValueError(f"records must be at least 1, not {records}")
    files = segments(path)
    run_id = False
    for k, p in enumerate(files):
        seg = _Segment(p, MAX_LOG_BYTES, run_id)
        run_id = seg.run_id
        last = k + 1 == len(files)
        torn = []
        try:
            part = []
            for whole in _scan(seg.buf, p, seg.first, last, torn):
                full = whole[2]
                if full[0] == 0 and len(part) >= records:
                    yield _chunk(part, seg, 0)
                    part = []
                part.append(full)
            if part or (last and torn):
                yield _chunk(part, seg, torn[0] if torn else 0)
        finally:
            seg.close()


def _chunk(fulls: list, seg: _Segment, torn: int) -> ExperienceLog:
    rows = _Rows(len(fulls))
    for i, rec in enumerate(fulls):
        rows.put(i, rec)
    return rows.log(seg.version, seg.run_id, torn)


def to_minari(log, dataset_id: str, *, include_open: bool = True, chunk_records: int = 4096,
              **kwargs):
    """The log's episodes as the Minari dataset ``dataset_id`` (``minari`` must be installed;
    it is written where Minari keeps datasets, ``MINARI_DATASETS_PATH``). ``log`` is an
    ``ExperienceLog`` read into memory, or the path of a log, which is then read and written
    ``chunk_records`` records at a time (``chunks``), so that a log larger than memory
    exports. Observations are ``tenon/PegInHole-v0``'s with ``Mz`` (``wrench`` of 6), stored
    without JPEG compression, so they read back exactly. An episode a stopped training left
    open ends truncated (``include_open=False`` leaves such episodes out). Other keyword
    arguments go to ``minari.create_dataset_from_buffers`` (``algorithm_name``, ``author``,
    ...)."""
    import minari
    from gymnasium import spaces
    from minari.data_collector import EpisodeBuffer

    from tenon.env import observation_space

    parts = [log] if isinstance(log, ExperienceLog) else chunks(log, chunk_records)
    dataset = None
    episodes = 0
    for part in parts:
        buffers = []
        for ep in part.episodes():
            if len(ep["actions"]) == 0 or (not ep["ended"] and not include_open):
                continue
            truncations = ep["truncations"].copy()
            if not ep["ended"]:
                truncations[-1] = True
            buffers.append(
                EpisodeBuffer(
                    id=episodes,
                    observations={k: np.asarray(v) for k, v in ep["observations"].items()},
                    actions=ep["actions"],
                    rewards=ep["rewards"].astype(np.float64),
                    terminations=ep["terminations"],
                    truncations=truncations,
                )
            )
            episodes += 1
        if not buffers:
            continue
        if dataset is None:
            dataset = minari.create_dataset_from_buffers(
                dataset_id=dataset_id,
                buffer=buffers,
                observation_space=observation_space(with_mz=True),
                action_space=spaces.Discrete(33),
                jpeg_encoding=False,
                **kwargs,
            )
        else:
            dataset.update_dataset_from_buffer(buffers)
    if dataset is None:
        raise ValueError("the log has no episode with a step")
    return dataset

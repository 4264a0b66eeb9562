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
"""

from __future__ import annotations

import dataclasses
import mmap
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


def _records(buf, name: str) -> tuple[int, int | None, list[tuple[int, int]], int]:
    """The header, each whole record's (payload offset, payload length), and the torn tail."""
    if len(buf) < 12 or buf[:8] != MAGIC:
        raise ExperienceLogError(f"{name} is not a tenon experience log")
    (version,) = struct.unpack_from("<I", buf, 8)
    if version == 1:
        at, run_id = 12, None
    elif version in (2, 3, 4, 5, 6):
        if len(buf) < 20:
            raise ExperienceLogError(f"{name}: the header is cut short")
        (run_id,) = struct.unpack_from("<Q", buf, 12)
        at = 20
    else:
        raise ExperienceLogError(
            f"{name} has format version {version}; this reads versions 1 to 6"
        )
    out = []
    n = len(buf)
    while at < n:
        whole = _record_at(buf, at)
        if whole is None:
            # Only the last record can be torn; damage is more than a whole record after it,
            # or a whole good record right after where it says it ends.
            tail = n - at
            good_after = False
            if at + 4 <= n:
                (declared,) = struct.unpack_from("<I", buf, at)
                after = at + 8 + declared
                good_after = declared > 0 and after < n and _record_at(buf, after) is not None
            if tail > 8 + TAUGHT_STEP_LEN or good_after:
                raise ExperienceLogError(
                    f"{name}: record {len(out)} at byte {at} is corrupt, with {tail} bytes after it"
                )
            return version, run_id, out, tail
        out.append(whole[:2])
        at = whole[0] + whole[1]
    return version, run_id, out, 0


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


def _record_at(buf, at: int):
    """(payload offset, payload length, the payload in full form) of the whole, well-formed
    record at byte ``at``, or None."""
    n = len(buf)
    if at + 8 > n:
        return None
    length, crc = struct.unpack_from("<II", buf, at)
    end = at + 8 + length
    if end > n or length == 0 or length > TAUGHT_STEP_LEN:
        return None
    payload = buf[at + 8 : end]
    if zlib.crc32(payload) != crc:
        return None
    full = _full(payload)
    if full is None:
        return None
    length = len(full)
    ok = False
    if full[0] == 0:
        ok = length in (RESET_LEN, RESET_LEN - OLD)
    elif full[0] == 1:
        flags = full[2]
        labelled = flags & TAUGHT != 0
        # The flag and the length agree, a label is an action, and a demonstration's step
        # has none (its label is its action); success ends an episode.
        ok = (
            length in (STEP_LEN, STEP_LEN - OLD, TAUGHT_STEP_LEN)
            and full[1] < 33
            and flags <= 31
            and not (flags & SUCCESS and not flags & 1)
            and labelled == (length == TAUGHT_STEP_LEN)
            and not (labelled and (flags & 4 or full[7] >= 33))
        )
    return (at + 8, end - at - 8, full) if ok else None


def read(path: str) -> ExperienceLog:
    """Every whole record of the experience log at ``path``."""
    with open_input(path, "experience log", MAX_LOG_BYTES) as f:
        size = f.seek(0, 2)
        if size == 0:
            raise ExperienceLogError(f"{path} is not a tenon experience log (empty)")
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            version, run_id, recs, torn = _records(buf, str(path))
            n = len(recs)
            kind = np.zeros(n, np.uint8)
            action = np.full(n, -1, np.int16)
            reward = np.zeros(n, np.float32)
            flags = np.zeros(n, np.uint8)
            taught = np.full(n, -1, np.int16)
            vector = np.zeros((n, VECTOR_LEN), np.float32)
            image = np.zeros((n, 1, 100, 100), np.uint8)
            for i, (at, length) in enumerate(recs):
                # Checked whole by _records; a compact record's image is inflated again here.
                rec = _full(buf[at : at + length])
                length = len(rec)
                k = rec[0]
                kind[i] = k
                obs_at = 1
                if k == 1:
                    action[i] = rec[1]
                    flags[i] = rec[2]
                    (reward[i],) = struct.unpack_from("<f", rec, 3)
                    obs_at = 7
                    if length == TAUGHT_STEP_LEN:
                        taught[i] = rec[7]
                        obs_at = 8
                full = (RESET_LEN, STEP_LEN, TAUGHT_STEP_LEN)
                floats = VECTOR_LEN if length in full else VECTOR_LEN - 1
                vector[i, :floats] = np.frombuffer(rec, "<f4", floats, obs_at)
                image[i, 0] = np.frombuffer(
                    rec, np.uint8, IMAGE_PIXELS, obs_at + 4 * floats
                ).reshape(100, 100)
    return ExperienceLog(
        version=version,
        run_id=run_id,
        kind=kind,
        action=action,
        reward=reward,
        terminated=(flags & 1) != 0,
        truncated=(flags & 2) != 0,
        success=(flags & SUCCESS) != 0,
        demo=(flags & 4) != 0,
        taught=taught,
        image=image,
        pose=vector[:, :6].copy(),
        wrench=vector[:, 6:].copy(),
        torn_tail_bytes=torn,
    )


def to_minari(log: ExperienceLog, dataset_id: str, *, include_open: bool = True, **kwargs):
    """The log's episodes as the Minari dataset ``dataset_id`` (``minari`` must be installed;
    it is written where Minari keeps datasets, ``MINARI_DATASETS_PATH``). Observations are
    ``tenon/PegInHole-v0``'s with ``Mz`` (``wrench`` of 6), stored without JPEG compression,
    so they read back exactly. An episode a stopped training left open ends truncated
    (``include_open=False`` leaves such episodes out). Other keyword arguments go to
    ``minari.create_dataset_from_buffers`` (``algorithm_name``, ``author``, ...)."""
    import minari
    from gymnasium import spaces
    from minari.data_collector import EpisodeBuffer

    from tenon.env import observation_space

    buffers = []
    for ep in log.episodes():
        if len(ep["actions"]) == 0 or (not ep["ended"] and not include_open):
            continue
        truncations = ep["truncations"].copy()
        if not ep["ended"]:
            truncations[-1] = True
        buffers.append(
            EpisodeBuffer(
                id=len(buffers),
                observations={k: np.asarray(v) for k, v in ep["observations"].items()},
                actions=ep["actions"],
                rewards=ep["rewards"].astype(np.float64),
                terminations=ep["terminations"],
                truncations=truncations,
            )
        )
    if not buffers:
        raise ValueError("the log has no episode with a step")
    return minari.create_dataset_from_buffers(
        dataset_id=dataset_id,
        buffer=buffers,
        observation_space=observation_space(with_mz=True),
        action_space=spaces.Discrete(33),
        jpeg_encoding=False,
        **kwargs,
    )

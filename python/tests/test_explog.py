"""The experience-log reader against tenon's own (the fixture's JSON, written by
``crates/tenon-cli/tests/python_fixtures.rs``), torn and damaged logs, and the Minari export."""

import json
import pathlib
import shutil

import numpy as np
import pytest

from tenon.explog import ExperienceLogError, read

FIXTURES = pathlib.Path(__file__).parent / "fixtures"
LOG = FIXTURES / "tiny-run-experience.log"


def test_every_record_is_what_tenon_reads():
    log = read(str(LOG))
    want = json.loads((FIXTURES / "tiny-run-experience.json").read_text())
    assert log.version == want["version"]
    assert f"{log.run_id:016x}" == want["run_id"]
    assert len(log) == len(want["records"]) and log.torn_tail_bytes == 0
    for i, r in enumerate(want["records"]):
        assert log.kind[i] == r["kind"]
        if r["kind"] == 1:
            assert log.action[i] == r["action"]
            assert log.reward[i] == np.float32(r["reward"])
            assert log.terminated[i] == r["terminated"]
            assert log.truncated[i] == r["truncated"]
            assert log.demo[i] == r["demo"]
            assert log.taught[i] == r["taught"]
        else:
            assert log.action[i] == -1
        vector = np.concatenate([log.pose[i], log.wrench[i]])
        assert np.array_equal(vector, np.array(r["obs"]["vector"], dtype=np.float32))
        assert int(log.image[i].sum(dtype=np.int64)) == r["obs"]["image_sum"]
        assert log.image[i, 0].reshape(-1)[5050] == r["obs"]["pixel_5050"]


def test_episodes_split_at_resets_and_say_which_ended():
    eps = list(read(str(LOG)).episodes())
    assert [len(e["actions"]) for e in eps] == [5, 5, 2]
    assert [e["ended"] for e in eps] == [True, True, False]
    for e in eps:
        n = len(e["actions"])
        assert e["observations"]["image"].shape == (n + 1, 1, 100, 100)
        assert e["observations"]["pose"].shape == (n + 1, 6)
        assert e["rewards"].shape == e["terminations"].shape == (n,)
    assert eps[0]["truncations"][-1]


def test_a_torn_last_record_is_left_out_and_reported(tmp_path):
    path = tmp_path / "experience.log"
    data = LOG.read_bytes()
    path.write_bytes(data[:-3000])
    log = read(str(path))
    assert len(log) == 14 and log.torn_tail_bytes > 0
    # Reading never changes the file.
    assert path.stat().st_size == len(data) - 3000


def test_damage_with_data_after_it_is_an_error(tmp_path):
    path = tmp_path / "experience.log"
    data = bytearray(LOG.read_bytes())
    data[20 + 8 + 100] ^= 0xFF  # inside the first record's payload
    path.write_bytes(bytes(data))
    with pytest.raises(ExperienceLogError, match="corrupt"):
        read(str(path))
    path.write_bytes(b"not a log at all")
    with pytest.raises(ExperienceLogError, match="not a tenon experience log"):
        read(str(path))
    path.write_bytes(b"TENONXP1" + (9).to_bytes(4, "little") + bytes(8))
    with pytest.raises(ExperienceLogError, match="version 9"):
        read(str(path))


def _with_flag(data: bytearray, record: int, flag: int) -> bytearray:
    """``data`` with ``flag`` set on step record ``record`` (counted from 0), its CRC redone."""
    import struct
    import zlib

    at = 20
    for _ in range(record):
        (length,) = struct.unpack_from("<I", data, at)
        at += 8 + length
    (length,) = struct.unpack_from("<I", data, at)
    payload = at + 8
    assert data[payload] == 1, "not a step"
    data[payload + 2] |= flag
    struct.pack_into("<I", data, at + 4, zlib.crc32(bytes(data[payload : payload + length])))
    return data


def test_a_version_5_log_says_which_step_succeeded(tmp_path):
    log = read(str(LOG))
    assert not log.success.any()
    # The fixture's episodes are cut, not ended: make its 4th step the one that ends the
    # first episode in success (flags 1 and 16) in a version-5 log.
    step = 4
    assert log.kind[step] == 1 and not log.terminated[step] and not log.truncated[step]
    path = tmp_path / "experience.log"
    data = bytearray(LOG.read_bytes())
    data[8:12] = (5).to_bytes(4, "little")
    path.write_bytes(bytes(_with_flag(data.copy(), step, 1 | 16)))
    got = read(str(path))
    assert got.version == 5
    assert list(np.flatnonzero(got.success)) == [step]
    assert got.terminated[step]
    assert got.episodes().__next__()["success"][step - 1]
    # Success on a step that did not end its episode is damage.
    path.write_bytes(bytes(_with_flag(data.copy(), step, 16)))
    with pytest.raises(ExperienceLogError, match="corrupt"):
        read(str(path))


def test_the_log_exports_to_minari_and_reads_back(tmp_path, monkeypatch):
    from conftest import need

    minari = need("minari")
    from tenon.explog import to_minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    log = read(str(LOG))
    ds = to_minari(log, "tenon/tiny-run-v0", algorithm_name="tenon n-step dueling DQN")
    assert ds.total_episodes == 3 and ds.total_steps == 12
    back = minari.load_dataset("tenon/tiny-run-v0")
    eps = list(log.episodes())
    for got, want in zip(back.iterate_episodes(), eps):
        assert np.array_equal(got.actions, want["actions"])
        assert np.allclose(got.rewards, want["rewards"])
        assert np.array_equal(got.observations["image"], want["observations"]["image"])
        assert np.array_equal(got.observations["pose"], want["observations"]["pose"])
    # The open episode ends truncated there.
    last = list(back.iterate_episodes())[-1]
    assert last.truncations[-1] and not eps[-1]["ended"]
    shutil.rmtree(tmp_path / "tenon", ignore_errors=True)


def test_a_device_a_folder_or_a_fifo_is_refused_before_it_is_read(tmp_path):
    import os

    for path, kind in [("/dev/zero", "a device"), (str(tmp_path), "a folder")]:
        with pytest.raises(ValueError, match=f"is {kind}, not a regular file"):
            read(path)
    if hasattr(os, "mkfifo"):
        fifo = tmp_path / "pipe"
        os.mkfifo(fifo)
        with pytest.raises(ValueError, match="is a FIFO"):
            read(str(fifo))


LOG_V6 = FIXTURES / "tiny-run-experience-v6.log"


def test_a_version_6_log_of_compact_records_reads_as_the_same_records(tmp_path):
    old, new = read(str(LOG)), read(str(LOG_V6))
    assert new.version == 6 and new.run_id == old.run_id
    assert LOG_V6.stat().st_size * 2 < LOG.stat().st_size
    for field in ("kind", "action", "reward", "terminated", "truncated", "demo", "taught",
                  "image", "pose", "wrench"):
        assert np.array_equal(getattr(new, field), getattr(old, field)), field
    # Torn in its last record, it reads the rest; damaged inside a compact record's stream
    # (its CRC redone, so only the inflate can tell) with records after it, it is an error.
    data = LOG_V6.read_bytes()
    path = tmp_path / "experience.log"
    path.write_bytes(data[:-100])
    torn = read(str(path))
    assert len(torn) == len(old) - 1 and torn.torn_tail_bytes > 0
    import struct
    import zlib

    damaged = bytearray(data)
    (length,) = struct.unpack_from("<I", damaged, 20)
    assert damaged[28] == 2, "the first record is a compact reset"
    damaged[28 + 1 + 48 + 10] ^= 0x5A
    struct.pack_into("<I", damaged, 24, zlib.crc32(bytes(damaged[28 : 28 + length])))
    path.write_bytes(bytes(damaged))
    with pytest.raises(ExperienceLogError, match="corrupt"):
        read(str(path))


def _record_ends(data: bytes, at: int = 20) -> list[tuple[int, int]]:
    """Each record's (start, end) in a log's bytes, and whether it is a reset."""
    import struct

    out = []
    while at < len(data):
        (length,) = struct.unpack_from("<I", data, at)
        out.append((at, at + 8 + length, data[at + 8] in (0, 2)))
        at += 8 + length
    return out


def _segmented(tmp_path, data: bytes, cut_at_resets: list[int]) -> pathlib.Path:
    """The v6 fixture split into segments at the given resets (by record number), as tenon's
    writer splits a long log: each segment a header and whole episodes."""
    recs = _record_ends(data)
    header = data[:20]
    base = tmp_path / "experience.log"
    bounds = [0, *cut_at_resets, len(recs)]
    for k, (a, b) in enumerate(zip(bounds, bounds[1:])):
        assert recs[a][2], f"record {a} is not a reset"
        body = data[recs[a][0] : recs[b - 1][1]]
        name = base if k == 0 else pathlib.Path(f"{base}.{k:06d}")
        name.write_bytes(header + body)
    return base


def _resets(data: bytes) -> list[int]:
    return [i for i, (_, _, reset) in enumerate(_record_ends(data)) if reset]


def test_a_log_in_segments_reads_as_the_one_file(tmp_path):
    from tenon.explog import segments

    data = LOG_V6.read_bytes()
    resets = _resets(data)
    base = _segmented(tmp_path, data, resets[1:])
    assert len(segments(str(base))) == len(resets)
    whole, split = read(str(LOG_V6)), read(str(base))
    for field in ("kind", "action", "reward", "terminated", "truncated", "demo", "taught",
                  "image", "pose", "wrench"):
        assert np.array_equal(getattr(split, field), getattr(whole, field)), field
    # A torn record is damage in a segment the log goes on from; a segment of another run
    # is refused.
    first = base.read_bytes()
    base.write_bytes(first[:-7])
    with pytest.raises(ExperienceLogError, match="corrupt"):
        read(str(base))
    base.write_bytes(first)
    seg1 = pathlib.Path(f"{base}.000001")
    good = seg1.read_bytes()
    seg1.write_bytes(good[:12] + bytes([good[12] ^ 1]) + good[13:])
    with pytest.raises(ExperienceLogError, match="another run"):
        read(str(base))
    seg1.write_bytes(good)
    # Torn at the end of the last segment: a torn tail, as in one file.
    last = pathlib.Path(segments(str(base))[-1])
    last.write_bytes(last.read_bytes() + b"\x28\x00\x00\x00\x01")
    assert read(str(base)).torn_tail_bytes == 5


def test_chunks_are_whole_episodes_and_together_the_log(tmp_path):
    from tenon.explog import chunks

    data = LOG_V6.read_bytes()
    base = _segmented(tmp_path, data, _resets(data)[2:3])
    whole = read(str(LOG_V6))
    for size in (1, 4, 7, 1000):
        parts = list(chunks(str(base), records=size))
        assert all(p.kind[0] == 0 for p in parts)
        assert sum(len(p) for p in parts) == len(whole)
        for field in ("kind", "action", "reward", "image", "pose", "wrench", "taught"):
            joined = np.concatenate([getattr(p, field) for p in parts])
            assert np.array_equal(joined, getattr(whole, field)), (size, field)
        eps = [len(e["actions"]) for p in parts for e in p.episodes()]
        assert eps == [len(e["actions"]) for e in whole.episodes()]
    with pytest.raises(ValueError, match="at least 1"):
        list(chunks(str(base), records=0))


def test_a_log_given_by_its_path_exports_to_minari_chunk_by_chunk(tmp_path, monkeypatch):
    from conftest import need

    minari = need("minari")
    from tenon.explog import to_minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    data = LOG_V6.read_bytes()
    base = _segmented(tmp_path, data, _resets(data)[1:2])
    ds = to_minari(str(base), "tenon/tiny-run-chunked-v0", chunk_records=2)
    assert ds.total_episodes == 3 and ds.total_steps == 12
    back = minari.load_dataset("tenon/tiny-run-chunked-v0")
    eps = list(read(str(LOG_V6)).episodes())
    got = list(back.iterate_episodes())
    assert [g.id for g in got] == [0, 1, 2]
    for g, want in zip(got, eps):
        assert np.array_equal(g.actions, want["actions"])
        assert np.array_equal(g.observations["image"], want["observations"]["image"])
        assert np.array_equal(g.observations["wrench"], want["observations"]["wrench"])
    assert got[-1].truncations[-1]


def test_a_last_record_whole_but_not_well_formed_is_a_torn_tail_as_tenon_rules(tmp_path):
    """Its CRC holds and only the inflate can tell: the rest reads, the record is reported."""
    import struct
    import zlib

    data = bytearray(LOG_V6.read_bytes())
    start, end, _ = _record_ends(bytes(data))[-1]
    assert data[start + 8] in (2, 3), "the last record is compact"
    data[end - 5] ^= 0x5A
    struct.pack_into("<I", data, start + 4, zlib.crc32(bytes(data[start + 8 : end])))
    path = tmp_path / "experience.log"
    path.write_bytes(bytes(data))
    whole = read(str(LOG_V6))
    got = read(str(path))
    assert len(got) == len(whole) - 1 and got.torn_tail_bytes == end - start
    assert np.array_equal(got.image, whole.image[:-1])

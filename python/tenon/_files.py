"""Input files read as what they are, as ``tenon_core::input`` reads them in Rust.

A path that is not a regular file (a folder, ``/dev/zero``, a FIFO, a socket) is refused with
a ``ValueError`` naming it before a byte is read, and so is a file larger than its bound. The
file is opened with ``O_NONBLOCK`` where the system has it, so a FIFO swapped in between the
look and the open cannot block, and the opened file is looked at again.
"""

from __future__ import annotations

import os
import stat


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def _check(st: os.stat_result, path: str, what: str, max_bytes: int) -> int:
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(
            f"{what} {path} is {_kind(st.st_mode)}, not a regular file: give the path of a file"
        )
    if st.st_size > max_bytes:
        raise ValueError(
            f"{what} {path} is {st.st_size} bytes, more than the {max_bytes} bytes such a file "
            "can be"
        )
    return st.st_size


def open_input(path: str, what: str, max_bytes: int):
    """The regular file ``path`` opened for binary reading, after the checks; ``what`` names
    the input in errors. A missing or unreadable file is a ``ValueError`` too."""
    path = os.fspath(path)
    try:
        _check(os.stat(path), path, what, max_bytes)
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as e:
        raise ValueError(f"{what} {path}: {e.strerror or e}") from e
    try:
        _check(os.fstat(fd), path, what, max_bytes)
    except BaseException:
        os.close(fd)
        raise
    return os.fdopen(fd, "rb")


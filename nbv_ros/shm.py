"""Removing the Fast DDS shared-memory segments that processes killed without cleaning up left.

Each Fast DDS participant on a host makes a segment ``/dev/shm/fastrtps_<16 hex>`` (0.5 MB by
default; 17 MB with the cell's profile, config/fastdds.xml) and holds an exclusive ``flock``
on its lock file ``fastrtps_<16 hex>_el`` for as long as it lives; it removes both when it
ends cleanly. A process ended by kill -9 leaves both behind, and a crash-and-respawn loop fills
``/dev/shm`` (we counted 78 such segments, 350 MB, after a day of tests here).

A lock file that can be locked is nobody's: its owner died (the kernel releases an flock with
its holder). Only then are the segment and its lock file removed, and only files of this user.
The ``fastrtps_port<N>`` files are left alone: one per port number, reused by the next
participant on that port (a few kB each), and shared by the live writers to that port.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import errno
import fcntl
import os
from pathlib import Path
import re
import time

SHM_DIR = Path('/dev/shm')
# [s] A lock file younger than this is left alone: a participant starting beside us creates its
# lock file and locks it a moment later, and one we locked in between would fail to start.
MIN_AGE = 10.0
_LOCK = re.compile(r'^fastrtps_([0-9a-f]{16})_el$')


@dataclass
class Cleanup:
    """What :func:`remove_stale_segments` did: the segments removed (names), their bytes, and
    those it left (live, another user's, or not removable) with the reason.
    """

    removed: list[str] = field(default_factory=list)
    freed_bytes: int = 0
    kept: dict[str, str] = field(default_factory=dict)


def remove_stale_segments(shm_dir: Path | str = SHM_DIR, min_age: float = MIN_AGE) -> Cleanup:
    """Remove the Fast DDS segments in ``shm_dir`` whose owning process is dead.

    A segment counts as dead when its ``_el`` lock file exists, belongs to this user, is at
    least ``min_age`` [s] old, and an exclusive non-blocking ``flock`` on it succeeds. The
    lock is held while the two files are removed.
    """
    shm_dir = Path(shm_dir)
    out = Cleanup()
    uid = os.geteuid()
    try:
        names = sorted(os.listdir(shm_dir))
    except OSError:
        return out
    for name in names:
        match = _LOCK.match(name)
        if match is None:
            continue
        segment = f'fastrtps_{match.group(1)}'
        lock_path = shm_dir / name
        try:
            fd = os.open(lock_path, os.O_RDONLY | os.O_NOFOLLOW)
        except OSError as err:
            out.kept[segment] = f'lock file not readable: {os.strerror(err.errno)}'
            continue
        try:
            st = os.fstat(fd)
            if st.st_uid != uid:
                out.kept[segment] = "another user's"
                continue
            if time.time() - st.st_mtime < min_age:
                out.kept[segment] = f'younger than {min_age:g} s'
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                    out.kept[segment] = 'live: its lock is held'
                else:
                    out.kept[segment] = f'lock failed: {os.strerror(err.errno)}'
                continue
            size = _remove_segment(shm_dir / segment, uid, out, segment)
            if size is None:
                continue
            try:
                lock_path.unlink()
            except FileNotFoundError:
                pass
            out.removed.append(segment)
            out.freed_bytes += size
        finally:
            os.close(fd)   # releases the flock
    return out


def _remove_segment(path: Path, uid: int, out: Cleanup, segment: str) -> int | None:
    """Unlink a dead segment of ``uid``; its size [bytes] (0 when it is already gone), or None
    when it is kept (reason in ``out.kept``).
    """
    try:
        st = path.lstat()
    except FileNotFoundError:
        return 0
    if st.st_uid != uid:
        out.kept[segment] = "segment is another user's"
        return None
    try:
        path.unlink()
    except OSError as err:
        out.kept[segment] = f'not removable: {os.strerror(err.errno)}'
        return None
    return st.st_size

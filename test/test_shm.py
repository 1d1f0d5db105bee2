"""Stale Fast DDS shared-memory segments: a dead owner's are removed, a live one's, another
user's, a young one's and the port files never; on real participants, one killed with kill -9
and one alive.
"""
import os
from pathlib import Path
import subprocess
import sys
import time

from conftest import wait_for
import pytest

from nbv_ros.shm import remove_stale_segments

DEAD, LIVE, YOUNG, ALONE, OTHER = ('fastrtps_' + c * 16 for c in 'abcde')


def _age(path: Path, seconds: float = 60.0) -> None:
    t = time.time() - seconds
    os.utime(path, (t, t))


def _segment(shm: Path, name: str, size: int, age: float | None = 60.0) -> None:
    (shm / name).write_bytes(b'\0' * size)
    (shm / f'{name}_el').write_bytes(b'')
    if age is not None:
        _age(shm / f'{name}_el', age)


def test_only_a_dead_owners_segment_goes(tmp_path):
    shm = tmp_path
    _segment(shm, DEAD, 4096)
    _segment(shm, LIVE, 1000)
    _segment(shm, YOUNG, 10, age=None)
    (shm / ALONE).write_bytes(b'\0' * 10)            # no lock file: not ours to judge
    for port in ('fastrtps_port7411', 'fastrtps_port7411_el', 'sem.fastrtps_port7411_mutex'):
        (shm / port).write_bytes(b'')
        _age(shm / port)
    # Another process holds the live segment's lock, as its Fast DDS participant does.
    holder = subprocess.Popen(
        [sys.executable, '-c', 'import fcntl, os, sys; fd = os.open(sys.argv[1], os.O_RDONLY); '
         'fcntl.flock(fd, fcntl.LOCK_EX); print("locked", flush=True); sys.stdin.read()',
         str(shm / f'{LIVE}_el')], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == 'locked'
        result = remove_stale_segments(shm)
    finally:
        holder.stdin.close()
        holder.wait(timeout=10)
    assert result.removed == [DEAD] and result.freed_bytes == 4096
    assert result.kept == {LIVE: 'live: its lock is held', YOUNG: 'younger than 10 s'}
    left = sorted(p.name for p in shm.iterdir())
    assert left == sorted([LIVE, f'{LIVE}_el', YOUNG, f'{YOUNG}_el', ALONE,
                           'fastrtps_port7411', 'fastrtps_port7411_el',
                           'sem.fastrtps_port7411_mutex'])
    # The holder is gone now: its segment is dead, and goes on the next start.
    again = remove_stale_segments(shm)
    assert again.removed == [LIVE] and again.freed_bytes == 1000


def test_a_lock_file_that_is_a_link_or_another_users_is_left(tmp_path):
    shm = tmp_path
    target = tmp_path / 'elsewhere'
    target.write_bytes(b'')
    (shm / DEAD).write_bytes(b'\0')
    os.symlink(target, shm / f'{DEAD}_el')
    result = remove_stale_segments(shm)
    assert result.removed == [] and DEAD in result.kept and (shm / DEAD).exists()
    if os.geteuid() != 0:
        pytest.skip('changing a file to another user needs root')
    _segment(shm, OTHER, 10)
    os.chown(shm / f'{OTHER}_el', 65534, 65534)
    result = remove_stale_segments(shm)
    assert result.kept[OTHER] == "another user's" and (shm / OTHER).exists()


PARTICIPANT = """
import sys, time, rclpy
rclpy.init()
node = rclpy.create_node('shm_participant')
print('up', flush=True)
sys.stdin.read()
"""


def _locks() -> set[str]:
    return {p.name[:-3] for p in Path('/dev/shm').glob('fastrtps_*_el')
            if 'port' not in p.name}


@pytest.mark.skipif(not Path('/dev/shm').is_dir(), reason='no /dev/shm')
def test_a_killed_participants_segment_goes_and_a_live_ones_stays(ros_env):
    env = dict(ros_env, NBV_DDS_PROFILE='off')   # Fast DDS's defaults: shared memory on
    procs = []

    def start() -> tuple[subprocess.Popen, set[str]]:
        before = _locks()
        proc = subprocess.Popen([sys.executable, '-c', PARTICIPANT], env=env,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        procs.append(proc)
        assert proc.stdout.readline().strip() == 'up'
        return proc, wait_for(lambda: _locks() - before, 20, what='its segments')

    try:
        killed, killed_segments = start()
        killed.kill()
        killed.wait(timeout=10)
        assert killed_segments <= _locks()         # kill -9 leaves them behind
        live, live_segments = start()
        result = remove_stale_segments(min_age=0.0)
        assert killed_segments <= set(result.removed)
        assert not killed_segments & _locks()
        assert live_segments <= _locks() and not live_segments & set(result.removed)
        assert all(result.kept[s] == 'live: its lock is held' for s in live_segments)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=10)
    remove_stale_segments(min_age=0.0)   # what this test's own kills left

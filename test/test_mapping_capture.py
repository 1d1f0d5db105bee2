"""The mapping node's ROS-free bookkeeping: pose pairing, settling, map file names."""
from pathlib import Path

import numpy as np
import pytest

from nbv_mapping.capture import CaptureRequest, PoseHistory, map_path
from nbv_mapping.geometry import look_at

MS = 1_000_000


def pose(x: float = 0.0) -> np.ndarray:
    return look_at([0.5 + x, 0.0, 0.5], [0.0, 0.0, 0.0])


def test_nearest_pose_within_tolerance():
    h = PoseHistory(keep=2.0)
    for t in (0, 33, 66, 100):
        h.add(t * MS, pose(t * 1e-3))
    stamp, T = h.nearest(70 * MS, 10 * MS)
    assert stamp == 66 * MS and np.allclose(T, pose(0.066))
    assert h.nearest(50 * MS, 10 * MS) is None          # 16 ms from either neighbour
    assert h.nearest(110 * MS, 10 * MS)[0] == 100 * MS


def test_out_of_order_poses_and_the_horizon():
    h = PoseHistory(keep=0.1)
    h.add(200 * MS, pose())
    h.add(150 * MS, pose())
    h.add(50 * MS, pose())          # older than the horizon of the newest: dropped
    assert len(h) == 2 and h.newest_stamp == 200 * MS
    assert h.nearest(152 * MS, 5 * MS)[0] == 150 * MS


def test_settled_needs_the_whole_settle_time_within_tolerance():
    h = PoseHistory(keep=5.0)
    for t in range(0, 1000, 33):    # moving in x by 1 cm per step, then standing
        h.add(t * MS, pose(0.01 * min(t, 500) / 33))
    target = pose(0.01 * 500 / 33)
    assert not h.settled(600 * MS, target, 200 * MS, 0.005, np.radians(1))   # 100 ms in
    assert h.settled(990 * MS, target, 200 * MS, 0.005, np.radians(1))
    assert h.settled(600 * MS, target, 0, 0.005, np.radians(1))             # no settle time


def test_settled_waits_when_the_history_is_short():
    h = PoseHistory(keep=5.0)
    h.add(0, pose())
    h.add(50 * MS, pose())
    assert not h.settled(50 * MS, pose(), 200 * MS, 0.005, 0.02)


def test_capture_request_bookkeeping():
    r = CaptureRequest(('left', 'right'), after_ns=5, deadline=1.0)
    assert r.waiting == ['left', 'right'] and not r.done
    r.fused.append('right')
    assert r.waiting == ['left']
    r.fused.append('left')
    assert r.done


def test_map_path_accepts_plain_names(tmp_path):
    assert map_path(tmp_path, 'scene1') == (tmp_path / 'scene1.npz').resolve()
    assert map_path(tmp_path, 'a.b.ply') == (tmp_path / 'a.b.ply').resolve()
    assert map_path(tmp_path, 'octo.BT').suffix == '.BT'


@pytest.mark.parametrize('name', ['', '  ', '../x', 'a/b', 'a\\b', '/etc/passwd', '..', 'x..y',
                                  '.hidden', 'map.txt', 'nul\0byte'])
def test_map_path_refuses(tmp_path, name):
    with pytest.raises(ValueError):
        map_path(tmp_path, name)


def test_map_path_refuses_a_link_out_of_the_folder(tmp_path):
    (tmp_path / 'maps').mkdir()
    (tmp_path / 'maps' / 'out.npz').symlink_to(tmp_path / 'elsewhere.npz')
    with pytest.raises(ValueError, match='outside'):
        map_path(tmp_path / 'maps', 'out.npz')
    assert isinstance(map_path(tmp_path / 'maps', 'in.npz'), Path)

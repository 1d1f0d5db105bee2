"""Candidate view sets: generated over an arm's reach, or explicit from the configuration."""
import math

import numpy as np
import pytest

from nbv_config.cell import CellConfig
from nbv_mapping.geometry import pose_to_matrix
from nbv_planner.candidates import (
    as_candidate_array,
    cell_candidates,
    explicit_candidates,
    generate_candidates,
    spacing,
)

BASE = (0.0, 0.75, 0.0)


def test_generated_poses_lie_in_the_reach_and_look_at_the_target():
    target = np.array([0.05, -0.02, 0.0])
    poses = generate_candidates(BASE, 0.85, 10, target, seed=3, min_reach=0.5)
    assert poses.shape == (10, 4, 4)
    for T in poses:
        R, p = T[:3, :3], T[:3, 3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        offset = p - target
        r = np.linalg.norm(offset)
        assert 0.5 - 1e-9 <= r <= 0.85 + 1e-9
        # The optical axis (z) passes through the target.
        np.testing.assert_allclose(R[:, 2], -offset / r, atol=1e-12)
        # On the arm's side: azimuth within 45 degrees of the direction to the base (+y);
        # elevation within 15..60 degrees.
        azimuth = math.degrees(math.atan2(offset[1], offset[0]))
        assert abs(azimuth - 90.0) <= 45.0 + 1e-6
        elevation = math.degrees(math.asin(offset[2] / r))
        assert 15.0 - 1e-6 <= elevation <= 60.0 + 1e-6
        # Image y (down) points below the horizon: the table is at the bottom of the image.
        assert R[2, 1] < 0


def test_generated_poses_are_spread_and_deterministic():
    a = generate_candidates(BASE, 0.85, 10, (0, 0, 0), seed=1, min_reach=0.5)
    b = generate_candidates(BASE, 0.85, 10, (0, 0, 0), seed=1, min_reach=0.5)
    np.testing.assert_array_equal(a, b)
    c = generate_candidates(BASE, 0.85, 10, (0, 0, 0), seed=2, min_reach=0.5)
    assert not np.allclose(a, c)
    gaps = spacing(a[:, :3, 3])
    # Roughly uniform: no two poses close together, nearest-neighbour gaps within a factor 2.
    assert gaps.min() > 0.1
    assert gaps.max() < 2.0 * gaps.min()


def test_keep_out_box_and_argument_checks():
    poses = generate_candidates(BASE, 0.85, 8, (0, 0, 0), seed=0, min_reach=0.5,
                                keep_out_min=(-0.5, -0.5, 0.0), keep_out_max=(0.5, 0.5, 0.5))
    p = poses[:, :3, 3]
    assert not np.any(np.all((p >= [-0.5, -0.5, 0.0]) & (p <= [0.5, 0.5, 0.5]), axis=1))
    with pytest.raises(ValueError, match='min_reach'):
        generate_candidates(BASE, 0.4, 5, (0, 0, 0), min_reach=0.5)
    with pytest.raises(ValueError, match='count'):
        generate_candidates(BASE, 0.85, 0, (0, 0, 0))
    with pytest.raises(ValueError, match='above the target'):
        generate_candidates((0, 0, 1.0), 0.85, 5, (0, 0, 0))
    with pytest.raises(ValueError, match='keep_out'):
        generate_candidates(BASE, 0.85, 5, (0, 0, 0), keep_out_min=(0, 0, 0))


def test_explicit_candidates_accept_the_config_forms():
    T = pose_to_matrix([0.1, 0.6, 0.4], [0.0, 0.0, 0.0, 1.0])
    out = explicit_candidates([
        T,
        [0.1, 0.6, 0.4, 0.0, 0.0, 0.0, 1.0],
        {'position': [0.1, 0.6, 0.4], 'orientation': [0.0, 0.0, 0.0, 1.0]},
        {'position': [0.0, 0.6, 0.4], 'look_at': [0.0, 0.0, 0.0]},
    ])
    assert out.shape == (4, 4, 4)
    np.testing.assert_allclose(out[0], T)
    np.testing.assert_allclose(out[1], T)
    np.testing.assert_allclose(out[2], T)
    np.testing.assert_allclose(out[3][:3, 2], [0.0, -0.6, -0.4] / np.hypot(0.6, 0.4))
    with pytest.raises(ValueError, match='candidate pose 0'):
        explicit_candidates([[1, 2, 3]])
    with pytest.raises(ValueError, match='at least one'):
        explicit_candidates([])
    with pytest.raises(ValueError, match='rotation'):
        explicit_candidates([np.diag([1.0, 1.0, -1.0, 1.0])])
    with pytest.raises(ValueError):
        as_candidate_array(np.zeros((0, 4, 4)))


@pytest.mark.parametrize('config', ['cell.yaml', 'cell_shell.yaml'])
def test_cell_candidates_of_the_shipped_cells(config):
    # The cell's candidates as every caller takes them (planner, scene bags, dispatcher):
    # reachable ones on the kinematic default cell, the shell generator's on the shell cell.
    from nbv_config.cell import config_file
    from nbv_kinematics.cell import cell_candidate_sets

    cell = CellConfig.from_yaml(config_file(config))
    sets = cell_candidate_sets(cell)
    assert tuple(sets) == cell.arm_names
    if config == 'cell_shell.yaml':
        shell = cell_candidates(cell)
        for name in sets:
            np.testing.assert_array_equal(sets[name], shell[name])
    for arm in cell.arms:
        poses = sets[arm.name]
        assert poses.shape == (cell.candidate_count, 4, 4)
        # Each arm's candidates stand on its own side of the table.
        side = np.sign(arm.base[1])
        assert np.all(np.sign(poses[:, 1, 3]) == side)
    again = cell_candidate_sets(cell)
    for name in sets:
        np.testing.assert_array_equal(sets[name], again[name])


# The cases below were written against mutmut's survivors (docs/testing.md, Survivors).

def test_the_samples_fill_the_reach_region(monkeypatch):
    # The feasible samples the poses are chosen from (caught on their way to _spread): uniform
    # in the region's volume, so they reach its every bound, and off-origin targets keep the
    # region on the arm's side (the direction from the target to the base).
    from nbv_planner import candidates

    caught = []

    def spread(pts, count):
        caught.append(pts.copy())
        return pts[:count]

    monkeypatch.setattr(candidates, '_spread', spread)
    target = np.array([0.5, 0.0, 0.1])
    generate_candidates(BASE, 0.85, 5, target, seed=4, min_reach=0.5, samples=6000,
                        elevation_deg=(10.0, 70.0), azimuth_range_deg=30.0)
    (pts,) = caught
    assert pts.shape == (6000, 3)
    off = pts - target
    r = np.linalg.norm(off, axis=1)
    heading = math.degrees(math.atan2(0.75, -0.5))
    az = np.degrees(np.arctan2(off[:, 1], off[:, 0])) - heading
    el = np.degrees(np.arcsin(off[:, 2] / r))
    for values, lo, hi in ((r, 0.5, 0.85), (az, -30.0, 30.0), (el, 10.0, 70.0)):
        assert lo - 1e-9 <= values.min() and values.max() <= hi + 1e-9
        # 6000 samples come within 1 % of the range of each bound
        assert values.min() < lo + 0.01 * (hi - lo) and values.max() > hi - 0.01 * (hi - lo)
    # Uniform in volume: half of the samples lie beyond the radius that halves r^3's range.
    r_half = np.cbrt((0.5 ** 3 + 0.85 ** 3) / 2)
    assert abs(np.mean(r > r_half) - 0.5) < 0.03
    # Uniform in sin(elevation), likewise.
    s_half = (math.sin(math.radians(10.0)) + math.sin(math.radians(70.0))) / 2
    assert abs(np.mean(np.sin(np.radians(el)) > s_half) - 0.5) < 0.03
    # The default number of samples, and the samples asked for.
    caught.clear()
    generate_candidates(BASE, 0.85, 30, target, min_reach=0.5)
    assert len(caught[-1]) == 200 * 30
    generate_candidates(BASE, 0.85, 3, target, min_reach=0.5)
    assert len(caught[-1]) == 4000
    generate_candidates(BASE, 0.85, 3, target, min_reach=0.5, samples=3)
    assert len(caught[-1]) == 3


def test_the_argument_bounds_are_where_the_docstring_puts_them():
    def gen(count=3, **kw):
        return generate_candidates(BASE, kw.pop('reach', 0.85), count, (0, 0, 0),
                                   **{'min_reach': 0.5, **kw})

    assert gen(count=1).shape == (1, 4, 4)
    assert gen(azimuth_range_deg=180.0).shape == (3, 4, 4)
    assert gen(azimuth_range_deg=0.5).shape == (3, 4, 4)
    assert gen(elevation_deg=(0.0, 30.0)).shape == (3, 4, 4)
    assert gen(samples=3).shape == (3, 4, 4)
    np.testing.assert_array_equal(gen(), gen(seed=0))      # the default seed is 0
    for kw, words in [
            ({'min_reach': 0.85}, 'need 0 < min_reach < reach [m], got 0.85, 0.85'),
            ({'min_reach': 0.0}, 'need 0 < min_reach < reach [m], got 0.0, 0.85'),
            ({'reach': math.inf}, 'need 0 < min_reach < reach'),
            ({'count': 0}, 'count must be at least 1, got 0'),
            ({'azimuth_range_deg': 0.0}, 'azimuth_range_deg must lie in (0, 180], got 0.0'),
            ({'azimuth_range_deg': 180.5}, 'azimuth_range_deg must lie in (0, 180], got 180.5'),
            ({'elevation_deg': (30.0, 30.0)},
             'elevation_deg must be (low, high) within [0, 90), got (30.0, 30.0)'),
            ({'elevation_deg': (15.0, 90.0)}, 'within [0, 90), got (15.0, 90.0)'),
            ({'elevation_deg': (15.0, 100.0)}, 'within [0, 90), got (15.0, 100.0)'),
            ({'elevation_deg': (-5.0, 30.0)}, 'within [0, 90), got (-5.0, 30.0)'),
            ({'samples': 2}, 'samples must be at least count=3, got 2'),
            ({'keep_out_max': (1, 1, 1)}, 'give both keep_out_min and keep_out_max, or neither'),
            ({'keep_out_min': (-2, -2, -2), 'keep_out_max': (2, 2, 2)},
             'the reach region holds 0 feasible samples, fewer than count=3: check reach, '
             'min_reach, the elevation range and the keep-out box'),
            ({'keep_out_min': (0, 0), 'keep_out_max': (2, 2, 2)},
             'keep_out_min must be 3 finite numbers, got (0, 0)'),
            ({'keep_out_min': (0, 0, 0), 'keep_out_max': (2, np.nan, 2)},
             'keep_out_max must be 3 finite numbers')]:
        with pytest.raises(ValueError) as err:
            gen(**kw)
        assert words in str(err.value), (kw, str(err.value))
    with pytest.raises(ValueError, match=r'^target must be 3 finite numbers, got \(0, 0\)$'):
        generate_candidates(BASE, 0.85, 3, (0, 0))
    with pytest.raises(ValueError, match=r'^base must be 3 finite numbers'):
        generate_candidates((0, 1), 0.85, 3, (0, 0, 0))
    with pytest.raises(ValueError, match='^the arm base must not stand straight above the '
                                         'target$'):
        generate_candidates((0.2, 0.1, 1.0), 0.85, 3, (0.2, 0.1, 0.0))


def test_each_refused_candidate_entry_says_why():
    rot = pose_to_matrix([0.1, 0.6, 0.4], [0.0, 0.0, 0.0, 1.0])
    nan = rot.copy()
    nan[0, 3] = np.nan
    lifted = rot.copy()
    lifted[3, 2] = 0.1
    scaled = rot.copy()
    scaled[:3, :3] *= 1.1
    for entry, words in [
            ({'orientation': [0, 0, 0, 1]},
             'candidate pose 1: a pose mapping needs "position", got keys [\'orientation\']'),
            ({'position': [0, 0]},
             'candidate pose 1: position must be 3 finite numbers, got [0, 0]'),
            ({'position': [0, 0, 1], 'look_at': [0, 0]},
             'candidate pose 1: look_at must be 3 finite numbers, got [0, 0]'),
            ({'position': [0, 0, 1]},
             'candidate pose 1: a pose mapping needs "orientation" or "look_at"'),
            (nan, 'candidate pose 1: a 4x4 pose must be finite with last row 0 0 0 1'),
            (lifted, 'candidate pose 1: a 4x4 pose must be finite with last row 0 0 0 1'),
            (scaled, 'candidate pose 1: the 4x4 pose does not hold a rotation'),
            (np.diag([1.0, 1.0, -1.0, 1.0]), 'candidate pose 1: the 4x4 pose does not hold a '
                                             'rotation'),
            ([1, 2, 3], 'candidate pose 1: expected a 4x4 matrix, 7 numbers or a mapping, got '
                        'shape (3,)')]:
        with pytest.raises(ValueError) as err:
            explicit_candidates([rot, entry])
        assert str(err.value) == words
    with pytest.raises(ValueError, match='^an explicit candidate list needs at least one pose$'):
        explicit_candidates([])
    # Rotations as they come out of floating point (determinants a rounding off 1) are kept.
    rng = np.random.default_rng(2)
    poses = [pose_to_matrix(rng.normal(size=3), rng.normal(size=4)) for _ in range(50)]
    assert any(np.linalg.det(T[:3, :3]) < 1.0 for T in poses)
    np.testing.assert_array_equal(explicit_candidates(poses), np.stack(poses))
    for bad, words in [(np.zeros((0, 4, 4)), 'a candidate set is (k, 4, 4) with k >= 1, got '
                                             'shape (0, 4, 4)'),
                       (np.zeros((4, 4)), 'got shape (4, 4)'),
                       (np.zeros((2, 3, 4)), 'got shape (2, 3, 4)'),
                       (np.full((1, 4, 4), np.nan), 'candidate poses must be finite')]:
        with pytest.raises(ValueError) as err:
            as_candidate_array(bad)
        assert words in str(err.value)
    with pytest.raises(ValueError, match='^spacing needs at least two positions$'):
        spacing([[0.0, 0.0, 0.0]])
    np.testing.assert_allclose(spacing([[0, 0, 0], [3, 4, 0]]), [5.0, 5.0])


def test_cell_candidates_keep_explicit_poses_and_follow_the_seed():
    import dataclasses

    cell = CellConfig.default()
    given = np.stack([np.eye(4), pose_to_matrix([0.1, 0.2, 0.3], [0.0, 0.0, 0.0, 1.0])])
    left, right = cell.arms
    mixed = dataclasses.replace(cell, arms=(dataclasses.replace(left, candidate_poses=given),
                                            right))
    sets = cell_candidates(mixed, seed=3)
    np.testing.assert_array_equal(sets[left.name], given)     # kept as given
    # The seed argument decides the generated sets; None is the cell's own seed.
    default = cell_candidates(cell)
    np.testing.assert_array_equal(cell_candidates(cell, seed=cell.candidate_seed)[right.name],
                                  default[right.name])
    other = cell_candidates(cell, seed=cell.candidate_seed + 1)
    assert not np.array_equal(other[right.name], default[right.name])
    np.testing.assert_array_equal(sets[right.name], cell_candidates(cell, seed=3)[right.name])

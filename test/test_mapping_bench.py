"""`nbv bench mapping --json`: the keys outside checks read, with sane values (2 frames);
OctoMap's discretized mode beside its default; a smaller grid by --resolution and --workspace.
"""
import json
from pathlib import Path
import subprocess
import sys

import pytest

pytest.importorskip('octomap')

KEYS = ('ours_ms_per_frame', 'octomap_ms_per_frame', 'speedup', 'label_agreement',
        'occupied_overlap_of_octomap', 'occupied_overlap_of_ours', 'grid_bytes', 'frames',
        'resolution', 'octomap_discretized_ms_per_frame', 'speedup_vs_discretized',
        'octomap_fastest_mode', 'speedup_vs_fastest', 'discretized_label_agreement',
        'discretized_occupied_overlap_of_octomap', 'discretized_occupied_overlap_of_ours')


def test_bench_mapping_json():
    nbv = Path(sys.executable).parent / 'nbv'
    out = subprocess.run([str(nbv), 'bench', 'mapping', '--frames', '2', '--repeats', '1',
                          '--json'], capture_output=True, text=True, timeout=240, check=True)
    r = json.loads(out.stdout)
    for key in KEYS:
        assert key in r, key
    assert r['frames'] == 2 and r['resolution'] == 0.01
    assert r['grid_bytes'] == 100 * 100 * 50 * 4
    assert r['speedup'] == pytest.approx(r['octomap_ms_per_frame'] / r['ours_ms_per_frame'])
    assert r['speedup'] > 10
    assert r['label_agreement'] >= 0.97
    assert r['occupied_overlap_of_octomap'] >= 0.92 and r['occupied_overlap_of_ours'] >= 0.92
    assert [v[0] for v in r['views']] == ['left', 'right']
    assert r['speedup_vs_discretized'] == pytest.approx(
        r['octomap_discretized_ms_per_frame'] / r['ours_ms_per_frame'])
    fastest = min(r['octomap_ms_per_frame'], r['octomap_discretized_ms_per_frame'])
    assert r['speedup_vs_fastest'] == pytest.approx(fastest / r['ours_ms_per_frame'])
    assert r['octomap_fastest_mode'] == (
        'discretized' if r['octomap_discretized_ms_per_frame'] < r['octomap_ms_per_frame']
        else 'default')
    assert r['discretized_occupied_overlap_of_octomap'] >= 0.92
    assert r['discretized_label_agreement'] >= 0.9
    assert r['grid_shape'] == [50, 100, 100]


def test_bench_mapping_grid_by_resolution_and_workspace():
    nbv = Path(sys.executable).parent / 'nbv'
    out = subprocess.run([str(nbv), 'bench', 'mapping', '--frames', '2', '--repeats', '1',
                          '--resolution', '0.02', '--workspace', '-0.5,-0.5,0,0.5,0.5,0.25',
                          '--json'], capture_output=True, text=True, timeout=240, check=True)
    r = json.loads(out.stdout)
    assert r['resolution'] == 0.02
    assert r['workspace'] == [[-0.5, -0.5, 0.0], [0.5, 0.5, 0.25]]
    assert r['grid_shape'] == [12, 50, 50]    # 0.25 m / 2 cm = 12.5: the box's whole voxels
    assert r['grid_bytes'] == 4 * r['grid_shape'][0] * 50 * 50


@pytest.mark.parametrize('text, why', [
    ('1,2,3', 'six numbers'), ('a,b,c,d,e,f', 'six numbers'), ('0,0,0,1,1,nan', 'six numbers'),
    ('0,0,0,1,0,1', 'each max must exceed its min')])
def test_a_bad_workspace_is_refused_with_its_reason(text, why):
    from nbv_tools.bench_mapping import parse_workspace
    from nbv_tools.cli import join_signed_lists

    assert join_signed_lists(['bench', 'mapping', '--workspace', '-1,-0.5,0,1,0.5,1', '--json']) \
        == ['bench', 'mapping', '--workspace=-1,-0.5,0,1,0.5,1', '--json']
    assert join_signed_lists(['--workspace', '0,0,0,1,1,1', '--frames', '-1']) == [
        '--workspace', '0,0,0,1,1,1', '--frames', '-1']

    with pytest.raises(SystemExit, match=why):
        parse_workspace(text)
    lo, hi = parse_workspace('-1,-0.5,0,1,0.5,1')
    assert lo.tolist() == [-1.0, -0.5, 0.0] and hi.tolist() == [1.0, 0.5, 1.0]

"""`nbv bench idle`: the graph's nodes measured idle and over a reconstruction (short windows
here), the JSON keys the issue names, and the table by hand.
"""
import json
import math
from pathlib import Path
import subprocess
import sys

from nbv_tools.bench_idle import GOALS, _percent, format_table
from nbv_tools.launcher import NODE_EXECUTABLES


def test_percent_of_one_core_by_hand():
    before = {'a': 1.0, 'b': 2.0, 'gone': 0.0}
    after = {'a': 1.5, 'b': 2.05}
    assert _percent(before, after, 2.0) == {'a': 25.0, 'b': 2.5}


def test_the_table_names_every_node_each_trial_and_the_goals():
    result = {'idle_seconds': 10.0, 'views': 6, 'trials': {
        'pool': {'idle_cpu_percent': {'mapping_node': 9.5, 'planner_node': 1.25},
                 'reconstruct_cpu_percent': {'executive_node': 4.0},
                 'mapping_cpu_ms_per_frame': 1.5, 'idle_frames_received': 600,
                 'reconstruct_s': 41.0},
        'rclpy': {'error': 'planner_node exited'}}}
    table = format_table(result)
    lines = table.splitlines()
    assert 'idle 10 s' in lines[0] and 'reconstruction of 6 views' in lines[0]
    assert 'idle pool' in lines[1] and 'reconstruct rclpy' in lines[1]
    rows = {line.split()[0]: line.split()[1:] for line in lines[2:2 + len(NODE_EXECUTABLES)]}
    assert set(rows) == set(NODE_EXECUTABLES)
    assert rows['mapping_node'] == ['9.5', '-', '-', '-', '10.0/-']
    assert rows['planner_node'][0] == '1.2' and rows['executive_node'][1] == '4.0'
    assert rows['executive_node'][-1] == f"{GOALS['idle']['executive_node']:.1f}/10.0"
    assert 'pool: mapping node 1.50 ms of CPU per received frame (600 frames idle); ' \
           'reconstruction 41.0 s' in table
    assert 'rclpy: failed: planner_node exited' in table


def test_bench_idle_json_measures_every_node(ros_env, tmp_path):
    import psutil

    nbv = Path(sys.executable).parent / 'nbv'
    proc = subprocess.Popen(
        [str(nbv), 'bench', 'idle', '--json', '--idle-seconds', '2', '--settle', '0',
         '--views', '1', '--no-reference'], env=ros_env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=300)
    finally:
        # The bench ends its nodes itself; if it was cut off, they are ended here.
        if proc.poll() is None:
            for child in psutil.Process(proc.pid).children(recursive=True):
                child.kill()
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-2000:] + out[-2000:]
    r = json.loads(out)
    trial = r['trials']['pool']
    assert trial.get('error') is None and list(r['trials']) == ['pool']
    for key in ('idle_cpu_percent', 'reconstruct_cpu_percent'):
        assert set(r[key]) == set(NODE_EXECUTABLES), key
        assert all(math.isfinite(v) and v >= 0 for v in r[key].values()), r[key]
        assert r[key] == trial[key]
    # Both cameras stream while idle: the mapping node received frames and did work on them.
    assert trial['idle_frames_received'] > 0 and trial['mapping_cpu_ms_per_frame'] > 0
    assert r['idle_cpu_percent']['mapping_node'] > 0
    assert trial['reconstruct_s'] > 0 and r['views'] == 1
    assert set(trial['threads']) == set(NODE_EXECUTABLES)

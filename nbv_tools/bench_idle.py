"""`nbv bench idle`: what each node of the graph costs in CPU, idle and during a reconstruction.

Starts the graph of a cell config on the stand-in (mapping_node, planner_node, executive_node,
cell_standin, each its own process, on a private domain confined to this machine), waits until
it is ready (the executive's action server up, a map published, the mapping node counting
frames) and lets it settle, then measures each node's CPU (user + system, psutil) over
``--idle-seconds`` of idle and over one ``nbv reconstruct --views N``. A percent is of one
core. The mapping node receives both cameras' streams even when idle: its CPU per received
frame (``/diagnostics``' ``frames_received``) is reported too.

The reference runs in the same command: the same trial with ``NBV_EXECUTOR=rclpy``, the planner
and the executive then spinning rclpy's own MultiThreadedExecutor instead of
:class:`nbv_ros.executors.PoolExecutor` (``--no-reference`` skips it).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
import random
import subprocess
import tempfile
import threading
import time

import yaml

from nbv_config.cell import default_config_path
from nbv_tools.launcher import NODE_EXECUTABLES, find_executable
from nbv_tools.processes import end_session

# The goals, printed beside the figures [percent of one core].
GOALS = {'idle': {'planner_node': 3.0, 'executive_node': 3.0, 'mapping_node': 10.0},
         'reconstruct': {'executive_node': 10.0}}
EXECUTORS = ('pool', 'rclpy')


def register(subparsers) -> None:
    p = subparsers.add_parser(
        'idle', help="each node's CPU, idle and during a reconstruction",
        description='Start the graph on the stand-in, let it settle, and measure each '
        "node's CPU over an idle window and over one reconstruction; the same with rclpy's "
        'MultiThreadedExecutor as the reference.')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--config', default=None, help='cell config (default: config/cell.yaml)')
    p.add_argument('--idle-seconds', type=float, default=10.0, help='idle window [s]')
    p.add_argument('--settle', type=float, default=5.0,
                   help='wait after the graph is ready, before the idle window [s]')
    p.add_argument('--views', type=int, default=6, help='views of the reconstruction (0: none)')
    p.add_argument('--no-reference', action='store_true',
                   help="skip the trial with rclpy's MultiThreadedExecutor")
    p.set_defaults(func=run)


def run(args) -> int:
    if not args.idle_seconds > 0 or args.settle < 0 or args.views < 0:
        raise SystemExit('nbv bench idle: --idle-seconds must be > 0, --settle and --views '
                         '>= 0')
    config = Path(args.config or default_config_path())
    executors = EXECUTORS[:1] if args.no_reference else EXECUTORS
    trials = {name: trial(config, name, args.idle_seconds, args.settle, args.views)
              for name in executors}
    ours = trials['pool']
    result = {'config': str(config), 'idle_seconds': args.idle_seconds, 'views': args.views,
              'idle_cpu_percent': ours.get('idle_cpu_percent'),
              'reconstruct_cpu_percent': ours.get('reconstruct_cpu_percent'),
              'goals_percent': GOALS, 'trials': trials}
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(format_table(result))
    return 0 if all(t.get('error') is None for t in trials.values()) else 1


class _GraphWatch:
    """The bench's own node on the trial's domain: the latest mapping-node diagnostics, whether
    a map came, whether the executive's action server is up.
    """

    def __init__(self, domain_id: int) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        import rclpy
        from rclpy.action import ActionClient
        from rclpy.executors import SingleThreadedExecutor

        from nbv_config import names
        from nbv_interfaces.action import Reconstruct
        from nbv_interfaces.msg import VoxelMap
        from nbv_ros.qos import LATCHED_QOS

        self.lock = threading.Lock()
        self.values: dict[str, str] = {}
        self.maps = 0
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('nbv_bench_idle', context=self.context)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.node.create_subscription(VoxelMap, names.MAP_TOPIC, self._on_map, LATCHED_QOS)
        self.action = ActionClient(self.node, Reconstruct, names.RECONSTRUCT_ACTION)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_diag(self, msg) -> None:
        for status in msg.status:
            if status.name.startswith('mapping_node'):
                with self.lock:
                    self.values = {kv.key: kv.value for kv in status.values}

    def _on_map(self, _msg) -> None:
        with self.lock:
            self.maps += 1

    def frames_received(self) -> int | None:
        with self.lock:
            value = self.values.get('frames_received')
        return None if value is None else int(value)

    def ready(self) -> bool:
        with self.lock:
            have_map = self.maps > 0
        return have_map and self.action.server_is_ready() and bool(self.frames_received())

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=2.0)
        self.thread.join(timeout=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _cpu_seconds(procs) -> dict[str, float]:
    """User + system CPU [s] of each node's process so far (psutil)."""
    out = {}
    for name, proc in procs.items():
        try:
            times = proc.cpu_times()
        except Exception:  # noqa: BLE001 -- psutil.NoSuchProcess: the node died; said below
            continue
        out[name] = times.user + times.system
    return out


def _percent(before: dict, after: dict, seconds: float) -> dict[str, float]:
    return {name: round(100.0 * (after[name] - before[name]) / seconds, 1)
            for name in before if name in after}


def trial(config: Path, executor: str, idle_seconds: float, settle: float, views: int) -> dict:
    """One trial with the planner's and the executive's ``executor`` ('pool' or 'rclpy')."""
    with tempfile.TemporaryDirectory(prefix='nbv-bench-idle-') as tmp:
        return _trial_in(Path(tmp), config, executor, idle_seconds, settle, views)


def _trial_in(work: Path, config: Path, executor: str, idle_seconds: float, settle: float,
              views: int) -> dict:
    import psutil

    doc = yaml.safe_load(config.read_text())
    doc.setdefault('mapping_node', {}).setdefault('ros__parameters', {}).update(
        {'map_dir': str(work / 'maps'), 'persist': False})
    cfg = work / 'cell.yaml'
    cfg.write_text(yaml.safe_dump(doc, sort_keys=False))
    env = dict(os.environ)
    domain = random.SystemRandom().randint(101, 200)
    env.update({'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                'PYTHONUNBUFFERED': '1'})
    env.pop('NBV_EXECUTOR', None)
    if executor == 'rclpy':
        env['NBV_EXECUTOR'] = 'rclpy'
    # The bench's own node joins the same domain, on loopback only.
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    popen: dict[str, subprocess.Popen] = {}
    watch = None
    result: dict = {'executor': executor}
    try:
        for name in NODE_EXECUTABLES:
            with open(work / f'{name}.log', 'w') as log:
                popen[name] = subprocess.Popen(
                    [find_executable(name), '--ros-args', '--params-file', str(cfg)], env=env,
                    stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                    start_new_session=True)
        procs = {name: psutil.Process(p.pid) for name, p in popen.items()}
        from nbv_ros.dds import use_cell_profile

        use_cell_profile()
        watch = _GraphWatch(domain)
        deadline = time.monotonic() + 120.0
        while not watch.ready():
            dead = [n for n, p in popen.items() if p.poll() is not None]
            if dead or time.monotonic() > deadline:
                why = (f"{', '.join(dead)} exited" if dead else
                       'not ready within 120 s (action server, map, frames)')
                return {**result, 'error': why, 'logs': _tails(work)}
            time.sleep(0.1)
        time.sleep(settle)   # a benchmark's window, not a wait on a condition
        frames0, cpu0, t0 = watch.frames_received(), _cpu_seconds(procs), time.monotonic()
        time.sleep(idle_seconds)
        frames1, cpu1, t1 = watch.frames_received(), _cpu_seconds(procs), time.monotonic()
        result['idle_cpu_percent'] = _percent(cpu0, cpu1, t1 - t0)
        frames = (frames1 or 0) - (frames0 or 0)
        result['idle_frames_received'] = frames
        if frames > 0 and 'mapping_node' in cpu1:
            result['mapping_cpu_ms_per_frame'] = round(
                1000.0 * (cpu1['mapping_node'] - cpu0['mapping_node']) / frames, 3)
        if views > 0:
            cpu0, t0 = _cpu_seconds(procs), time.monotonic()
            done = subprocess.run(
                [find_executable('nbv'), 'reconstruct', '--views', str(views), '--seed', '1',
                 '--out', str(work / 'out'), '--config', str(cfg), '--server-timeout', '60',
                 '--timeout', '300'], env=env, capture_output=True, text=True, timeout=420)
            cpu1, t1 = _cpu_seconds(procs), time.monotonic()
            result['reconstruct_s'] = round(t1 - t0, 2)
            result['reconstruct_cpu_percent'] = _percent(cpu0, cpu1, t1 - t0)
            if done.returncode != 0:
                result['error'] = 'nbv reconstruct failed: ' + (done.stdout + done.stderr)[-800:]
        dead = [n for n, p in popen.items() if p.poll() is not None]
        if dead:
            result['error'] = f"{', '.join(dead)} exited during the trial"
            result['logs'] = _tails(work)
        result['threads'] = {n: p.num_threads() for n, p in procs.items() if n not in dead}
        return result
    finally:
        if watch is not None:
            watch.close()
        for proc in popen.values():
            end_session(proc, grace=10.0)


def _tails(work: Path) -> dict[str, str]:
    return {p.stem: p.read_text(errors='replace')[-600:] for p in sorted(work.glob('*.log'))}


def format_table(result: dict) -> str:
    trials = result['trials']
    names = list(NODE_EXECUTABLES)
    head = f"{'node':<16}" + ''.join(
        f"{'idle ' + t:>14}{'reconstruct ' + t:>20}" for t in trials) + f"{'goal idle/rec':>15}"
    rows = [f"CPU of each node, percent of one core (idle {result['idle_seconds']:g} s; "
            f"reconstruction of {result['views']} views); pool = nbv_ros.executors.PoolExecutor, "
            "rclpy = rclpy's MultiThreadedExecutor", head]
    for name in names:
        line = f'{name:<16}'
        for t in trials.values():
            idle = (t.get('idle_cpu_percent') or {}).get(name)
            rec = (t.get('reconstruct_cpu_percent') or {}).get(name)
            line += f'{_fmt(idle):>14}{_fmt(rec):>20}'
        goal_i = GOALS['idle'].get(name)
        goal_r = GOALS['reconstruct'].get(name)
        line += f"{_fmt(goal_i) + '/' + _fmt(goal_r):>15}"
        rows.append(line)
    for key, t in trials.items():
        extra = []
        if 'mapping_cpu_ms_per_frame' in t:
            extra.append(f"mapping node {t['mapping_cpu_ms_per_frame']:.2f} ms of CPU per "
                         f"received frame ({t['idle_frames_received']} frames idle)")
        if 'reconstruct_s' in t:
            extra.append(f"reconstruction {t['reconstruct_s']:.1f} s")
        if t.get('error'):
            extra.append(f"failed: {t['error']}")
        rows.append(f'{key}: ' + '; '.join(extra))
    return '\n'.join(rows)


def _fmt(value) -> str:
    return '-' if value is None else f'{value:.1f}'


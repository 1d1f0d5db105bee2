"""Test harness: nodes as subprocesses on a private ROS domain, and an in-test rclpy client.

Every ROS process a test starts gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the test's
own ``ROS_DOMAIN_ID``; every process is torn down when the test ends, pass or fail, and the
session fails if any process of ours is still alive at its end.
"""
from __future__ import annotations

import collections
import contextlib
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import threading
import time
from typing import Any, Callable, Iterable

import pytest
import yaml

from nbv_tools.processes import end_session

# Before anything imports rclpy: DDS traffic of the test process itself stays on loopback, and
# its participants use the cell's transport profile as the nodes do (the test process publishes
# depth frames; the nodes it starts inherit the variable).
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
from nbv_ros.dds import use_cell_profile  # noqa: E402 -- rclpy not imported by it

use_cell_profile()

REPO = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent
_STARTED: list[subprocess.Popen] = []
_rng = random.Random(os.getpid() ^ int(time.time() * 1000))


def wait_for(predicate: Callable[[], Any], timeout: float, interval: float = 0.02,
             what: str = 'condition') -> Any:
    """Poll ``predicate`` on a steady clock until it returns a truthy value or ``timeout`` [s].

    Returns that value; raises AssertionError naming ``what`` at the deadline.
    """
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f'timed out after {timeout:g} s waiting for {what}')
        time.sleep(interval)


def wait_for_answers(futures: list, timeout: float, what: str) -> None:
    """Wait until every future of ``futures`` is done, for at most ``timeout`` [s].

    At the deadline, raises AssertionError saying how many were answered and which were not.
    """
    try:
        wait_for(lambda: all(f.done() for f in futures), timeout, what=what)
    except AssertionError:
        missing = [i for i, f in enumerate(futures) if not f.done()]
        raise AssertionError(f'timed out after {timeout:g} s waiting for {what}: '
                             f'{len(futures) - len(missing)} of {len(futures)} answered, '
                             f'none for calls {missing}') from None


# Domains a module-scoped node holds for its module's life, and the ones handed out last: a
# test drawn onto the domain of a node that still runs hears that node (a per-test client
# drawn onto the module mapping node's domain once counted its earlier fusions as its own).
_reserved_domains: set[int] = set()
_recent_domains: collections.deque = collections.deque(maxlen=40)


def free_domain_id(reserve: bool = False) -> int:
    """A random ROS domain (1..100), so that parallel runs on one machine do not meet; within
    this session never one that a module-scoped node holds (``reserve`` marks the domain so,
    for the session) nor one of the last 40 handed out.
    """
    choices = [d for d in range(1, 101)
               if d not in _reserved_domains and d not in _recent_domains]
    domain = _rng.choice(choices)
    _recent_domains.append(domain)
    if reserve:
        _reserved_domains.add(domain)
    return domain


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment for ROS processes of this test: private domain, loopback discovery."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(free_domain_id())
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    env.setdefault('NUMBA_CACHE_DIR', str(REPO / '.cache' / 'numba'))
    return env


class NodeProcess:
    """A started console script with its log; ``stop()`` is safe to call more than once."""

    def __init__(self, name: str, proc: subprocess.Popen, log_path: Path) -> None:
        self.name = name
        self.proc = proc
        self.log_path = log_path

    @property
    def pid(self) -> int:
        return self.proc.pid

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors='replace')
        except OSError:
            return ''

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGINT, wait ``timeout``, then SIGKILL the process group; the exit status."""
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(signal.SIGINT)
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                pass
        _kill_group(self.proc)
        return self.proc.returncode

    @contextlib.contextmanager
    def stalled(self):
        """SIGSTOP the process for the body of a ``with``, SIGCONT after it (also on failure).

        To its peers it is then a node stuck in a long callback or starved of CPU: what is sent
        to it piles up in its queues until it runs again.
        """
        os.kill(self.pid, signal.SIGSTOP)
        try:
            yield self
        finally:
            os.kill(self.pid, signal.SIGCONT)

    def kill9(self) -> None:
        """SIGKILL now (a crash), and reap it."""
        _kill_group(self.proc)


def _kill_group(proc: subprocess.Popen) -> None:
    # Each process runs in its own session, so the group holds it and anything it started.
    end_session(proc)


def write_params(path: Path, node_name: str, params: dict[str, Any] | None,
                 shared: dict[str, Any] | None = None) -> Path:
    """Write a parameter file with ``shared`` under ``/**`` and ``params`` under the node."""
    doc: dict[str, Any] = {}
    if shared:
        doc['/**'] = {'ros__parameters': shared}
    if params:
        doc[node_name] = {'ros__parameters': params}
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Keep each phase's report on the item, so that fixtures can tell a failed test."""
    outcome = yield
    report = outcome.get_result()
    setattr(item, f'report_{report.when}', report)


@pytest.fixture
def node_process(ros_env, tmp_path, request):
    """Factory: ``start(executable, params_files=(), params=None, args=(), name=None)``.

    Starts ``executable`` (a console script of the venv, or an argv list) with
    ``--ros-args --params-file ...`` and ``-p`` overrides, output to a log file. Every process is
    stopped at teardown, also when the test fails.
    """
    started: list[NodeProcess] = []

    def start(executable: str | list[str], params_files: Iterable[str | Path] = (),
              params: dict[str, Any] | None = None, args: Iterable[str] = (),
              ros_args: Iterable[str] = (), name: str | None = None,
              env: dict[str, str] | None = None) -> NodeProcess:
        argv = [executable] if isinstance(executable, str) else list(executable)
        if '/' not in argv[0] and (VENV_BIN / argv[0]).exists():
            argv[0] = str(VENV_BIN / argv[0])  # a console script of this venv
        label = name or Path(argv[0]).name
        argv += list(args)
        rargs = []
        for f in params_files:
            rargs += ['--params-file', str(f)]
        if params:
            pfile = write_params(tmp_path / f'{label}-{len(started)}-params.yaml', '/**', None,
                                 shared=params)
            rargs += ['--params-file', str(pfile)]
        rargs += list(ros_args)
        if rargs:
            argv += ['--ros-args', *rargs]
        log_path = tmp_path / f'{label}-{len(started)}.log'
        with open(log_path, 'wb') as log:
            proc = subprocess.Popen(argv, env=env or ros_env, stdout=log,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    start_new_session=True, cwd=str(tmp_path))
        _STARTED.append(proc)
        handle = NodeProcess(label, proc, log_path)
        started.append(handle)
        return handle

    yield start
    for handle in reversed(started):
        handle.stop()
    report = getattr(request.node, 'report_call', None)
    if report is not None and report.failed:
        # The nodes' own account of a failure, in the test's report (CI keeps nothing else).
        for handle in started:
            lines = handle.log().splitlines()
            print(f'---- {handle.name} (pid {handle.pid}), last {min(len(lines), 40)} of '
                  f'{len(lines)} log lines ----')
            print('\n'.join(line[:300] for line in lines[-40:]))


def start_mapping_node(tmp: Path, params: dict[str, Any]) -> tuple[NodeProcess, dict[str, str]]:
    """A mapping_node for a module-scoped fixture (``node_process`` serves one test): its own
    domain, ``params`` for every node, its log in ``tmp``; the caller stops it. Returns the
    node and its environment (``ROS_DOMAIN_ID`` for the test's client).
    """
    env = dict(os.environ, ROS_DOMAIN_ID=str(free_domain_id(reserve=True)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    env.setdefault('NUMBA_CACHE_DIR', str(REPO / '.cache' / 'numba'))
    pfile = write_params(tmp / 'params.yaml', '/**', None, shared=params)
    log_path = tmp / 'mapping_node.log'
    with open(log_path, 'wb') as log:
        proc = subprocess.Popen([str(VENV_BIN / 'mapping_node'), '--ros-args',
                                 '--params-file', str(pfile)], env=env, stdout=log,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, cwd=str(tmp))
    _STARTED.append(proc)
    return NodeProcess('mapping_node', proc, log_path), env


class RosClient:
    """An rclpy node in the test process, spun in a background thread, on the test's domain."""

    def __init__(self, domain_id: int) -> None:
        import rclpy

        from nbv_ros.executors import PoolExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(f'test_client_{os.getpid()}', context=self.context)
        self.executor = PoolExecutor(num_threads=4, context=self.context)
        self.executor.add_node(self.node)
        self._extra_nodes = []
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        import rclpy

        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 -- the context shut down under the spinning thread
            # Anything else is a callback of the test that raised: it ends the spinning and
            # every wait after it times out, so say so where pytest shows it on failure.
            if rclpy.ok(context=self.context):
                import traceback

                print('RosClient stopped spinning: a callback raised', file=sys.stderr)
                traceback.print_exc(file=sys.stderr)

    def call(self, client, request, timeout: float = 10.0):
        """Call a service (waiting for it first); the response, or AssertionError."""
        wait_for(lambda: client.service_is_ready(), timeout,
                 what=f'service {client.srv_name}')
        future = client.call_async(request)
        wait_for(future.done, timeout, what=f'a response from {client.srv_name}')
        return future.result()

    def add_node(self, name: str):
        """Another node in this process, spun with the client's; destroyed by ``close``."""
        import rclpy

        node = rclpy.create_node(name, context=self.context)
        self._extra_nodes.append(node)
        self.executor.add_node(node)
        return node

    def node_names(self) -> list[str]:
        return self.node.get_node_names()

    def wait_for_node(self, name: str, timeout: float = 20.0) -> None:
        wait_for(lambda: name in self.node_names(), timeout, what=f'node {name} to appear')

    def close(self) -> None:
        import rclpy

        # The spinning ends before anything is destroyed: a node destroyed under a spinning
        # executor fails the tasks still in flight on their handles ("exception was never
        # retrieved" at exit).
        self.executor.shutdown(timeout_sec=2.0)
        self._thread.join(timeout=5.0)
        for node in self._extra_nodes:
            node.destroy_node()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


class MapWatch:
    """What a test hears of the mapping node: every /nbv/map with the middleware's publication
    sequence number, the newest of them, and the latest fusion diagnostics. A test's own side
    of a cell subclasses it and calls ``MapWatch.__init__(self, node)`` (``self.lock`` guards
    all of it); ``keep_maps`` False keeps only the newest map.
    """

    def __init__(self, node, keep_maps: bool = True) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        from nbv_interfaces.msg import VoxelMap
        from nbv_ros.qos import LATCHED_QOS

        self.lock = threading.Lock()
        # (publication sequence number, map) as received; the number is the middleware's.
        self.maps: list[tuple[int, Any]] = []
        self._keep_maps = keep_maps
        self.newest = None
        self.diag: dict[str, str] = {}
        node.create_subscription(VoxelMap, '/nbv/map', self._on_map, LATCHED_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)

    def _on_map(self, msg, info) -> None:
        from nbv_ros import convert
        with self.lock:
            if self._keep_maps:
                self.maps.append((info['publication_sequence_number'], msg))
            # The middleware may hand over an earlier map late; the newest is what counts.
            if not convert.late_voxelmap(msg, self.newest):
                self.newest = msg

    def _on_diag(self, msg) -> None:
        for status in msg.status:
            if status.name == 'mapping_node: fusion':
                with self.lock:
                    self.diag = {kv.key: kv.value for kv in status.values}

    def latest_map(self):
        with self.lock:
            return self.newest

    def forget(self) -> None:
        """Drop the maps and diagnostics heard so far (before the node restarts)."""
        with self.lock:
            self.maps.clear()
            self.newest = None
            self.diag = {}

    def count(self, key: str) -> int:
        with self.lock:
            return int(self.diag.get(key, 0))


@pytest.fixture
def ros_client(ros_env):
    client = RosClient(int(ros_env['ROS_DOMAIN_ID']))
    yield client
    client.close()


def pytest_sessionstart(session):
    """Compile the numba kernels into the shared cache once, before any node starts.

    On a clean clone every node process would otherwise compile the same kernels at the same
    time on 2 cores, and their first answers would come tens of seconds late.
    """
    os.environ.setdefault('NUMBA_CACHE_DIR', str(REPO / '.cache' / 'numba'))
    from nbv_mapping.fusion import DepthIntegrator
    from nbv_planner import strategies

    DepthIntegrator(1.5).warm_up()
    strategies.warm_up()


def pytest_sessionfinish(session, exitstatus):
    """Fail the run if a process a test started is still alive (and end it)."""
    left = [p for p in _STARTED if p.poll() is None]
    for p in left:
        _kill_group(p)
    if left:
        session.exitstatus = 1
        sys.stderr.write(f"\nprocesses left running by tests (now killed): "
                         f"{', '.join(str(p.pid) for p in left)}\n")

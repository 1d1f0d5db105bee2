"""A node killed with kill -9 is noticed by the nodes and clients that depend on it, which name
it: the executive's /diagnostics and log, the planner's STALE_MAP, a goal that fails naming the
node, and the graph as `nbv reconstruct` reads it. The times are printed (the cell's profile
gives every participant a 1.5 s lease, config/fastdds.xml); they are asserted only to lie well
below Fast DDS's default 20 s lease, which would otherwise apply.

ServerWatch, the executive's bookkeeping, is checked by hand first.
"""
from __future__ import annotations

import threading
import time

from conftest import wait_for
import pytest
import yaml

from nbv_config.cell import default_config_path
from nbv_ros.server_watch import ServerWatch

pytestmark = pytest.mark.timeout(300)

NODES = ('mapping_node', 'planner_node', 'executive_node', 'cell_standin')
NOTICED_WITHIN = 10.0   # [s] half of the 20 s default lease: the profile's lease is in force


def test_server_watch_by_hand():
    w = ServerWatch(['/a', '/b'])
    assert w.update(0.0, {'/a': (), '/b': ()}) == []          # never served: missing, not gone
    assert w.status() == {'/a': 'missing', '/b': 'missing'} and w.gone('/a', 0.0) is None
    assert w.update(1.0, {'/a': ('n1',), '/b': ('n2', 'n3')}) == []
    assert w.status() == {'/a': 'n1', '/b': 'n2, n3'}
    assert w.update(2.0, {'/a': ('n1',)}) == [
        'n2, n3 is gone: /b has no server (the node died or is cut off)']
    assert w.gone('/b', 3.5) == ('n2, n3', 1.5) and w.gone('/a', 3.5) is None
    assert w.update(3.0, {'/a': ('n1',)}) == []                # still gone: said once
    assert w.status()['/b'] == 'gone (n2, n3)'
    assert w.update(4.25, {'/a': ('n1',), '/b': ('n4',)}) == [
        'n4 is back: /b has a server again after 2.2 s']
    assert w.gone('/b', 5.0) is None and w.status()['/b'] == 'n4'


class Servers:
    """The executive's 'executive_node: servers' diagnostics, as the test hears them."""

    def __init__(self, node) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self.lock = threading.Lock()
        self.values: dict[str, str] = {}
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)

    def _on_diag(self, msg) -> None:
        for status in msg.status:
            if status.name == 'executive_node: servers':
                with self.lock:
                    self.values = {kv.key: kv.value for kv in status.values}

    def get(self, service: str) -> str | None:
        with self.lock:
            return self.values.get(service)


def _config(tmp_path):
    doc = yaml.safe_load(default_config_path().read_text())
    doc['cell_standin'] = {'ros__parameters': {'travel_time': 0.3, 'start_poses': [0, 0]}}
    doc['executive_node'] = {'ros__parameters': {'node_gone_timeout': 1.0, 'plan_timeout': 30.0,
                                                 'capture_timeout': 10.0}}
    doc['mapping_node'] = {'ros__parameters': {'map_dir': str(tmp_path / 'maps')}}
    path = tmp_path / 'cell.yaml'
    path.write_text(yaml.safe_dump(doc))
    return path


def _noticed(predicate, what: str, since: float) -> float:
    wait_for(predicate, NOTICED_WITHIN + 20, what=what)
    return time.monotonic() - since


def test_each_killed_node_is_noticed_and_named(node_process, ros_client, tmp_path):
    from rclpy.action import ActionClient

    from nbv_config import names
    from nbv_interfaces.action import Reconstruct
    from nbv_interfaces.srv import PlanViews
    from nbv_planner.requests import PlanStatus

    config = _config(tmp_path)
    procs = {name: node_process(name, params_files=[config]) for name in NODES}
    servers = Servers(ros_client.node)
    for name in NODES:
        ros_client.wait_for_node(name, timeout=60)
    wait_for(lambda: servers.get(names.PLAN_SERVICE) == 'planner_node'
             and servers.get(names.CAPTURE_SERVICE) == 'mapping_node', 60,
             what="the executive's view of its servers")
    plan = ros_client.node.create_client(PlanViews, names.PLAN_SERVICE)
    times = {}

    def plan_status():
        try:
            r = ros_client.call(plan, PlanViews.Request(criterion='oa', strategy='joint'), 10)
        except AssertionError:
            return None
        return r.status

    wait_for(lambda: plan_status() == PlanStatus.OK, 60, what='a first plan')

    # The mapping node: the executive names it, the planner's map goes stale.
    procs['mapping_node'].kill9()
    t = time.monotonic()
    stale = threading.Thread(target=lambda: times.__setitem__('planner: STALE_MAP', _noticed(
        lambda: plan_status() == PlanStatus.STALE_MAP, 'STALE_MAP from the planner', t)))
    stale.start()
    times['executive: mapping_node gone'] = _noticed(
        lambda: servers.get(names.CAPTURE_SERVICE) == 'gone (mapping_node)',
        "the executive's diagnostics naming mapping_node", t)
    stale.join()

    # The planner: the executive names it; a goal then fails at its plan, naming it.
    procs['planner_node'].kill9()
    t = time.monotonic()
    times['executive: planner_node gone'] = _noticed(
        lambda: servers.get(names.PLAN_SERVICE) == 'gone (planner_node)',
        "the executive's diagnostics naming planner_node", t)
    procs['mapping_node'] = node_process('mapping_node', params_files=[config])
    wait_for(lambda: servers.get(names.CAPTURE_SERVICE) == 'mapping_node', 60,
             what='the restarted mapping node')
    action = ActionClient(ros_client.node, Reconstruct, names.RECONSTRUCT_ACTION)
    wait_for(action.server_is_ready, 30, what='the reconstruct server')
    send = action.send_goal_async(Reconstruct.Goal(views=2, criterion='oa', strategy='joint',
                                                   seed=1))
    wait_for(send.done, 20, what='goal acceptance')
    result_future = send.result().get_result_async()
    wait_for(result_future.done, 60, what='the goal to end')
    result = result_future.result().result
    assert not result.success
    assert 'plan: planner_node is gone (/nbv/plan has had no server for' \
        in result.message, result.message
    assert 'planner_node is gone' in procs['executive_node'].log()

    # The executive: its action server leaves the graph, as `nbv reconstruct` watches it.
    feedback = names.RECONSTRUCT_FEEDBACK_TOPIC
    assert ros_client.node.get_publishers_info_by_topic(feedback)
    procs['executive_node'].kill9()
    t = time.monotonic()
    times['graph: executive_node gone'] = _noticed(
        lambda: not ros_client.node.get_publishers_info_by_topic(feedback),
        "the executive's action server to leave the graph", t)

    print('\nkill -9 noticed after: ' + ', '.join(f'{k} {v:.2f} s' for k, v in times.items()))
    assert len(times) == 4 and all(v < NOTICED_WITHIN for v in times.values()), times
    for name in ('mapping_node', 'cell_standin'):
        assert procs[name].alive(), procs[name].log()[-2000:]

"""The executive: the closed reconstruction loop behind the ``/nbv/reconstruct`` action.

The first view is taken where the arms stand (or at a seeded random candidate); then T - 1
rounds of plan -> dispatch -> capture, the closed-loop greedy policy of eq. (3) of the paper:
every plan is computed on the map that holds every view so far. The planner knows the views
the map holds (``VoxelMap.view_*``) and, unless ``revisit`` is set, chooses none of them again
(PlanViews' ``allow_revisit``): the executive keeps no list of its own.

On a kinematic cell (arms with a URDF) a guard precedes every move
(:func:`~nbv_planner.move_guard.decide_moves`): each arm's straight joint-space path from its
current configuration (its joint states) to the target's is checked against the table, the
static boxes and the other arm at its current and its target configuration. A set of moves
that collides together is made one after the other when some order is free; otherwise it is
not sent, and the executive plans again without the blocked arm's pose (PlanViews'
exclusions: poses, not pairs), up to ``guard_replans`` times. Each such decision is logged
and listed in the goal's result message.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseArray
import numpy as np
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from nbv_config import names
from nbv_config.cell import ParameterError, ParamSpec
from nbv_interfaces.action import Reconstruct
from nbv_interfaces.msg import VoxelMap
from nbv_interfaces.srv import Capture, PlanViews, SaveMap
from nbv_mapping.geometry import pose_distance
from nbv_mapping.metrics import entropy, surface_coverage
from nbv_planner.criteria import CRITERIA, DEFAULT_CRITERION
from nbv_planner.joint_targets import JointTargetError
from nbv_planner.move_guard import BLOCKED, ONE_AFTER_THE_OTHER, decide_moves
from nbv_planner.requests import (
    STRATEGIES,
    WAIT_STATUSES,
    BadRequest,
    check_criterion,
    check_strategy,
)
from nbv_ros import convert
from nbv_ros.dispatch import Dispatcher, KinematicArms
from nbv_ros.node_main import main_with
from nbv_ros.params import load_parameters
from nbv_ros.qos import LATCHED_QOS, SERVICE_QOS
from nbv_ros.server_watch import ServerWatch

WATCH_PERIOD = 0.1  # [s] how often the servers of the watched services are looked up

NODE_SPECS = (
    ParamSpec('max_views', 100, 'Largest T a goal may ask for', min=1, max=10000),
    ParamSpec('default_views', 6, 'T when a goal asks for 0 views', min=1, max=10000),
    ParamSpec('default_criterion', DEFAULT_CRITERION, 'Criterion when a goal gives none',
              choices=CRITERIA),
    ParamSpec('default_strategy', 'joint', 'Strategy when a goal gives none',
              choices=STRATEGIES),
    ParamSpec('first_view', 'current', 'Where the first view is taken: where the arms stand, '
              'or at a candidate drawn with the goal seed', choices=('current', 'random')),
    ParamSpec('plan_timeout', 60.0, 'Wait for a plan [s]', min=0.1, max=3600.0),
    ParamSpec('move_timeout', 20.0, 'Wait for all arms to arrive [s]', min=0.1, max=3600.0),
    ParamSpec('capture_timeout', 10.0, 'Wait for a capture [s]', min=0.1, max=3600.0),
    ParamSpec('map_timeout', 10.0, 'Wait for the map revision a capture reported [s]',
              min=0.1, max=3600.0),
    ParamSpec('revisit', False, 'Let an arm return to a pose it has viewed; false: every '
              "view of an arm is a new pose (the paper's sequence of poses to visit): the "
              'planner excludes the views fused into the map (PlanViews allow_revisit)'),
    ParamSpec('reset_map', True, 'Start every goal from an empty map (/nbv/reset_map), as '
              'each trial of the paper does; false continues the map there is'),
    ParamSpec('save_map', True, 'Save the map through /nbv/save_map when a goal ends'),
    ParamSpec('map_name_prefix', 'reconstruction', 'Saved maps are named PREFIX-<seconds>'),
    ParamSpec('node_gone_timeout', 10.0, 'How long a step waits for a node that left the '
              'graph (its service has no server) to come back, e.g. respawned, before the '
              'goal fails naming it [s]', min=0.0, max=3600.0),
    ParamSpec('guard_replans', 5, 'On a kinematic cell: plans asked again, each without one '
              'more pose whose move would collide, before a view fails', min=0, max=100),
)


class StepFailed(RuntimeError):
    """One step of the loop failed; the message names the step and the arm.

    Attributes:
        plan_status, capture_status: the refusing service's code when a plan or a capture
            ended the goal (0, OK, otherwise), for the goal's result.
    """

    def __init__(self, message: str, plan_status: int = 0, capture_status: int = 0) -> None:
        super().__init__(message)
        self.plan_status, self.capture_status = int(plan_status), int(capture_status)


@dataclass
class _Latest:
    """Latest map and reference points, guarded by one lock (written by subscriptions)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    map_msg: VoxelMap | None = None
    late_maps: int = 0      # earlier maps delivered after a newer one, ignored
    reference: np.ndarray | None = None
    candidates: dict[str, np.ndarray] = field(default_factory=dict)
    map_waiters: list[tuple[int, Future]] = field(default_factory=list)


class ExecutiveNode(Node):
    """Serves ``/nbv/reconstruct``; calls ``/nbv/plan``, ``/nbv/capture``, ``/nbv/save_map``."""

    def __init__(self) -> None:
        super().__init__('executive_node')
        self.cell, self.params = load_parameters(self, NODE_SPECS)
        # One reentrant group: the action's execute coroutine awaits service responses and
        # arrival futures that other callbacks of this group complete, so they must be able
        # to run while it is suspended (a mutually exclusive group would deadlock).
        self._group = ReentrantCallbackGroup()
        self._latest = _Latest()
        self._busy = threading.Lock()
        self.kinematics = _cell_kinematics(self.cell)
        arms = (None if self.kinematics is None
                else KinematicArms.from_kinematics(self.kinematics, self.cell))
        self.dispatcher = Dispatcher(self, self.cell, self._group, arms)
        self._guard_notes: list[str] = []
        # SERVICE_QOS: other callers of these services must not push our answers out.
        clients = {'qos_profile': SERVICE_QOS, 'callback_group': self._group}
        self._plan = self.create_client(PlanViews, names.PLAN_SERVICE, **clients)
        self._capture = self.create_client(Capture, names.CAPTURE_SERVICE, **clients)
        self._save = self.create_client(SaveMap, names.SAVE_MAP_SERVICE, **clients)
        self._reset = self.create_client(Trigger, names.RESET_MAP_SERVICE, **clients)
        self.create_subscription(VoxelMap, names.MAP_TOPIC, self._on_map, LATCHED_QOS,
                                 callback_group=self._group)
        self.create_subscription(PointCloud2, names.REFERENCE_TOPIC, self._on_reference,
                                 LATCHED_QOS, callback_group=self._group)
        for arm in self.cell.arm_names:
            self.create_subscription(
                PoseArray, self.cell.topic('candidates', arm),
                lambda msg, arm=arm: self._on_candidates(arm, msg), LATCHED_QOS,
                callback_group=self._group)
        # The nodes behind the services, watched all the time: a node killed with kill -9 is
        # logged and shown in /diagnostics within the participant lease (1.5 s with the
        # cell's profile), and a step awaiting it fails after node_gone_timeout.
        self._watched = (self._plan, self._capture)
        self._watch = ServerWatch([c.srv_name for c in self._watched])
        self._watch_lock = threading.Lock()
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._diag_sent = 0.0
        self.create_timer(WATCH_PERIOD, self._watch_servers,
                          callback_group=MutuallyExclusiveCallbackGroup())
        self._server = ActionServer(
            self, Reconstruct, names.RECONSTRUCT_ACTION, execute_callback=self._execute,
            goal_callback=self._on_goal, cancel_callback=lambda _goal: CancelResponse.ACCEPT,
            callback_group=self._group)
        self.get_logger().info(
            f"executive ready for arms {', '.join(self.cell.arm_names)} on /nbv/reconstruct")

    # ---- the nodes it depends on ---------------------------------------------------------
    def _watch_servers(self) -> None:
        now = time.monotonic()
        servers = {c.srv_name: tuple(self._servers(c).values()) for c in self._watched}
        with self._watch_lock:
            notes = self._watch.update(now, servers)
            status = self._watch.status()
        for note in notes:
            if ' is gone' in note:
                self.get_logger().warning(note)
            else:
                self.get_logger().info(note)
        if notes or now - self._diag_sent >= 1.0:
            self._diag_sent = now
            gone = [s for s, v in status.items() if v.startswith('gone')]
            self._diag_pub.publish(DiagnosticArray(status=[DiagnosticStatus(
                level=DiagnosticStatus.WARN if gone else DiagnosticStatus.OK,
                name='executive_node: servers', hardware_id='nbv_cell',
                message=('gone: ' + ', '.join(f'{s} {status[s][5:]}' for s in gone)
                         if gone else 'ok'),
                values=[KeyValue(key=k, value=v) for k, v in status.items()])]))

    def _lost(self, client, lost: list) -> bool:
        """Whether ``client``'s (watched) service has had no server for node_gone_timeout;
        if so, (node, seconds) goes to ``lost``.
        """
        if client not in self._watched:
            return False
        with self._watch_lock:
            gone = self._watch.gone(client.srv_name, time.monotonic())
        if gone is None or gone[1] < self.params['node_gone_timeout']:
            return False
        lost.append(gone)
        return True

    @staticmethod
    def _raise_if_lost(client, lost: list, step: str) -> None:
        if lost:
            node, since = lost[0]
            raise StepFailed(f'{step}: {node} is gone ({client.srv_name} has had no server '
                             f'for {since:.1f} s)')

    # ---- subscriptions ---------------------------------------------------------------
    def _on_map(self, msg: VoxelMap) -> None:
        waiting = []
        with self._latest.lock:
            held = self._latest.map_msg
            late = convert.late_voxelmap(msg, held)
            if late:
                self._latest.late_maps += 1
                count = self._latest.late_maps
            else:
                self._latest.map_msg = msg
                waiting = [(rev, f) for rev, f in self._latest.map_waiters
                           if msg.revision >= rev]
                self._latest.map_waiters = [(rev, f) for rev, f in self._latest.map_waiters
                                            if msg.revision < rev]
        if late:
            self.get_logger().warning(
                f'ignored map revision {msg.revision}: it arrived after revision '
                f'{held.revision} ({count} late maps so far)', throttle_duration_sec=5.0)
        for _rev, f in waiting:
            if not f.done():
                f.set_result(msg)

    def _on_reference(self, msg: PointCloud2) -> None:
        try:
            points = convert.pointcloud2_to_points(msg)
        except convert.ConversionError as err:
            self.get_logger().error(f'reference points rejected: {err}')
            return
        with self._latest.lock:
            self._latest.reference = points
        self.get_logger().info(f'reference model: {len(points)} points')

    def _on_candidates(self, arm: str, msg: PoseArray) -> None:
        try:
            poses = convert.pose_array_to_matrices(msg)
        except convert.ConversionError as err:
            self.get_logger().error(f'candidates of arm {arm} rejected: {err}')
            return
        with self._latest.lock:
            self._latest.candidates[arm] = poses

    # ---- goals -----------------------------------------------------------------------
    def _on_goal(self, goal: Reconstruct.Goal) -> GoalResponse:
        views = goal.views or self.params['default_views']
        criterion = goal.criterion or self.params['default_criterion']
        strategy = goal.strategy or self.params['default_strategy']
        problems = []
        if views > self.params['max_views']:
            problems.append(f"views {views} exceeds max_views {self.params['max_views']}")
        for check, value in ((check_criterion, criterion), (check_strategy, strategy)):
            try:
                check(value)
            except BadRequest as err:
                problems.append(str(err))
        if self._busy.locked():
            problems.append('a reconstruction is already running')
        if problems:
            self.get_logger().warning(f"goal rejected: {'; '.join(problems)}")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    async def _execute(self, goal_handle) -> Reconstruct.Result:
        goal = goal_handle.request
        views = goal.views or self.params['default_views']
        criterion = goal.criterion or self.params['default_criterion']
        strategy = goal.strategy or self.params['default_strategy']
        result = Reconstruct.Result()
        if not self._busy.acquire(blocking=False):
            goal_handle.abort()
            result.message = 'a reconstruction is already running'
            return result
        try:
            self.get_logger().info(
                f'reconstruct: T={views}, criterion {criterion}, strategy {strategy}, '
                f'seed {goal.seed}')
            self._guard_notes = []
            if self.params['reset_map']:
                response = await self._call(self._reset, Trigger.Request(), 30.0, 'reset map')
                if not response.success:
                    raise StepFailed(f'reset map: {response.message}')
            done = 0
            for view in range(1, views + 1):
                if goal_handle.is_cancel_requested:
                    break
                arms, indices = await self._take_view(view, criterion, strategy, goal.seed)
                h, c = self._metrics()
                result.entropy.append(h)
                result.coverage.append(c)
                done = view
                fb = Reconstruct.Feedback(view=view, arms=arms, pose_indices=indices,
                                          entropy=h, coverage=c)
                goal_handle.publish_feedback(fb)
                self.get_logger().info(
                    f'view {view}/{views}: poses {dict(zip(arms, indices))}, '
                    f'entropy {h:.1f} bits, coverage {c:.3f}')
            result.map_path = await self._save_map()
            if goal_handle.is_cancel_requested and done < views:
                goal_handle.canceled()
                result.message = f'canceled after view {done} of {views}'
                return result
            goal_handle.succeed()
            result.success = True
            result.message = f'{done} views taken' + self._guard_summary()
            return result
        except StepFailed as err:
            self.get_logger().error(f'reconstruction failed: {err}')
            result.message = str(err) + self._guard_summary()
            result.plan_status, result.capture_status = err.plan_status, err.capture_status
            result.map_path = await self._save_map()
            goal_handle.abort()
            return result
        finally:
            self._busy.release()

    # ---- one view ----------------------------------------------------------------------
    async def _take_view(self, view: int, criterion: str, strategy: str, seed: int
                         ) -> tuple[list[str], list[int]]:
        arms = list(self.cell.arm_names)
        if view == 1:
            # The arms' drivers may have just come up: give them the move timeout to be heard.
            await self._until(lambda: all(self._known(arm) for arm in arms),
                              self.params['move_timeout'],
                              "view 1: waiting for every arm's camera pose and candidates")
        if view == 1 and self.params['first_view'] == 'current':
            indices = [self._nearest_candidate(arm) for arm in arms]
        elif view == 1:
            targets, indices = self._random_targets(arms, seed)
            decision = self._guard(view, targets)
            if decision is not None and decision.kind == BLOCKED:
                raise StepFailed(f'view 1: guard: the drawn first view is not sent, its move '
                                 f'would collide ({decision.reason})')
            await self._dispatch(view, targets, decision)
        else:
            excluded: list[tuple[str, int]] = []
            for _attempt in range(self.params['guard_replans'] + 1):
                targets, indices, arms = await self._plan_view(criterion, strategy,
                                                               seed + view, excluded)
                decision = self._guard(view, targets)
                if decision is None or decision.kind != BLOCKED:
                    break
                pose = indices[arms.index(decision.blocked_arm)]
                excluded.append((decision.blocked_arm, pose))
                self._note(f'view {view}: not sent, the move would collide '
                           f'({decision.reason}); planning again without pose {pose} of arm '
                           f'{decision.blocked_arm}')
            else:
                raise StepFailed(f'view {view}: guard: {len(excluded)} plans in a row would '
                                 f'collide (last: {decision.reason}); none was sent')
            await self._dispatch(view, targets, decision)
        await self._capture_view(view, arms)
        return arms, indices

    # ---- the guard before every move -------------------------------------------------------
    def _guard(self, view: int, targets: dict[str, np.ndarray]):
        """How the moves to ``targets`` may go (a MoveDecision), or None where nothing can be
        checked: a cell without kinematic models, or an arm whose joint state is not known.
        """
        if self.kinematics is None:
            return None
        q_now = {arm: self.dispatcher.current_joints(arm) for arm in self.cell.arm_names}
        unknown = [arm for arm, q in q_now.items() if q is None]
        if unknown:
            self.get_logger().warning(
                f"view {view}: no move checked: no joint state of arm(s) {', '.join(unknown)} "
                f"on {self.cell.topic('joint_states', unknown[0])}", throttle_duration_sec=10.0)
            return None
        try:
            commands = self.dispatcher.joint_commands(targets)
        except JointTargetError as err:
            raise StepFailed(f'view {view}: dispatch: {err}') from None
        return decide_moves(self.kinematics.check_move, q_now,
                            {arm: c.q for arm, c in commands.items()})

    async def _dispatch(self, view: int, targets: dict[str, np.ndarray], decision) -> None:
        """Send the arms to ``targets``: all at once, or one after the other as ``decision``
        says; StepFailed naming the arm that did not arrive.
        """
        if decision is not None and decision.kind == ONE_AFTER_THE_OTHER:
            self._note(f"view {view}: arms moved one after the other "
                       f"({' then '.join(decision.order)}): together {decision.reason}")
            steps = [{arm: targets[arm]} for arm in decision.order]
        else:
            steps = [targets]
        for step in steps:
            outcome = await self._await(self.dispatcher.send(step, self.params['move_timeout']),
                                        self.params['move_timeout'] + 5.0,
                                        f'view {view}: dispatch')
            if not outcome.success:
                raise StepFailed(f'view {view}: dispatch: {outcome.message}')

    def _note(self, text: str) -> None:
        self._guard_notes.append(text)
        self.get_logger().warning(f'guard: {text}')

    def _guard_summary(self) -> str:
        return ('; guard: ' + '; '.join(self._guard_notes)) if self._guard_notes else ''

    def _known(self, arm: str) -> bool:
        with self._latest.lock:
            has_candidates = len(self._latest.candidates.get(arm, ())) > 0
        return has_candidates and self.dispatcher.current_pose(arm) is not None

    def _nearest_candidate(self, arm: str) -> int:
        """Index of the candidate of ``arm`` nearest its current camera pose (-1: none known)."""
        T = self.dispatcher.current_pose(arm)
        with self._latest.lock:
            poses = self._latest.candidates.get(arm)
        if T is None:
            raise StepFailed(f'view 1: arm {arm} publishes no camera pose on '
                             f"{self.cell.topic('camera_pose', arm)}")
        if poses is None or len(poses) == 0:
            raise StepFailed(f'view 1: arm {arm} has no candidates on '
                             f"{self.cell.topic('candidates', arm)}")
        dists = [pose_distance(T, P)[0] for P in poses]
        return int(np.argmin(dists))

    def _random_targets(self, arms: list[str], seed: int):
        rng = np.random.default_rng(seed)
        targets, indices = {}, []
        for arm in arms:
            with self._latest.lock:
                poses = self._latest.candidates.get(arm)
            if poses is None or len(poses) == 0:
                raise StepFailed(f'view 1: arm {arm} has no candidates on '
                                 f"{self.cell.topic('candidates', arm)}")
            i = int(rng.integers(len(poses)))
            targets[arm] = poses[i]
            indices.append(i)
        return targets, indices

    async def _plan_view(self, criterion: str, strategy: str, seed: int,
                         excluded: list[tuple[str, int]] = ()):
        request = PlanViews.Request(criterion=criterion, strategy=strategy, arms=[],
                                    seed=seed & 0xFFFFFFFF,
                                    exclude_arms=[a for a, _ in excluded],
                                    exclude_poses=[int(p) for _, p in excluded],
                                    allow_revisit=bool(self.params['revisit']))
        with self._latest.lock:
            needed = self._latest.map_msg.revision if self._latest.map_msg else 0
        deadline = time.monotonic() + self.params['plan_timeout']
        while True:
            left = max(0.1, deadline - time.monotonic())
            response = await self._call(self._plan, request, left, 'plan')
            # The closed loop plans on the map holding every view so far: a plan on an older
            # revision, NO_MAP from a planner whose map is still on its way, STALE_MAP from one
            # that has not yet heard the mapping node (back), or NO_CANDIDATES from one whose
            # latched candidate sets are on their way (a goal sent right after the graph
            # started) is asked again until the plan timeout; any other refusal ends the goal.
            if response.success and response.map_revision >= needed:
                break
            waiting = response.success or response.status in WAIT_STATUSES
            lost: list = []
            if not response.success and waiting and self._lost(self._capture, lost):
                # STALE_MAP or NO_MAP while the mapping node is gone: say which node.
                self._raise_if_lost(self._capture, lost, f'plan ({response.message})')
            if not waiting or time.monotonic() >= deadline:
                why = (response.message if not response.success else
                       f'the planner still has map revision {response.map_revision}, not '
                       f'{needed}')
                raise StepFailed(f'plan: {why}', plan_status=response.status)
            await self._pause(0.1)
        targets = {arm: convert.pose_msg_to_matrix(p.pose)
                   for arm, p in zip(response.arms, response.poses)}
        return targets, [int(i) for i in response.pose_indices], list(response.arms)

    async def _capture_view(self, view: int, arms: list[str]) -> None:
        timeout = self.params['capture_timeout']
        response = await self._call(self._capture, Capture.Request(arms=arms, timeout=timeout),
                                    timeout + 5.0, f'view {view}: capture')
        if not response.success:
            raise StepFailed(f'view {view}: capture: {response.message}',
                             capture_status=response.status)
        # Metrics need the map that holds this view: wait for its revision to arrive.
        with self._latest.lock:
            latest = self._latest.map_msg
            if latest is not None and latest.revision >= response.map_revision:
                return
            waiter = Future()
            self._latest.map_waiters.append((response.map_revision, waiter))
        await self._await(waiter, self.params['map_timeout'],
                          f'view {view}: map revision {response.map_revision}')

    def _metrics(self) -> tuple[float, float]:
        with self._latest.lock:
            msg, reference = self._latest.map_msg, self._latest.reference
        if msg is None:
            raise StepFailed('metrics: no map received on /nbv/map')
        grid = convert.voxelmap_to_grid(msg)
        h = float(entropy(grid))
        c = -1.0 if reference is None else float(surface_coverage(grid, reference))
        return h, c

    async def _save_map(self) -> str:
        if not self.params['save_map']:
            return ''
        name = f"{self.params['map_name_prefix']}-{int(time.time())}"
        try:
            response = await self._call(self._save, SaveMap.Request(name=name), 30.0, 'save map')
        except StepFailed as err:
            self.get_logger().warning(str(err))
            return ''
        if not response.success:
            self.get_logger().warning(f'map not saved: {response.message}')
            return ''
        return response.path

    # ---- waiting without blocking the executor --------------------------------------------
    async def _call(self, client, request, timeout: float, step: str):
        """Call a service; ask again (with a fresh ``timeout`` [s]) if a new server appears.

        A server killed with our request in hand never answers; DDS drops it from the graph
        when its participant's lease runs out (1.5 s with the cell's profile). A respawned
        server shows up as a new request reader: the request goes to it. Every request we send
        is idempotent (plan, capture the next frames, reset, save), so a second copy at a live
        server does no harm. A watched service (plan, capture) left without any server for
        ``node_gone_timeout`` [s] fails the step naming the node that served it.
        """
        lost: list = []

        def ready() -> bool:
            if client.service_is_ready():
                return True
            return self._lost(client, lost)

        await self._until(ready, timeout, f'{step}: service {client.srv_name}')
        self._raise_if_lost(client, lost, step)
        servers = set(self._servers(client))
        while True:
            future = client.call_async(request)
            new: set = set()

            def settled() -> bool:
                if future.done():
                    return True
                new.update(set(self._servers(client)) - servers)
                return bool(new) or self._lost(client, lost)

            try:
                await self._until(settled, timeout, step)
            except StepFailed:
                client.remove_pending_request(future)
                raise StepFailed(f'{step}: no answer within {timeout:g} s') from None
            if future.done():
                return future.result()
            client.remove_pending_request(future)
            self._raise_if_lost(client, lost, step)
            servers |= new
            self.get_logger().warning(f'{step}: a new {client.srv_name} server appeared (a '
                                      'restart?); asking it')

    def _servers(self, client) -> dict[bytes, str]:
        """The request readers of ``client``'s service, one per server: GID -> the server's
        node name.
        """
        infos = self.get_subscriptions_info_by_topic(f'rq{client.srv_name}Request',
                                                     no_mangle=True)
        return {bytes(i.endpoint_gid): i.node_name for i in infos}

    async def _pause(self, seconds: float) -> None:
        """Yield to the executor for ``seconds`` without blocking it."""
        gate = Future()
        timer = self.create_timer(seconds, lambda: gate.done() or gate.set_result(None),
                                  callback_group=self._group)
        try:
            await gate
        finally:
            timer.cancel()
            self.destroy_timer(timer)

    async def _until(self, condition, timeout: float, step: str) -> None:
        """Await ``condition()`` becoming true, polled every 50 ms, for at most ``timeout`` [s]."""
        if condition():
            return
        ready = Future()

        def poll() -> None:
            if not ready.done() and condition():
                ready.set_result(True)

        timer = self.create_timer(0.05, poll, callback_group=self._group)
        try:
            await self._await(ready, timeout, step)
        finally:
            timer.cancel()
            self.destroy_timer(timer)

    async def _await(self, future: Future, timeout: float, step: str):
        """Await ``future`` for at most ``timeout`` [s]; StepFailed naming ``step`` after that."""
        if not future.done():
            gate = Future()

            def open_gate(_f=None) -> None:
                if not gate.done():
                    gate.set_result(None)

            future.add_done_callback(open_gate)
            timer = self.create_timer(timeout, open_gate, callback_group=self._group)
            try:
                await gate
            finally:
                timer.cancel()
                self.destroy_timer(timer)
        if not future.done():
            future.cancel()
            raise StepFailed(f'{step}: no answer within {timeout:g} s')
        return future.result()


def _cell_kinematics(cell):
    """The cell's ``nbv_kinematics.cell.CellKinematics`` when an arm has a URDF, else None."""
    if not any(getattr(a, 'urdf', '') for a in cell.arms):
        return None
    from nbv_kinematics.cell import CellKinematics
    from nbv_kinematics.model import KinematicsError

    try:
        return CellKinematics.from_cell(cell)
    except KinematicsError as err:
        raise ParameterError(str(err)) from err


def main() -> None:
    main_with(ExecutiveNode)

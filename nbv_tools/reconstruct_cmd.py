"""`nbv reconstruct`: send a Reconstruct goal, show progress, write the results.

Writes into ``--out``: ``map.npz`` (the final map, loadable with nbv_mapping.mapfile),
``map.ply`` (occupied voxels), ``metrics.csv`` (per view), ``curves.png`` (entropy and
coverage against views) and ``map.png`` (occupied voxels coloured by height, with the visited
camera poses).
"""
from __future__ import annotations

import csv
from pathlib import Path
import sys
import threading
import time

from nbv_config import names


def register(subparsers) -> None:
    p = subparsers.add_parser(
        'reconstruct', help='run the closed reconstruction loop (the /nbv/reconstruct action)',
        description='Send a Reconstruct goal to the executive of a running graph, show a '
        'progress bar with entropy and coverage per view, print a summary table and write the '
        'map, metrics.csv, curves.png and map.png into the output folder.')
    p.add_argument('--views', type=int, default=6, help='T, including the first view')
    p.add_argument('--criterion', default='',
                   help="a row of the criteria table (oa, ve, eig, proximity, ...); default: "
                   "the executive's default_criterion")
    p.add_argument('--strategy', default='joint', help='joint, independent, greedy or random')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--out', default='out/reconstruct', help='output folder')
    p.add_argument('--config', default=None, help='cell config (arms and topics); default: '
                   'config/cell.yaml')
    p.add_argument('--timeout', type=float, default=600.0,
                   help='give up after this many seconds [s]')
    p.add_argument('--server-timeout', type=float, default=30.0,
                   help='wait this long for the action server [s]')
    p.set_defaults(func=run)


def _bar(done: int, total: int, width: int = 24) -> str:
    filled = int(round(width * done / max(total, 1)))
    return '[' + '#' * filled + '-' * (width - filled) + ']'


def run(args) -> int:
    from geometry_msgs.msg import PoseArray
    import rclpy
    from rclpy.action import ActionClient
    from sensor_msgs.msg import JointState

    from nbv_config.cell import CellConfig, ParameterError, default_config_path
    from nbv_interfaces.action import Reconstruct
    from nbv_interfaces.msg import VoxelMap
    from nbv_interfaces.srv import Capture
    from nbv_mapping import mapfile
    from nbv_planner.requests import BadRequest, PlanStatus, check_criterion, check_strategy
    from nbv_ros import convert
    from nbv_ros.dds import use_cell_profile
    from nbv_ros.executors import PoolExecutor
    from nbv_ros.qos import LATCHED_QOS, POSE_QOS
    from nbv_tools.figures import plot_curves, plot_reconstruction

    try:
        cell = CellConfig.from_yaml(args.config or default_config_path())
    except ParameterError as err:
        print(f'nbv reconstruct: {err}')
        return 2
    if args.views < 1:
        print('nbv reconstruct: --views must be at least 1')
        return 2
    # The planner's own checks, so a goal the executive would reject is not sent ('' = the
    # executive's default).
    for check, value in ((check_criterion, args.criterion), (check_strategy, args.strategy)):
        try:
            if value:
                check(value)
        except BadRequest as err:
            print(f'nbv reconstruct: {err}')
            return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    use_cell_profile()
    rclpy.init()
    node = rclpy.create_node('nbv_reconstruct_client')
    latest: dict = {'map': None, 'candidates': {}, 'joints': {}}
    lock = threading.Lock()

    def on_map(msg):
        with lock:
            if not convert.late_voxelmap(msg, latest['map']):
                latest['map'] = msg

    node.create_subscription(VoxelMap, names.MAP_TOPIC, on_map, LATCHED_QOS)
    for arm in cell.arm_names:
        def on_candidates(msg, arm=arm):
            with lock:
                latest['candidates'][arm] = convert.pose_array_to_matrices(msg)
        node.create_subscription(PoseArray, cell.topic('candidates', arm), on_candidates,
                                 LATCHED_QOS)
    # Arms with a URDF file: their last joint state, to draw the arms in map.png.
    models = _arm_models(cell)
    for arm, model in models.items():
        def on_joints(msg, arm=arm, model=model):
            try:
                _, q, _ = convert.joint_state_to_arrays(msg, model.joint_names)
            except convert.ConversionError:
                return
            with lock:
                latest['joints'][arm] = q
        node.create_subscription(JointState, cell.topic('joint_states', arm), on_joints,
                                 POSE_QOS)
    latest['models'] = models
    client = ActionClient(node, Reconstruct, names.RECONSTRUCT_ACTION)
    executor = PoolExecutor(num_threads=2)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    rows: list[dict] = []
    status = 1
    try:
        if not client.wait_for_server(timeout_sec=args.server_timeout):
            print(f'nbv reconstruct: no action server on /nbv/reconstruct after '
                  f'{args.server_timeout:g} s (is the graph running? `nbv launch`)')
            return 1

        def on_feedback(fb_msg):
            fb = fb_msg.feedback
            rows.append({'view': fb.view, 'entropy': fb.entropy, 'coverage': fb.coverage,
                         **{f'pose_{a}': int(i) for a, i in zip(fb.arms, fb.pose_indices)}})
            cov = 'n/a' if fb.coverage < 0 else f'{fb.coverage * 100:5.1f} %'
            print(f'{_bar(fb.view, args.views)} view {fb.view}/{args.views}  entropy '
                  f'{fb.entropy:10.1f} bits  coverage {cov}  poses '
                  + ' '.join(f'{a}:{i}' for a, i in zip(fb.arms, fb.pose_indices)), flush=True)

        goal = Reconstruct.Goal(views=args.views, criterion=args.criterion,
                                strategy=args.strategy, seed=args.seed)
        started = time.monotonic()
        servers = _feedback_publishers(node)
        send = client.send_goal_async(goal, feedback_callback=on_feedback)
        if not _wait(send, args.timeout):
            print('nbv reconstruct: the goal was not answered')
            return 1
        handle = send.result()
        if not handle.accepted:
            print("nbv reconstruct: the goal was rejected (see the executive's log: views over "
                  'max_views, an unknown criterion or strategy, or a reconstruction already '
                  'running)')
            return 1
        result_future = handle.get_result_async()
        outcome = _wait_result(result_future, node, client, servers, args.timeout)
        if outcome == 'vanished':
            print('nbv reconstruct: the action server on /nbv/reconstruct vanished while the '
                  'goal ran (the executive died?); the goal is lost, the map keeps every view '
                  f'acknowledged so far ({len(rows)} views reported)')
            return 1
        if outcome == 'timeout':
            handle.cancel_goal_async()
            print(f'nbv reconstruct: no result after {args.timeout:g} s; canceled')
            return 1
        result = result_future.result().result
        elapsed = time.monotonic() - started
        # The final map: wait briefly for the revision that holds the last view.
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            with lock:
                if latest['map'] is not None:
                    break
            time.sleep(0.05)
        _write_outputs(out, rows, result, latest, lock, cell, args, convert, mapfile,
                       plot_curves, plot_reconstruction)
        _summary(rows, result, elapsed, out)
        hint = _hint(result, PlanStatus, Capture)
        if hint:
            print(f'hint: {hint}')
        status = 0 if result.success else 1
    finally:
        # The spinning thread ends before the node and the context go: a daemon thread still
        # inside rcl at interpreter exit aborted the process ("terminate called without an
        # active exception") after a successful run.
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=5.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return status


# What to look at when a goal failed, by the code of the plan or capture that ended it (the
# names of PlanViews' and Capture's status constants).
PLAN_HINTS = {
    'NO_MAP': 'the planner never received a map: is the mapping node running (`nbv launch`)?',
    'STALE_MAP': 'the mapping node is gone or cut off from the planner; restart it (the map '
                 'persists)',
    'NO_CANDIDATES': "an arm's candidate set never reached the planner (its /<arm>/candidates "
                     'topic, or candidate_source)',
    'BAD_REQUEST': 'the planner refused the request the executive built: do the executive and '
                   'the planner run the same cell configuration?',
    'TOO_LARGE': "the joint search is over the planner's joint_limit: use --strategy greedy or "
                 'raise joint_limit',
    'INFEASIBLE': 'every remaining view pair is forbidden or visited: fewer --views, fewer '
                  "forbidden_pairs, or the executive's revisit:=true",
    'BAD_MAP': 'the map on /nbv/map cannot be read: is a second node publishing there?',
}
CAPTURE_HINTS = {
    'UNKNOWN_ARM': 'the executive and the mapping node run different cell configurations',
    'BAD_TIMEOUT': "the executive's capture_timeout is over the mapping node's "
                   'max_capture_timeout',
    'NOT_CAPTURE_MODE': 'the mapping node runs fuse_mode:=continuous; the loop needs capture',
    'TIMEOUT': 'no usable frame in time: are the cameras publishing depth, camera_info and '
               'camera poses, and do the arms stand still at the views?',
}


def _hint(result, plan_status, capture_srv) -> str:
    """The hint for a failed goal from its codes ('' if it gives none).

    Args:
        plan_status: the PlanStatus enum; capture_srv: the Capture service type (passed in,
            as this module imports ROS and the core only when run).
    """
    if result.success:
        return ''
    if result.plan_status:
        try:
            return PLAN_HINTS.get(plan_status(result.plan_status).name, '')
        except ValueError:      # a code of a newer planner
            return ''
    codes = {getattr(capture_srv.Response, n): n for n in CAPTURE_HINTS}
    return CAPTURE_HINTS.get(codes.get(result.capture_status, ''), '')


# A server counts as vanished once it has been unreachable this long [s]: discovery may drop
# a live server for a moment, a dead one stays gone. With the cell's profile a killed
# executive leaves the graph within its 1.5 s lease, so it is noticed within 2 s.
VANISHED_AFTER = 0.3
FEEDBACK_TOPIC = names.RECONSTRUCT_FEEDBACK_TOPIC


def _feedback_publishers(node) -> set:
    """GIDs of the action servers' feedback publishers now in the graph (one per server)."""
    infos = node.get_publishers_info_by_topic(FEEDBACK_TOPIC)
    return {bytes(i.endpoint_gid) for i in infos}


def _wait_result(future, node, client, servers: set, timeout: float) -> str:
    """Wait for the result: 'done', 'timeout' after ``timeout`` [s], or 'vanished'.

    ``servers`` holds the feedback publishers present when the goal was accepted: the server
    that holds the goal is among them. A killed executive never answers; DDS drops its
    endpoints once the dead participant's lease runs out (1.5 s with the cell's profile,
    config/fastdds.xml; Fast DDS's default is 20 s). A respawned executive brings new
    endpoints but does not know the goal, so the test is that every server of the acceptance
    moment is gone, not that some server is there.
    """
    deadline = time.monotonic() + timeout
    gone_since = None
    while not future.done():
        now = time.monotonic()
        if now >= deadline:
            return 'timeout'
        present = _feedback_publishers(node)
        alive = (servers & present) if servers else client.server_is_ready()
        if alive:
            gone_since = None
        elif gone_since is None:
            gone_since = now
        elif now - gone_since >= VANISHED_AFTER:
            return 'done' if future.done() else 'vanished'
        time.sleep(0.1)
    return 'done'


def _wait(future, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not future.done() and time.monotonic() < deadline:
        time.sleep(0.02)
    return future.done()


def _write_outputs(out, rows, result, latest, lock, cell, args, convert, mapfile, plot_curves,
                   plot_reconstruction) -> None:
    arms = list(cell.arm_names)
    with open(out / 'metrics.csv', 'w', newline='') as f:
        writer = csv.writer(f)
        writer.writerow(['view', 'entropy_bits', 'coverage'] + [f'pose_{a}' for a in arms])
        for r in rows:
            writer.writerow([r['view'], f"{r['entropy']:.3f}", f"{r['coverage']:.5f}"]
                            + [r.get(f'pose_{a}', '') for a in arms])
    title = (f'{args.strategy} {(args.criterion or "default criterion").upper()}, '
             f'T = {args.views}, seed {args.seed}')
    if rows:
        plot_curves([r['entropy'] for r in rows], [r['coverage'] for r in rows],
                    out / 'curves.png', title=title)
    with lock:
        msg, candidates = latest['map'], dict(latest['candidates'])
        joints = dict(latest['joints'])
    links = {a: latest['models'][a].link_points(q) for a, q in joints.items()}
    if msg is None:
        print('nbv reconstruct: no map was received on /nbv/map; map files not written')
        return
    grid = convert.voxelmap_to_grid(msg)
    mapfile.save_map(grid, out / 'map.npz')
    mapfile.write_occupied_ply(grid, out / 'map.ply')
    visited = {a: [candidates[a][r[f'pose_{a}']] for r in rows
                   if a in candidates and 0 <= r.get(f'pose_{a}', -1) < len(candidates[a])]
               for a in arms}
    plot_reconstruction(grid, visited, out / 'map.png', title=f'reconstruction after '
                        f'{len(rows)} views ({title})', arm_links=links)


def _arm_models(cell) -> dict:
    """Arm -> ``nbv_kinematics`` model of the arms with a URDF file (for drawing); an arm whose
    model cannot be built is drawn without its links.
    """
    from nbv_kinematics.model import ArmModel, KinematicsError

    models = {}
    for arm in cell.arms:
        if getattr(arm, 'urdf', '') not in ('', 'topic'):
            try:
                models[arm.name] = ArmModel.from_arm_config(arm)
            except KinematicsError as err:
                print(f'nbv reconstruct: arm {arm.name} drawn without its links: {err}')
    return models


def _summary(rows, result, elapsed: float, out: Path) -> None:
    print()
    print(f"{'view':>4}  {'entropy [bits]':>15}  {'coverage':>9}")
    for r in rows:
        cov = '      n/a' if r['coverage'] < 0 else f"{r['coverage'] * 100:8.1f}%"
        print(f"{r['view']:>4}  {r['entropy']:15.1f}  {cov}")
    verdict = 'succeeded' if result.success else 'FAILED'
    print(f'\nreconstruction {verdict}: {result.message} ({elapsed:.1f} s)')
    if result.map_path:
        print(f'map saved by the mapping node: {result.map_path}')
    print(f'outputs in {out}/: metrics.csv curves.png map.png map.npz map.ply')
    sys.stdout.flush()

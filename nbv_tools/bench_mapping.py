"""`nbv bench mapping`: depth fusion speed and agreement beside OctoMap, in one run, one core.

Frames: D435-like 848 x 480 renders (with the D435 noise model) of a default tabletop scene
from candidate poses of both arms of the default cell, alternating arms.

- Speed: the CPU time per frame of ``DepthIntegrator.integrate`` (single-threaded kernels;
  median over ``--repeats`` passes over the frames) and of octomap-python's
  ``insertPointCloud`` with the same points (``depth_to_points``, world frame), sensor model
  and max range, with the workspace as its bounding box (useBBXLimit), median over the frames.
  Wall-clock medians are reported beside them.
- Agreement: after fusing all frames, the labels (occupied / free / unknown) of our grid
  against an OctoMap tree fed the same points *without* a bounding box, read at our voxel
  centres. Without a box OctoMap traces every ray in full; with one it keeps the free voxels
  of a ray only from its endpoint back to where the ray leaves the box, so rays that end
  outside the workspace (the table beyond it, returns just below its top) clear nothing.
  That is a shortcut of the box, not the sensor model, so the box tree is the speed reference
  and the full tree the agreement reference; the agreement with the box tree is reported too.
- OctoMap's fastest mode: ``insertPointCloud`` with ``discretize=True`` (one ray per end-point
  voxel instead of one per point, which OctoMap users pick for dense clouds) is timed beside
  its default ``discretize=False``, both with the box; its trees' agreement is reported too.
  ``speedup`` stays against the default mode; the headline (``speedup_vs_fastest``) is
  against whichever of the two was faster in this run.
- Scale: ``--resolution`` and ``--workspace`` change the grid (the cell's 1 cm over its 1 m x
  1 m x 0.5 m workspace by default); OctoMap gets the same box and resolution.
- Memory: the grid's bytes, the integrator's per-frame scratch, the process's peak RSS and
  OctoMap's own count of its trees' bytes.
"""
from __future__ import annotations

import dataclasses
import json
import resource
import statistics
import time

import numpy as np

from nbv_config.cell import CellConfig
from nbv_kinematics.cell import cell_candidate_sets
from nbv_mapping.mapfile import empty_octree, grid_labels, octree_labels
from nbv_mapping.metrics import voxel_counts


def register(subparsers) -> None:
    p = subparsers.add_parser(
        'mapping', help='depth fusion speed and agreement against OctoMap',
        description='Fuse D435-like frames of a tabletop scene from both arms with our '
        'integrator and with OctoMap (insertPointCloud, same points, sensor model, max range, '
        'workspace bounding box) on one core; print speed, agreement and memory.')
    p.add_argument('--frames', type=int, default=8, help='frames to fuse (default 8, '
                   'alternating arms)')
    p.add_argument('--scene', type=int, default=1, help='scene number 1..8 (default 1)')
    p.add_argument('--repeats', type=int, default=5,
                   help='passes of our integrator over the frames (default 5)')
    p.add_argument('--resolution', type=float, default=None,
                   help="voxel edge [m] (default: the cell's, 0.01)")
    p.add_argument('--workspace', default=None, metavar='X0,Y0,Z0,X1,Y1,Z1',
                   help="the grid's box in world [m] (default: the cell's workspace)")
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.set_defaults(func=run)


def parse_workspace(text: str | None) -> tuple[np.ndarray, np.ndarray] | None:
    """``'x0,y0,z0,x1,y1,z1'`` [m] -> (min (3,), max (3,)); SystemExit when malformed."""
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(',')]
    except ValueError:
        values = []
    if len(values) != 6 or not all(np.isfinite(values)):
        raise SystemExit(f'nbv bench mapping: --workspace wants six numbers '
                         f'x0,y0,z0,x1,y1,z1, got {text!r}')
    lo, hi = np.array(values[:3]), np.array(values[3:])
    if np.any(hi <= lo):
        raise SystemExit(f'nbv bench mapping: --workspace: each max must exceed its min, got '
                         f'{text!r}')
    return lo, hi


def run(args) -> int:
    if args.frames < 1 or args.repeats < 1:
        raise SystemExit('nbv bench mapping: --frames and --repeats must be >= 1')
    if args.resolution is not None and not (0.001 <= args.resolution <= 0.5):
        raise SystemExit('nbv bench mapping: --resolution must lie in [0.001, 0.5] m')
    results = measure(args.frames, args.scene, args.repeats, resolution=args.resolution,
                      workspace=parse_workspace(args.workspace))
    if args.json:
        print(json.dumps(results, indent=1))
    else:
        print(format_table(results))
    return 0


def bench_frames(count: int, scene_number: int = 1, resolution: float | None = None,
                 workspace: tuple[np.ndarray, np.ndarray] | None = None):
    """(cell, scene name, [(arm, pose index, T_world_cam, depth)]): ``count`` noisy renders,
    alternating arms, spread over each arm's candidate list; the cell's grid at
    ``resolution`` [m] over ``workspace`` (min, max) when given.
    """
    # Imported when the bench runs, as the fusion below: `nbv --help` imports this module.
    from nbv_scene.scenes import render_depth, scene_by_number

    cell = CellConfig.default()
    changes = {}
    if resolution is not None:
        changes['resolution'] = float(resolution)
    if workspace is not None:
        changes['workspace_min'], changes['workspace_max'] = workspace
    if changes:
        cell = dataclasses.replace(cell, **changes)
    scene = scene_by_number(scene_number)
    candidates = cell_candidate_sets(cell)
    arms = list(candidates)
    rng = np.random.default_rng(scene_number)
    frames = []
    for i in range(count):
        arm = arms[i % len(arms)]
        poses = candidates[arm]
        per_arm = (count + len(arms) - 1) // len(arms)
        index = (i // len(arms)) * len(poses) // per_arm % len(poses)
        depth = render_depth(scene, cell.camera, poses[index], rng=rng)
        frames.append((arm, int(index), poses[index], depth))
    return cell, scene.name, frames


def _octree(cell, bbx: bool):
    tree = empty_octree(cell.resolution, cell.sensor_model)
    if bbx:
        tree.setBBXMin(np.asarray(cell.workspace_min, dtype=np.float64))
        tree.setBBXMax(np.asarray(cell.workspace_max, dtype=np.float64))
        tree.useBBXLimit(True)
    return tree


def _agreement(ours: np.ndarray, ref: np.ndarray) -> dict:
    """Label agreement among voxels known to either, and the occupied overlap both ways."""
    known = (ours >= 0) | (ref >= 0)
    both = np.count_nonzero((ours == 1) & (ref == 1))
    return {
        'label_agreement': float(np.mean(ours[known] == ref[known])) if known.any() else 1.0,
        'occupied_overlap_of_octomap': both / max(1, int(np.count_nonzero(ref == 1))),
        'occupied_overlap_of_ours': both / max(1, int(np.count_nonzero(ours == 1))),
        'known_voxels': int(np.count_nonzero(known)),
    }


def measure(frame_count: int = 8, scene_number: int = 1, repeats: int = 5,
            resolution: float | None = None,
            workspace: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    # Imported when the bench runs: numba compiles the fusion kernels at import (0.4 s),
    # and `nbv --help` imports this module.
    from nbv_mapping.fusion import DepthIntegrator, depth_to_points

    t_start = time.perf_counter()
    cell, scene_name, frames = bench_frames(frame_count, scene_number, resolution, workspace)
    # Both sides run on one core: the fusion kernels and OctoMap's insert are single-threaded.
    integrator = DepthIntegrator(cell.max_range)
    integrator.integrate(cell.make_grid(), frames[0][3], cell.camera, frames[0][2])  # compile

    cpu, wall = [], []
    grid = None
    for _ in range(repeats):
        grid = cell.make_grid()
        for _, _, T, depth in frames:
            c0, w0 = time.process_time(), time.perf_counter()
            integrator.integrate(grid, depth, cell.camera, T)
            cpu.append(time.process_time() - c0)
            wall.append(time.perf_counter() - w0)

    points = [depth_to_points(depth, cell.camera, T) for _, _, T, depth in frames]
    # Keyed (box, discretize): the default mode and the discretized one, with and without the
    # workspace box.
    trees = {}
    octo_cpu, octo_wall = {}, {}
    for mode in ((True, False), (False, False), (True, True), (False, True)):
        bbx, discretize = mode
        tree = _octree(cell, bbx)
        octo_cpu[mode], octo_wall[mode] = [], []
        for pts, (_, _, T, _) in zip(points, frames):
            c0, w0 = time.process_time(), time.perf_counter()
            tree.insertPointCloud(pts, np.ascontiguousarray(T[:3, 3]), maxrange=cell.max_range,
                                  discretize=discretize)
            octo_cpu[mode].append(time.process_time() - c0)
            octo_wall[mode].append(time.perf_counter() - w0)
        trees[mode] = tree

    ours_labels = grid_labels(grid)
    full = _agreement(ours_labels, octree_labels(trees[False, False], grid))
    boxed = _agreement(ours_labels, octree_labels(trees[True, False], grid))
    disc = _agreement(ours_labels, octree_labels(trees[False, True], grid))
    disc_boxed = _agreement(ours_labels, octree_labels(trees[True, True], grid))
    counts = voxel_counts(grid)
    ours_ms = 1e3 * statistics.median(cpu)
    octo_ms = 1e3 * statistics.median(octo_cpu[True, False])
    disc_ms = 1e3 * statistics.median(octo_cpu[True, True])
    fastest = 'discretized' if disc_ms < octo_ms else 'default'
    scratch = integrator.scratch_bytes()
    return {
        'ours_ms_per_frame': ours_ms,
        'octomap_ms_per_frame': octo_ms,
        'speedup': octo_ms / ours_ms,
        'octomap_discretized_ms_per_frame': disc_ms,
        'speedup_vs_discretized': disc_ms / ours_ms,
        'octomap_fastest_mode': fastest,
        'speedup_vs_fastest': min(octo_ms, disc_ms) / ours_ms,
        'discretized_label_agreement': disc['label_agreement'],
        'discretized_occupied_overlap_of_octomap': disc['occupied_overlap_of_octomap'],
        'discretized_occupied_overlap_of_ours': disc['occupied_overlap_of_ours'],
        'discretized_bbx_label_agreement': disc_boxed['label_agreement'],
        'octomap_discretized_unbounded_ms_per_frame':
            1e3 * statistics.median(octo_cpu[False, True]),
        'octomap_discretized_wall_ms_per_frame': 1e3 * statistics.median(octo_wall[True, True]),
        'label_agreement': full['label_agreement'],
        'occupied_overlap_of_octomap': full['occupied_overlap_of_octomap'],
        'occupied_overlap_of_ours': full['occupied_overlap_of_ours'],
        'grid_bytes': int(grid.log_odds.nbytes),
        'frames': frame_count,
        'resolution': cell.resolution,
        'agreement_reference': 'octomap insertPointCloud without bounding box',
        'timing': 'CPU time of this process, median per frame, one core',
        'ours_wall_ms_per_frame': 1e3 * statistics.median(wall),
        'octomap_wall_ms_per_frame': 1e3 * statistics.median(octo_wall[True, False]),
        'octomap_unbounded_ms_per_frame': 1e3 * statistics.median(octo_cpu[False, False]),
        'bbx_label_agreement': boxed['label_agreement'],
        'bbx_occupied_overlap_of_octomap': boxed['occupied_overlap_of_octomap'],
        'bbx_occupied_overlap_of_ours': boxed['occupied_overlap_of_ours'],
        'known_voxels': full['known_voxels'],
        'occupied': counts.occupied, 'free': counts.free, 'unknown': counts.unknown,
        'integrator_scratch_bytes': int(scratch),
        'octomap_bytes': int(trees[True, False].memoryUsage()),
        'octomap_unbounded_bytes': int(trees[False, False].memoryUsage()),
        'workspace': [[float(v) for v in cell.workspace_min],
                      [float(v) for v in cell.workspace_max]],
        'grid_shape': [int(n) for n in grid.log_odds.shape],
        'peak_rss_bytes': int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024,
        'scene': scene_name,
        'views': [[arm, index] for arm, index, _, _ in frames],
        'image_size': [cell.camera.width, cell.camera.height],
        'max_range': cell.max_range,
        'repeats': repeats,
        'seconds': time.perf_counter() - t_start,
    }


def format_table(r: dict) -> str:
    views = ', '.join(f'{arm}[{i}]' for arm, i in r['views'])
    mib = 1024.0 * 1024.0
    rows = [
        f"nbv bench mapping: {r['scene']}, {r['frames']} frames {r['image_size'][0]}x"
        f"{r['image_size'][1]} ({views}), {r['resolution'] * 100:g} cm voxels "
        f"({' x '.join(str(n) for n in r['grid_shape'])}), max range {r['max_range']:g} m, "
        'one core',
        '',
        f"{'':34}{'ours':>12}{'OctoMap':>12}{'ratio':>10}",
        f"{'ms per frame (CPU, median)':34}{r['ours_ms_per_frame']:12.2f}"
        f"{r['octomap_ms_per_frame']:12.1f}{r['speedup']:9.0f}x",
        f"{'ms per frame (wall, median)':34}{r['ours_wall_ms_per_frame']:12.2f}"
        f"{r['octomap_wall_ms_per_frame']:12.1f}"
        f"{r['octomap_wall_ms_per_frame'] / r['ours_wall_ms_per_frame']:9.0f}x",
        f"{'  OctoMap without bounding box':34}{'':12}{r['octomap_unbounded_ms_per_frame']:12.1f}",
        f"{'  OctoMap discretize=True (box)':34}{'':12}"
        f"{r['octomap_discretized_ms_per_frame']:12.1f}{r['speedup_vs_discretized']:9.0f}x",
        f"headline: {r['speedup_vs_fastest']:.0f}x OctoMap's fastest mode here "
        f"({r['octomap_fastest_mode']})",
        '',
        'agreement after all frames (vs OctoMap without bounding box; with it in brackets)',
        f"  label agreement (known to either)   {r['label_agreement']:.4f}  "
        f"({r['bbx_label_agreement']:.4f})",
        f"  OctoMap's occupied that ours has    {r['occupied_overlap_of_octomap']:.4f}  "
        f"({r['bbx_occupied_overlap_of_octomap']:.4f})",
        f"  our occupied that OctoMap has       {r['occupied_overlap_of_ours']:.4f}  "
        f"({r['bbx_occupied_overlap_of_ours']:.4f})",
        f"  against OctoMap discretize=True:    {r['discretized_label_agreement']:.4f}  "
        f"({r['discretized_bbx_label_agreement']:.4f}) labels, occupied overlap "
        f"{r['discretized_occupied_overlap_of_octomap']:.4f} / "
        f"{r['discretized_occupied_overlap_of_ours']:.4f}",
        f"  our voxels: {r['occupied']} occupied, {r['free']} free, {r['unknown']} unknown",
        '',
        f"memory: grid {r['grid_bytes'] / mib:.2f} MiB, integrator scratch "
        f"{r['integrator_scratch_bytes'] / mib:.2f} MiB, OctoMap trees "
        f"{r['octomap_bytes'] / mib:.2f} / {r['octomap_unbounded_bytes'] / mib:.2f} MiB "
        f"(box / none), peak RSS {r['peak_rss_bytes'] / mib:.0f} MiB",
        f"({r['seconds']:.1f} s)",
    ]
    return '\n'.join(rows)

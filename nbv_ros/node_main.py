"""The one ``main()`` shape of every node of the cell (jazzy: rclpy.init is no context manager)."""
from __future__ import annotations

import os
import sys
from typing import Callable, Sequence

import rclpy
from rclpy.executors import (
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.node import Node

from nbv_config.cell import ParameterError
from nbv_ros.dds import use_cell_profile, uses_fast_dds
from nbv_ros.executors import PoolExecutor
from nbv_ros.shm import remove_stale_segments

# Exit status of a node that refused its parameters: launchers tell it from a crash.
EXIT_BAD_PARAMETERS = 2


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None,
             threads: int = 4) -> int:
    """Init rclpy, build the node, spin it until shutdown; return the process exit status.

    ``threads`` > 1 spins a :class:`~nbv_ros.executors.PoolExecutor` (rclpy's
    MultiThreadedExecutor without its busy loop; for nodes whose callbacks compute for long
    while others must still run); 1 a SingleThreadedExecutor, which costs far less CPU per
    message. ``NBV_EXECUTOR=rclpy`` in the environment spins rclpy's own MultiThreadedExecutor
    instead (`nbv bench idle` measures both; for wheels that have rclpy's fix).

    Fast DDS shared-memory segments of dead processes are removed first
    (:func:`nbv_ros.shm.remove_stale_segments`).

    A ParameterError from the node's constructor is logged as fatal and exits with status 2.
    The cell's DDS transport profile applies unless the user configured DDS
    (:func:`nbv_ros.dds.use_cell_profile`).
    """
    use_cell_profile()
    # Before this process's own participant exists: what killed processes left in /dev/shm.
    cleanup = remove_stale_segments() if uses_fast_dds() else None
    rclpy.init(args=args)
    node = None
    status = 0
    try:
        node = factory()
        if cleanup is not None and cleanup.removed:
            node.get_logger().info(
                f'removed {len(cleanup.removed)} Fast DDS shared-memory segments of dead '
                f'processes from /dev/shm ({cleanup.freed_bytes / 2**20:.1f} MiB)')
        if threads == 1:
            executor = SingleThreadedExecutor()
        elif os.environ.get('NBV_EXECUTOR') == 'rclpy':
            executor = MultiThreadedExecutor(num_threads=threads)
        else:
            executor = PoolExecutor(num_threads=threads)
        executor.add_node(node)
        try:
            executor.spin()
        finally:
            executor.shutdown()
    except ParameterError as err:
        rclpy.logging.get_logger('nbv').fatal(f'refusing to start: {err}')
        status = EXIT_BAD_PARAMETERS
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
    return status


def main_with(factory: Callable[[], Node], threads: int = 4) -> None:
    """``sys.exit(run_node(factory, sys.argv, threads))``: the body of each console entry
    point.
    """
    sys.exit(run_node(factory, sys.argv, threads))

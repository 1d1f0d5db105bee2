"""A multi-threaded executor that submits each ready callback to its thread pool once.

rclpy 7.1.6 (the Jazzy wheels we run) has the busy loop of ros2/rclpy issue 1452, fixed
upstream by pull request 1547 and not in these wheels: its ``MultiThreadedExecutor`` hands a
task that waits in the thread pool's queue back to the pool on every later turn of its wait
loop, because the task has not started executing yet. Measured here on the dispatcher's test
(``test_planner_dispatch``: one node, a fake arm at 50 Hz, a 50 Hz arrival check), 13,693 of
13,758 submissions in 2.4 s were such repeats; the process used a whole core, and with the
pool's queue full of them the arrival check ran late by up to 6 s, long enough to fail the
dispatch at its deadline.

:class:`PoolExecutor` keeps the stock executor's wait loop and skips the repeats: a task that
is still queued is not submitted again. Nothing else changes (callback groups, coroutines,
exceptions raised out of ``spin``), so the nodes keep rclpy's semantics.
"""
from __future__ import annotations

import threading
import time
from typing import Callable, Optional, Union

from rclpy.executors import (
    ConditionReachedException,
    ExternalShutdownException,
    MultiThreadedExecutor,
    ShutdownException,
    TimeoutException,
)
from rclpy.task import Task

# [s] How long the spin thread steps aside when the task it was handed is still queued. Then
# its wait loop turns with nothing to do (measured: 9,688 of 9,777 waits came back within
# 50 us with nothing ready while a handler sat in the queue), holding the GIL, so the pool
# thread that is to run the task hardly gets it: the pause hands it over.
SKIP_PAUSE = 0.0005


class PoolExecutor(MultiThreadedExecutor):
    """``MultiThreadedExecutor`` whose spin thread never queues a task that is already queued."""

    def __init__(self, num_threads: Optional[int] = None, *, context=None) -> None:
        super().__init__(num_threads=num_threads, context=context)
        self._queued_lock = threading.Lock()
        self._queued: set[Task] = set()   # submitted, not yet picked up by a pool thread
        self.repeats_skipped = 0          # what the stock executor would have queued again

    def _run(self, task: Task) -> None:
        # Taken off the queue before running: once running, the task says so itself
        # (Task.executing), and a task that awaits a future must be queued again when the
        # wait loop hands it back.
        with self._queued_lock:
            self._queued.discard(task)
        task()

    def _spin_once_impl(self, timeout_sec: Optional[Union[float, object]] = None,
                        wait_condition: Callable[[], bool] = lambda: False) -> None:
        try:
            task, _entity, _node = self.wait_for_ready_callbacks(
                timeout_sec, None, wait_condition)
        except (ExternalShutdownException, ShutdownException, TimeoutException,
                ConditionReachedException):
            return
        with self._queued_lock:
            queued = task in self._queued
            if queued:
                self.repeats_skipped += 1
            else:
                self._queued.add(task)
        if queued:
            time.sleep(SKIP_PAUSE)
            return
        self._executor.submit(self._run, task)
        self._futures.append(task)
        for done in [t for t in self._futures if t.done()]:
            self._futures.remove(done)
            done.result()   # a callback's exception ends spin, as with the stock executor

"""PoolExecutor: a queued task is not queued again, a task that ran is, and the executor keeps
rclpy's semantics (coroutines that await, callback groups, a raising callback ends spin).
"""
import threading

from conftest import wait_for
import pytest
import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.task import Future, Task

from nbv_ros.executors import PoolExecutor


@pytest.fixture
def context(ros_env):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    yield ctx
    rclpy.try_shutdown(context=ctx)


class Handed:
    """Stands in for the wait loop: hands the executor the tasks of ``script`` in turn."""

    def __init__(self, script):
        self.script = list(script)

    def __call__(self, *args, **kwargs):
        return self.script.pop(0), None, None


@pytest.mark.filterwarnings('ignore:MultiThreadedExecutor is used with a single thread')
def test_a_task_still_in_the_queue_is_not_queued_again_and_one_that_ran_is(context):
    executor = PoolExecutor(num_threads=2, context=context)
    gate = threading.Event()
    runs = []

    def body():
        runs.append(threading.get_ident())
        gate.wait(10.0)

    blocker = Task(body, executor=executor)      # holds one pool thread
    other = Task(lambda: runs.append('other'), executor=executor)
    executor.wait_for_ready_callbacks = Handed([blocker, blocker, other])
    executor.spin_once()
    wait_for(lambda: runs, 10, what='the first task to start')
    executor.spin_once()       # running, not queued: handed to the pool, which returns at once
    executor.spin_once()
    wait_for(other.done, 10, what='the other task, on the second pool thread')
    assert executor.repeats_skipped == 0
    gate.set()
    wait_for(blocker.done, 10, what='the first task to end')
    assert runs.count('other') == 1 and len(runs) == 2

    # Both pool threads held: a task handed again while it waits in the queue is skipped.
    executor2 = PoolExecutor(num_threads=1, context=context)
    gate2 = threading.Event()
    hold = Task(lambda: gate2.wait(10.0), executor=executor2)
    calls = []
    queued = Task(lambda: calls.append(1), executor=executor2)
    executor2.wait_for_ready_callbacks = Handed([hold, queued, queued, queued])
    for _ in range(4):
        executor2.spin_once()
    assert executor2.repeats_skipped == 2
    gate2.set()
    wait_for(queued.done, 10, what='the queued task')
    assert calls == [1]
    # Once it has run (here: a coroutine that awaits), the same task is queued again.
    pending = Future(executor=executor2)

    async def waits():
        return await pending

    coro = Task(waits, executor=executor2)
    executor2.wait_for_ready_callbacks = Handed([coro])
    executor2.spin_once()
    wait_for(lambda: not executor2._queued, 10, what='the coroutine to run up to its await')
    pending.set_result(7)
    executor2.wait_for_ready_callbacks = Handed([coro])
    executor2.spin_once()
    wait_for(coro.done, 10, what='the coroutine to resume')
    assert coro.result() == 7 and executor2.repeats_skipped == 2
    executor.shutdown()
    executor2.shutdown()


def test_callbacks_groups_and_awaiting_coroutines_work_over_dds(context):
    """A node spun by a PoolExecutor: an async service callback that awaits another service
    answers; two timers in one mutually exclusive group never overlap.
    """
    from std_srvs.srv import Trigger

    node = rclpy.create_node('pool_executor_test', context=context)
    executor = PoolExecutor(num_threads=4, context=context)
    executor.add_node(node)
    inner = node.create_client(Trigger, 'inner')

    def answer_inner(_req, resp):
        resp.success, resp.message = True, 'inner'
        return resp

    async def answer_outer(_req, resp):
        reply = await inner.call_async(Trigger.Request())
        resp.success, resp.message = reply.success, 'outer<' + reply.message + '>'
        return resp

    group = MutuallyExclusiveCallbackGroup()
    from rclpy.callback_groups import ReentrantCallbackGroup
    reentrant = ReentrantCallbackGroup()
    node.create_service(Trigger, 'inner', answer_inner, callback_group=reentrant)
    node.create_service(Trigger, 'outer', answer_outer, callback_group=reentrant)
    lock = threading.Lock()
    state = {'inside': 0, 'overlap': 0, 'ticks': 0}

    def tick():
        with lock:
            state['inside'] += 1
            state['overlap'] += state['inside'] > 1
        threading.Event().wait(0.002)
        with lock:
            state['inside'] -= 1
            state['ticks'] += 1

    node.create_timer(0.005, tick, callback_group=group)
    node.create_timer(0.005, tick, callback_group=group)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        caller = node.create_client(Trigger, 'outer')
        wait_for(caller.service_is_ready, 10, what='service outer')
        future = caller.call_async(Trigger.Request())
        wait_for(future.done, 10, what='the outer answer')
        assert future.result().message == 'outer<inner>'
        wait_for(lambda: state['ticks'] >= 40, 20, what='40 timer ticks')
        assert state['overlap'] == 0
    finally:
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=5.0)
        node.destroy_node()


def test_a_raising_callback_ends_spin_with_its_exception(context):
    node = rclpy.create_node('pool_executor_raises', context=context)
    executor = PoolExecutor(num_threads=2, context=context)
    executor.add_node(node)

    def boom():
        raise RuntimeError('from the callback')

    node.create_timer(0.01, boom)
    raised = []

    def spin():
        try:
            executor.spin()
        except RuntimeError as err:
            raised.append(str(err))

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    try:
        wait_for(lambda: raised, 10, what='spin to raise')
        assert raised == ['from the callback']
    finally:
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=5.0)
        node.destroy_node()

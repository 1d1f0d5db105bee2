"""The message codecs of nbv_ros.convert, field by field against hand-computed values.

Checked here (and not in test_mapping_convert.py or test_joint_state_convert.py): restamp on a
CDR byte string whose stamp bytes are written out by hand; durations at their rounding and
carry boundaries; JointTrajectory built and decoded with every refusal's reason and message;
reordering joints by a model's names (JointState and JointTrajectory) and the message naming
the unknown and missing joints; the 16UC1 reader image_to_mm; depth rounding and clipping;
every header, layout and CameraInfo field the encoders write; big-endian, organised, padded
and shuffled point clouds; and the exact message of each refusal. Written against mutmut's
survivors and unreached mutants; no DDS, no nodes.
"""
import math
import struct

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2, PointField
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from nbv_mapping.camera import CameraIntrinsics
from nbv_mapping.geometry import look_at
from nbv_mapping.grid import VoxelGrid
from nbv_ros import convert
from nbv_ros.convert import ConversionError

STAMP = Time(sec=12, nanosec=345)
SMALL = CameraIntrinsics(5, 4, 4.0, 4.5, 2.0, 1.5)


def refusal(call, *args, **kwargs) -> tuple[str, str]:
    """The (reason, message) of the ConversionError that ``call(*args, **kwargs)`` raises."""
    with pytest.raises(ConversionError) as info:
        call(*args, **kwargs)
    return info.value.reason, str(info.value)


def stamp_of(msg) -> tuple[int, int]:
    return msg.header.stamp.sec, msg.header.stamp.nanosec


# ---- restamp ---------------------------------------------------------------------------------
HEAD = b'\x00\x01\x00\x00'          # CDR_LE encapsulation and its two option bytes


def test_restamp_writes_sec_and_nanosec_little_endian_in_place_and_leaves_the_rest():
    tail = b'\x04\x00\x00\x00cam\x00rest of the message'
    cdr = bytearray(HEAD + b'\xaa' * 8 + tail)
    # 0x01020304 s and 0x05060708 ns: each byte shows where it lands.
    out = convert.restamp(cdr, 0x01020304 * 10 ** 9 + 0x05060708)
    assert out is cdr
    assert bytes(cdr) == HEAD + b'\x04\x03\x02\x01' + b'\x08\x07\x06\x05' + tail
    # 42 s 7 ns; then a stamp before the epoch: -1 ns is sec -1, nanosec 999999999.
    convert.restamp(cdr, 42 * 10 ** 9 + 7)
    assert bytes(cdr) == HEAD + b'\x2a\x00\x00\x00' + b'\x07\x00\x00\x00' + tail
    convert.restamp(cdr, -1)
    assert bytes(cdr) == HEAD + b'\xff\xff\xff\xff' + b'\xff\xc9\x9a\x3b' + tail
    # Twelve bytes (the encapsulation and the stamp) are enough.
    short = bytearray(HEAD + bytes(8))
    assert bytes(convert.restamp(short, 3 * 10 ** 9 + 1)) == \
        HEAD + b'\x03\x00\x00\x00\x01\x00\x00\x00'


def test_restamp_refuses_a_short_buffer_another_encapsulation_and_a_stamp_beyond_int32():
    words = 'expected little-endian CDR with a leading std_msgs/Header'
    for cdr in (bytearray(HEAD + bytes(7)),                  # 11 bytes
                bytearray(b'\x00\x00\x00\x00' + bytes(12)),  # CDR_BE
                bytearray(b'\x01\x00\x00\x00' + bytes(12))):
        before = bytes(cdr)
        with pytest.raises(ValueError) as info:
            convert.restamp(cdr, 5 * 10 ** 9)
        assert str(info.value) == words and bytes(cdr) == before
    # Header.stamp.sec is an int32: 2**31 s does not wrap around silently.
    with pytest.raises(struct.error):
        convert.restamp(bytearray(HEAD + bytes(8)), 2 ** 31 * 10 ** 9)


# ---- durations -------------------------------------------------------------------------------
@pytest.mark.parametrize('seconds, sec, nanosec', [
    (0.0, 0, 0), (0, 0, 0), (0.5, 0, 500_000_000), (1.999999999, 1, 999_999_999),
    (0.9999999996, 1, 0), (2.0000000004, 2, 0), (4e-10, 0, 0), (1e-9, 0, 1),
    (3.25, 3, 250_000_000), (np.float64(86400.5), 86400, 500_000_000), (7, 7, 0),
])
def test_durations_split_into_whole_seconds_and_rounded_nanoseconds(seconds, sec, nanosec):
    d = convert.duration_from_seconds(seconds)
    assert (d.sec, d.nanosec) == (sec, nanosec)
    assert type(d.sec) is int and type(d.nanosec) is int


def test_a_negative_duration_is_zero_and_a_nan_or_infinite_one_is_refused():
    for seconds in (-0.5, -1e-12, -3.0):
        d = convert.duration_from_seconds(seconds)
        assert (d.sec, d.nanosec) == (0, 0)
    for seconds in (math.nan, math.inf):
        with pytest.raises((ValueError, OverflowError)):
            convert.duration_from_seconds(seconds)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.integers(0, 10 ** 15))
def test_every_whole_nanosecond_duration_comes_back_exactly(ns):
    d = convert.duration_from_seconds(ns / 1e9)
    assert (d.sec, d.nanosec) == (ns // 10 ** 9, ns % 10 ** 9)


# ---- joint trajectories ----------------------------------------------------------------------
def trajectory(names, rows, times) -> JointTrajectory:
    """A JointTrajectory built by hand: ``times`` as (sec, nanosec) pairs."""
    msg = JointTrajectory()
    msg.joint_names = list(names)
    msg.points = [JointTrajectoryPoint(positions=[float(v) for v in q],
                                       time_from_start=Duration(sec=s, nanosec=n))
                  for q, (s, n) in zip(rows, times)]
    return msg


def test_a_joint_trajectory_message_holds_the_points_and_times_as_given():
    msg = convert.joint_trajectory_msg(('j1', 'j2'), [[0.1, -0.2], [0.3, 0.4], [1.5, -1.5]],
                                       [0.0, 0.5, 2.25], Time(sec=3, nanosec=4))
    assert stamp_of(msg) == (3, 4)
    assert list(msg.joint_names) == ['j1', 'j2']
    assert [list(p.positions) for p in msg.points] == [[0.1, -0.2], [0.3, 0.4], [1.5, -1.5]]
    assert [(p.time_from_start.sec, p.time_from_start.nanosec) for p in msg.points] == \
        [(0, 0), (0, 500_000_000), (2, 250_000_000)]
    # One configuration and one time (as dispatch sends them): a one-point trajectory.
    one = convert.joint_trajectory_msg(['a', 'b', 'c'], [1, 2, 3], 2, Time())
    assert [list(p.positions) for p in one.points] == [[1.0, 2.0, 3.0]]
    assert (one.points[0].time_from_start.sec, one.points[0].time_from_start.nanosec) == (2, 0)
    assert stamp_of(one) == (0, 0)


def test_building_a_joint_trajectory_of_mismatched_arrays_is_refused():
    with pytest.raises(ValueError) as info:
        convert.joint_trajectory_msg(['a', 'b'], np.zeros((2, 3)), [1.0, 2.0], Time())
    assert str(info.value) == '2 points of 3 joints at 2 times for 2 joint names'
    with pytest.raises(ValueError) as info:
        convert.joint_trajectory_msg(['a', 'b'], np.zeros((2, 2)), [1.0, 2.0, 3.0], Time())
    assert str(info.value) == '2 points of 2 joints at 3 times for 2 joint names'


def test_a_hand_built_joint_trajectory_decodes_to_times_and_positions():
    msg = trajectory(['a', 'b'], [[0.0, 1.0], [0.5, -0.5], [1.25, 2.5]],
                     [(0, 0), (1, 500_000_000), (2, 250_000_000)])
    names, times, positions = convert.joint_trajectory_to_arrays(msg)
    assert names == ['a', 'b']
    np.testing.assert_allclose(times, [0.0, 1.5, 2.25], rtol=0, atol=1e-12)
    assert positions.dtype == np.float64 and positions.shape == (3, 2)
    assert positions.tolist() == [[0.0, 1.0], [0.5, -0.5], [1.25, 2.5]]
    # In a model's order (names as a tuple): the columns follow, the names come back a list.
    names, times, positions = convert.joint_trajectory_to_arrays(msg, ('b', 'a'))
    assert names == ['b', 'a'] and positions.tolist() == [[1.0, 0.0], [-0.5, 0.5], [2.5, 1.25]]
    np.testing.assert_allclose(times, [0.0, 1.5, 2.25], rtol=0, atol=1e-12)
    # A single point a quarter second from start.
    names, times, positions = convert.joint_trajectory_to_arrays(
        trajectory(['a'], [[0.75]], [(0, 250_000_000)]))
    assert names == ['a'] and times.tolist() == [0.25] and positions.tolist() == [[0.75]]


def test_equal_times_from_start_pass_but_decreasing_or_negative_ones_are_refused():
    _, times, _ = convert.joint_trajectory_to_arrays(
        trajectory(['a'], [[0.0], [1.0]], [(1, 0), (1, 0)]))
    assert times.tolist() == [1.0, 1.0]
    for stamps in ([(1, 0), (0, 500_000_000)], [(-1, 0), (0, 0)]):
        assert refusal(convert.joint_trajectory_to_arrays,
                       trajectory(['a'], [[0.0], [1.0]], stamps)) == \
            ('trajectory_time', 'JointTrajectory times from start decrease')


@pytest.mark.parametrize('msg, reason, message', [
    (trajectory(['a', 'b'], [], []), 'trajectory_empty', 'JointTrajectory has no points'),
    (trajectory(['a', 'a'], [[0, 1]], [(1, 0)]), 'joint_names',
     "JointTrajectory repeats a joint name: ['a', 'a']"),
    (trajectory(['a', 'b'], [[0, 1], [2]], [(1, 0), (2, 0)]), 'joint_lengths',
     'JointTrajectory point 1 has 1 positions for 2 joints'),
    (trajectory(['a', 'b'], [[0, 1], [2, math.nan]], [(1, 0), (2, 0)]), 'joint_nan',
     'JointTrajectory holds a position that is not finite'),
    (trajectory(['a', 'b'], [[-math.inf, 1]], [(1, 0)]), 'joint_nan',
     'JointTrajectory holds a position that is not finite'),
])
def test_a_bad_joint_trajectory_is_refused_with_its_reason_and_message(msg, reason, message):
    assert refusal(convert.joint_trajectory_to_arrays, msg) == (reason, message)


@pytest.mark.parametrize('got, names, message', [
    (['a', 'y', 'x'], ['a', 'c', 'b'], 'names unknown joints x, y; lacks joints c, b'),
    (['a', 'b', 'x'], ['a', 'b'], 'names unknown joints x'),
    (['a'], ['a', 'c', 'b'], 'names lacks joints c, b'),
])
def test_reordering_by_a_models_names_refuses_unknown_and_missing_joints(got, names, message):
    msg = trajectory(got, [[0.0] * len(got)], [(1, 0)])
    assert refusal(convert.joint_trajectory_to_arrays, msg, names) == \
        ('joint_names', 'JointTrajectory ' + message)
    state = JointState(name=got, position=[0.0] * len(got))
    assert refusal(convert.joint_state_to_arrays, state, names) == \
        ('joint_names', 'JointState ' + message)


# ---- joint states ----------------------------------------------------------------------------
def test_a_joint_state_comes_out_in_the_models_order():
    msg = JointState(name=['a1', 'a2', 'a3'], position=[0.1, -0.2, 0.3])
    msg.header.stamp = STAMP
    names, positions, stamp = convert.joint_state_to_arrays(msg, ['a3', 'a1', 'a2'])
    assert names == ('a3', 'a1', 'a2') and positions.tolist() == [0.3, 0.1, -0.2]
    assert stamp == 12 * 10 ** 9 + 345


@pytest.mark.parametrize('names, position, reason, message', [
    ([], [], 'joint_names', 'joint state has no joint names'),
    (['a2', 'a1', 'a2'], [0, 0, 0], 'joint_names', 'joint state names a2 more than once'),
    (['a1', 'a2', 'a1', 'a2'], [0] * 4, 'joint_names', 'joint state names a1, a2 more than once'),
    (['a1', 'a2', 'a3'], [math.inf, 0.0, -math.inf], 'joint_positions',
     'joint state positions must be finite, got a1=inf, a3=-inf'),
])
def test_a_joint_state_refusal_names_the_joints_at_fault(names, position, reason, message):
    msg = JointState(name=names, position=[float(v) for v in position])
    assert refusal(convert.joint_state_to_arrays, msg) == (reason, message)


def test_building_a_joint_state_flattens_columns_of_positions_and_velocities():
    msg = convert.arrays_to_joint_state(['a', 'b'], np.array([[0.5], [-1.5]]), STAMP,
                                        velocities=np.array([[1.0], [2.0]]))
    assert list(msg.name) == ['a', 'b'] and stamp_of(msg) == (12, 345)
    assert list(msg.position) == [0.5, -1.5] and list(msg.velocity) == [1.0, 2.0]


# ---- depth images ----------------------------------------------------------------------------
def image(encoding, rows, height, width, step, big=False) -> Image:
    return Image(height=height, width=width, encoding=encoding, is_bigendian=int(big),
                 step=step, data=b''.join(rows))


def test_depth_is_rounded_from_its_exact_value_clipped_at_65535_and_no_return_is_zero():
    # float32 0.2345 is 0.23450000584 m and 0.0125 is 0.01250000019 m: 235 and 13 mm, which
    # a float32 product (234.5 and 12.5, rounded to even) would miss.
    depth = np.array([[0.2345, 0.0125, 65.536, 70.0, 1.0],
                      [np.inf, -np.inf, np.nan, -0.3, 0.0]], dtype=np.float32)
    mm = convert.depth_to_mm(depth)
    assert mm.dtype == np.dtype('<u2')
    assert mm.tolist() == [[235, 13, 65535, 65535, 1000], [0, 0, 0, 0, 0]]


def test_image_to_mm_returns_the_recorded_pixels_of_little_and_big_endian_16uc1_images():
    little = image('16UC1', [struct.pack('<3H', 1, 500, 65535) + b'\xee\xee',
                             struct.pack('<3H', 0, 7, 4096) + b'\xee\xee'], 2, 3, 8)
    big = image('16UC1', [struct.pack('>3H', 1, 500, 65535), struct.pack('>3H', 0, 7, 4096)],
                2, 3, 6, big=True)
    for msg in (little, big):
        mm = convert.image_to_mm(msg)
        assert mm.dtype == np.uint16 and mm.tolist() == [[1, 500, 65535], [0, 7, 4096]]
    assert convert.image_to_mm(little, CameraIntrinsics(3, 2, 2.0, 2.0, 1.0, 0.5)).shape == (2, 3)
    assert refusal(convert.image_to_mm, little, SMALL) == \
        ('camera_info', 'image is 3x2 but camera_info says 5x4')


@pytest.mark.parametrize('encoding', ['mono16', '32FC1', '16uc1'])
def test_image_to_mm_refuses_every_encoding_but_16uc1(encoding):
    msg = image(encoding, [bytes(8)], 1, 2, 8)
    assert refusal(convert.image_to_mm, msg) == \
        ('encoding', f'expected 16UC1 depth [mm], got {encoding!r}')


@pytest.mark.parametrize('msg, reason, message', [
    (image('16UC1', [], 0, 5, 10), 'size', 'image size must be positive, got 5x0'),
    (image('16UC1', [b''] * 4, 4, 0, 0), 'size', 'image size must be positive, got 0x4'),
    (image('32FC1', [bytes(64)], 4, 5, 16), 'step',
     'step 16 is smaller than width x bytes per pixel = 5 x 4 = 20'),
    (image('16UC1', [bytes(39)], 4, 5, 10), 'data_length',
     'data holds 39 bytes, step x height = 10 x 4 = 40'),
    (image('rgb8', [bytes(60)], 4, 5, 15), 'encoding',
     "unsupported depth encoding 'rgb8'; expected one of 16UC1, mono16, 32FC1"),
])
def test_a_malformed_depth_image_is_refused_saying_what_it_found(msg, reason, message):
    assert refusal(convert.image_to_depth, msg) == (reason, message)


def test_32fc1_depth_is_read_as_float32_and_a_negative_depth_is_refused_with_its_message():
    big = image('32FC1', [struct.pack('>3f', 0.5, math.inf, 1.25)], 1, 3, 12, big=True)
    depth = convert.image_to_depth(big)
    assert depth.dtype == np.float32 and depth.tolist() == [[0.5, math.inf, 1.25]]
    negative = image('32FC1', [struct.pack('<3f', 0.5, -0.25, 1.25)], 1, 3, 12)
    assert refusal(convert.image_to_depth, negative) == \
        ('negative_depth', '32FC1 depth holds negative values; no return is NaN or +-inf')


def test_depth_images_carry_their_header_and_a_little_endian_layout():
    depth = np.array([[0.001, 0.5], [2.0, 0.0]])
    mm = convert.depth_to_image(depth, 'cam', STAMP)
    metres = convert.depth_to_image(depth, 'cam', STAMP, '32FC1')
    for msg, encoding, step, data in (
            (mm, '16UC1', 4, struct.pack('<4H', 1, 500, 2000, 0)),
            (metres, '32FC1', 8, struct.pack('<4f', 0.001, 0.5, 2.0, 0.0))):
        assert msg.header.frame_id == 'cam' and stamp_of(msg) == (12, 345)
        assert (msg.encoding, msg.height, msg.width, msg.step) == (encoding, 2, 2, step)
        assert msg.is_bigendian == 0 and bytes(msg.data) == data
    # A big-endian uint16 array is written little-endian like any other.
    be = convert.mm_to_image(np.array([[1, 258]], dtype='>u2'), 'cam', STAMP)
    assert bytes(be.data) == b'\x01\x00\x02\x01' and be.is_bigendian == 0


@pytest.mark.parametrize('pixels, shown', [
    (np.zeros((2, 3), np.int16), 'int16 (2, 3)'), (np.zeros((2, 3), np.uint8), 'uint8 (2, 3)'),
    (np.zeros((2, 3), np.uint32), 'uint32 (2, 3)'), (np.zeros((2, 2, 2), np.uint16),
                                                     'uint16 (2, 2, 2)'),
    (np.zeros(3, np.uint16), 'uint16 (3,)'),
])
def test_mm_to_image_refuses_anything_but_a_2d_uint16_array(pixels, shown):
    with pytest.raises(ValueError) as info:
        convert.mm_to_image(pixels, 'cam', STAMP)
    assert str(info.value) == f'depth_mm must be (H, W) uint16, got {shown}'


def test_depth_to_image_refusals_say_what_they_got():
    with pytest.raises(ValueError) as info:
        convert.depth_to_image(np.zeros(3), 'cam', STAMP)
    assert str(info.value) == 'depth must be (H, W), got shape (3,)'
    with pytest.raises(ValueError) as info:
        convert.depth_to_image(np.zeros((2, 2)), 'cam', STAMP, 'mono16')
    assert str(info.value) == "encoding must be '16UC1' or '32FC1', got 'mono16'"


# ---- camera info -----------------------------------------------------------------------------
def test_camera_info_is_written_field_by_field_for_a_rectified_image():
    msg = convert.intrinsics_to_camera_info(SMALL, 'cam', STAMP)
    assert msg.header.frame_id == 'cam' and stamp_of(msg) == (12, 345)
    assert (msg.width, msg.height, msg.distortion_model) == (5, 4, 'plumb_bob')
    assert list(msg.d) == [0.0] * 5
    assert np.asarray(msg.k).tolist() == [4.0, 0.0, 2.0, 0.0, 4.5, 1.5, 0.0, 0.0, 1.0]
    assert np.asarray(msg.r).tolist() == [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    assert np.asarray(msg.p).tolist() == [4.0, 0.0, 2.0, 0.0, 0.0, 4.5, 1.5, 0.0,
                                          0.0, 0.0, 1.0, 0.0]


def camera_info(width, height, k) -> CameraInfo:
    return CameraInfo(width=width, height=height, k=[float(v) for v in k])


def test_any_positive_focal_length_and_a_one_pixel_image_are_taken():
    assert convert.camera_info_to_intrinsics(camera_info(1, 1, [0.5, 0, 0, 0, 0.25, 0, 0, 0, 1])) \
        == CameraIntrinsics(1, 1, 0.5, 0.25, 0.0, 0.0)
    assert convert.camera_info_to_intrinsics(camera_info(1, 7, [3, 0, 0.5, 0, 3, 3, 0, 0, 1])) \
        == CameraIntrinsics(1, 7, 3.0, 3.0, 0.5, 3.0)
    # k assigned as a (3, 3) matrix in Python (the message takes it, and serializes it flat).
    info = CameraInfo(width=5, height=4)
    info.k = SMALL.K
    assert convert.camera_info_to_intrinsics(info) == SMALL


K_D435 = [447, 0, 424, 0, 433, 240, 0, 0, 1]


@pytest.mark.parametrize('width, height, k, message', [
    (0, 480, K_D435, 'camera_info size must be positive, got 0x480'),
    (848, 0, K_D435, 'camera_info size must be positive, got 848x0'),
    (848, 480, [-5, 0, 424, 0, 433, 240, 0, 0, 1],
     'K needs fx > 0 and fy > 0, got fx=-5.0, fy=433.0'),
    (848, 480, [447, 0, 424, 0, 433, math.nan, 0, 0, 1],
     'K must be 9 finite numbers, got [447.0, 0.0, 424.0, 0.0, 433.0, nan, 0.0, 0.0, 1.0]'),
])
def test_a_bad_camera_info_is_refused_saying_what_it_holds(width, height, k, message):
    assert refusal(convert.camera_info_to_intrinsics, camera_info(width, height, k)) == \
        ('camera_info', message)


# ---- poses -----------------------------------------------------------------------------------
def test_a_pose_refusal_says_which_part_is_bad_and_a_pose_array_which_pose():
    pose = Pose()
    pose.position.x = math.nan
    assert refusal(convert.pose_msg_to_matrix, pose) == \
        ('pose', 'position must be finite, got [nan, 0.0, 0.0]')
    pose = Pose()
    pose.position.z = -math.inf
    assert refusal(convert.pose_msg_to_matrix, pose) == \
        ('pose', 'position must be finite, got [0.0, 0.0, -inf]')
    zero = Pose()
    zero.orientation.w = 0.0
    words = 'orientation must be a finite non-zero quaternion, got [0.0, 0.0, 0.0, 0.0]'
    assert refusal(convert.pose_msg_to_matrix, zero) == ('pose', words)
    assert refusal(convert.pose_array_to_matrices, PoseArray(poses=[Pose(), zero])) == \
        ('pose', f'pose 1: {words}')


def test_a_pose_without_a_frame_is_taken_in_any_frame_and_another_frame_is_named():
    msg = PoseStamped()
    msg.pose.position.x = 0.25
    np.testing.assert_array_equal(convert.pose_stamped_to_matrix(msg, 'world')[:3, 3],
                                  [0.25, 0.0, 0.0])
    msg.header.frame_id = 'map'
    assert refusal(convert.pose_stamped_to_matrix, msg, 'world') == \
        ('frame', "pose is in frame 'map', expected 'world'")


def test_a_matrix_that_is_no_finite_4x4_is_refused_with_its_shape():
    for T, shape in ((np.eye(4)[:3], '(3, 4)'), (np.full((4, 4), np.nan), '(4, 4)')):
        with pytest.raises(ValueError) as info:
            convert.matrix_to_pose_msg(T)
        assert str(info.value) == f'T must be a finite (4, 4) matrix, got shape {shape}'


def test_pose_messages_carry_the_hand_computed_pose_and_their_header():
    # A quarter turn about z, given as integers, at (1, 2, 3).
    T = [[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]]
    half = math.sqrt(0.5)
    msg = convert.matrix_to_pose_stamped(T, 'world', STAMP)
    assert msg.header.frame_id == 'world' and stamp_of(msg) == (12, 345)
    p, q = msg.pose.position, msg.pose.orientation
    assert (p.x, p.y, p.z) == (1.0, 2.0, 3.0)
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], [0.0, 0.0, half, half], atol=1e-15)
    arr = convert.matrices_to_pose_array(np.array(T), 'world', STAMP)   # one (4, 4): one pose
    assert arr.header.frame_id == 'world' and stamp_of(arr) == (12, 345)
    assert len(arr.poses) == 1 and arr.poses[0].position.y == 2.0


# ---- point clouds ----------------------------------------------------------------------------
def field(name, offset, datatype=PointField.FLOAT32, count=1) -> PointField:
    return PointField(name=name, offset=offset, datatype=datatype, count=count)


def cloud(fields, width, height, point_step, row_step, data, big=False) -> PointCloud2:
    return PointCloud2(fields=fields, width=width, height=height, point_step=point_step,
                       row_step=row_step, data=bytes(data), is_bigendian=big)


XYZ = [field('x', 0), field('y', 4), field('z', 8)]


def test_points_to_pointcloud2_fills_every_field_as_written_by_hand():
    msg = convert.points_to_pointcloud2([[1.0, 2.0, 3.0], [-0.5, 0.25, 8.0]], 'world', STAMP)
    assert msg.header.frame_id == 'world' and stamp_of(msg) == (12, 345)
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, 2, 12, 24)
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == \
        [('x', 0, 7, 1), ('y', 4, 7, 1), ('z', 8, 7, 1)]
    assert msg.is_bigendian is False and msg.is_dense is True
    assert bytes(msg.data) == struct.pack('<6f', 1.0, 2.0, 3.0, -0.5, 0.25, 8.0)


def test_an_organised_big_endian_cloud_with_padding_and_shuffled_fields_is_read():
    # 2 x 2 points of 16 bytes (y, z, x, intensity) in rows of 40 bytes; filler bytes are 'A'.
    data = bytearray(b'A' * 80)
    points = {(0, 0): (1.0, 2.0, 3.0), (0, 1): (-4.5, 0.25, 6.0),
              (1, 0): (math.nan, 0.0, 0.0), (1, 1): (7.0, 8.0, -9.75)}
    for (row, col), (x, y, z) in points.items():
        struct.pack_into('>4f', data, row * 40 + col * 16, y, z, x, 99.0)
    fields = [field('y', 0), field('z', 4), field('x', 8), field('intensity', 12)]
    msg = cloud(fields, 2, 2, 16, 40, data, big=True)
    assert convert.pointcloud2_to_points(msg).tolist() == \
        [[1.0, 2.0, 3.0], [-4.5, 0.25, 6.0], [7.0, 8.0, -9.75]]
    # A one-point cloud whose fields give count 0 (as some drivers write them).
    one = cloud([field(c, 4 * i, count=0) for i, c in enumerate('xyz')], 1, 1, 12, 12,
                struct.pack('<3f', 0.5, -0.5, 2.0))
    assert convert.pointcloud2_to_points(one).tolist() == [[0.5, -0.5, 2.0]]


def test_an_empty_cloud_is_empty_whatever_its_steps_say():
    for width, height, step, row_step in ((0, 0, 0, 0), (3, 0, 12, 36), (0, 2, 12, 0)):
        pts = convert.pointcloud2_to_points(cloud(XYZ, width, height, step, row_step, b''))
        assert pts.shape == (0, 3) and pts.dtype == np.float64


@pytest.mark.parametrize('msg, message', [
    (cloud([field('x', 0, PointField.FLOAT64), field('y', 8), field('z', 12)], 1, 1, 16, 16,
           bytes(16)), "PointCloud2 needs a float32 field 'x'; has ['x', 'y', 'z']"),
    (cloud([field('x', 0), field('y', 4, count=2), field('z', 12)], 1, 1, 16, 16, bytes(16)),
     "PointCloud2 needs a float32 field 'y'; has ['x', 'y', 'z']"),
    (cloud(XYZ[:2], 1, 1, 12, 12, bytes(12)), "PointCloud2 needs a float32 field 'z'; has "
                                              "['x', 'y']"),
    (cloud(XYZ, 2, 1, 12, 12, bytes(12)),
     'PointCloud2 sizes disagree: 2x1 points, point_step 12, row_step 12, 12 bytes'),
    (cloud([field('x', 0), field('y', 2), field('z', 4)], 1, 1, 8, 8, bytes(8)),
     'PointCloud2 sizes disagree: 1x1 points, point_step 8, row_step 8, 8 bytes'),
    (cloud(XYZ, 2, 2, 12, 24, bytes(47)),
     'PointCloud2 sizes disagree: 2x2 points, point_step 12, row_step 24, 47 bytes'),
    (cloud([field('x', 0), field('y', 4), field('z', 12)], 1, 1, 12, 12, bytes(12)),
     "field 'z' lies outside point_step 12"),
])
def test_a_malformed_cloud_is_refused_saying_what_is_wrong(msg, message):
    assert refusal(convert.pointcloud2_to_points, msg) == ('pointcloud', message)


# ---- voxel maps ------------------------------------------------------------------------------
def test_the_same_revision_is_taken_whatever_its_stamp_and_the_window_ends_at_ten_seconds():
    g = VoxelGrid(np.zeros(3), (2, 2, 2), 0.1)
    held = convert.grid_to_voxelmap(g, 'world', Time(sec=20, nanosec=5), revision=10)
    again = convert.grid_to_voxelmap(g, 'world', Time(sec=19), revision=10)
    assert not convert.late_voxelmap(again, held)
    # 10 s and 5 ns behind: just outside the window, so taken.
    beyond = convert.grid_to_voxelmap(g, 'world', Time(sec=10, nanosec=0), revision=3)
    assert not convert.late_voxelmap(beyond, held)


def test_unpaired_view_arrays_are_counted_in_the_refusal():
    g = VoxelGrid(np.zeros(3), (2, 2, 2), 0.1)
    for i, x in enumerate((0.4, -0.3, 0.2)):
        g.record_view('left', look_at([x, 0.1 * i, 0.5], [0, 0, 0]), 0.005, 0.01, revised=False)
    msg = convert.grid_to_voxelmap(g, 'world', STAMP)
    msg.view_arms = ['left']
    msg.view_revisions = [1, 2]
    assert refusal(convert.voxelmap_views, msg) == (
        'voxelmap', 'VoxelMap views: 1 view_arms, 3 view_poses and 2 view_revisions must pair '
                    'up one to one')

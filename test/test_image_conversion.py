"""image_conversion and msg_conversions: decoding, encoding, files, pose/twist messages."""
import array
import math
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped
from builtin_interfaces.msg import Time

from cnn_ibvs_ros.nodes.image_conversion import (
    ImageConversionError, WarningThrottle, image_msg_to_rgb, load_image_file, rgb_to_image_msg)
from cnn_ibvs_ros.nodes.msg_conversions import (
    pose4_to_pose_stamped, pose_stamped_to_pose4, twist4_to_twist_stamped,
    twist_stamped_to_twist4)

RNG = np.random.default_rng(0)
RGB = RNG.integers(0, 256, size=(5, 7, 3), dtype=np.uint8)


def raw_msg(pixels, encoding, pad=0, data=None):
    """A duck-typed Image with rows padded by ``pad`` bytes (pixels: (H, W, C) or (H, W))."""
    pixels = pixels.reshape(pixels.shape[0], pixels.shape[1], -1)
    height, width, channels = pixels.shape
    rows = np.zeros((height, width * channels + pad), np.uint8)
    rows[:, :width * channels] = pixels.reshape(height, -1)
    rows[:, width * channels:] = 0xAB   # padding garbage must not leak into the image
    return SimpleNamespace(height=height, width=width, encoding=encoding,
                           step=width * channels + pad,
                           data=rows.tobytes() if data is None else data)


@pytest.mark.parametrize('pad', [0, 3])
@pytest.mark.parametrize('encoding, pixels', [
    ('rgb8', RGB),
    ('bgr8', RGB[..., ::-1]),
    ('rgba8', np.dstack([RGB, np.full(RGB.shape[:2], 7, np.uint8)])),
    ('bgra8', np.dstack([RGB[..., ::-1], np.full(RGB.shape[:2], 7, np.uint8)])),
])
def test_colour_encodings_decode_to_rgb(encoding, pixels, pad):
    out = image_msg_to_rgb(raw_msg(pixels, encoding, pad))
    assert out.dtype == np.uint8 and out.flags.c_contiguous
    np.testing.assert_array_equal(out, RGB)


@pytest.mark.parametrize('pad', [0, 1])
def test_mono8_is_replicated_to_three_channels(pad):
    grey = RGB[..., 0]
    out = image_msg_to_rgb(raw_msg(grey, 'mono8', pad))
    assert out.shape == (5, 7, 3)
    for c in range(3):
        np.testing.assert_array_equal(out[..., c], grey)


def test_decoded_array_owns_its_memory():
    msg = raw_msg(RGB, 'rgb8', data=bytearray(RGB.tobytes()))
    out = image_msg_to_rgb(msg)
    msg.data[:] = bytes(len(msg.data))
    np.testing.assert_array_equal(out, RGB)


@pytest.mark.parametrize('change, problem, kind', [
    ({'encoding': '16UC1'}, "unsupported encoding '16UC1'", 'encoding'),
    ({'encoding': 'yuv422'}, 'unsupported encoding', 'encoding'),
    ({'height': 0}, 'empty image', 'size'),
    ({'width': 0}, 'empty image', 'size'),
    ({'step': 20}, 'step 20 is less than width*channels', 'size'),
    ({'data': RGB.tobytes()[:-1]}, 'truncated data: 104 bytes', 'size'),
    ({'data': b''}, 'truncated data', 'size'),
    ({'data': RGB.tobytes() + b'x'}, 'oversized data: 106 bytes', 'size'),
    ({'data': [1, 2, 3]}, 'not a byte buffer', 'data'),
])
def test_bad_messages_raise_naming_the_problem(change, problem, kind):
    msg = raw_msg(RGB, 'rgb8')
    for key, value in change.items():
        setattr(msg, key, value)
    with pytest.raises(ImageConversionError, match=problem.replace('*', r'\*')) as info:
        image_msg_to_rgb(msg)
    assert info.value.kind == kind


def test_a_header_smaller_than_its_data_is_refused():
    """A 480x360 frame whose header says 240x180: decoding it would scramble the image."""
    frame = RNG.integers(0, 256, size=(360, 480, 3), dtype=np.uint8)
    msg = raw_msg(frame, 'rgb8')
    msg.width, msg.height, msg.step = 240, 180, 720
    with pytest.raises(ImageConversionError, match='header 240x180 rgb8') as info:
        image_msg_to_rgb(msg)
    assert info.value.kind == 'size'


def test_warning_throttle_is_per_kind():
    now = [0.0]
    throttle = WarningThrottle(5.0, clock=lambda: now[0])
    assert throttle.ready('size') and not throttle.ready('size')
    assert throttle.ready('encoding')          # another kind is not hidden by the first
    now[0] = 5.0
    assert throttle.ready('size')


def test_round_trip_through_a_real_message():
    image = RNG.integers(0, 256, size=(36, 48, 3), dtype=np.uint8)
    stamp = Time(sec=3, nanosec=4)
    msg = rgb_to_image_msg(image, stamp, 'camera_optical_frame')
    assert (msg.encoding, msg.height, msg.width, msg.step) == ('rgb8', 36, 48, 144)
    assert msg.header.stamp == stamp and msg.header.frame_id == 'camera_optical_frame'
    assert isinstance(msg.data, array.array) and len(msg.data) == image.size
    np.testing.assert_array_equal(image_msg_to_rgb(msg), image)


def test_round_trip_of_a_non_contiguous_view():
    image = RNG.integers(0, 256, size=(10, 12, 3), dtype=np.uint8)
    view = image[::2, ::3]
    np.testing.assert_array_equal(image_msg_to_rgb(rgb_to_image_msg(view)), view)


@pytest.mark.parametrize('bad', [
    np.zeros((4, 4), np.uint8), np.zeros((4, 4, 4), np.uint8), np.zeros((4, 4, 3), np.float32)])
def test_rgb_to_image_msg_refuses_non_rgb8_arrays(bad):
    with pytest.raises(ImageConversionError, match='expected an'):
        rgb_to_image_msg(bad)


def test_load_image_file_returns_rgb(tmp_path):
    path = tmp_path / 'goal.png'
    cv2.imwrite(str(path), cv2.cvtColor(RGB, cv2.COLOR_RGB2BGR))
    np.testing.assert_array_equal(load_image_file(path), RGB)


def test_load_image_file_errors_name_file_and_problem(tmp_path):
    not_image = tmp_path / 'notes.png'
    not_image.write_text('not an image')
    for path, problem in [(tmp_path / 'missing.png', 'no such file'),
                          (tmp_path, 'not a regular file'),
                          (not_image, 'not a readable image')]:
        with pytest.raises(ImageConversionError, match=problem) as info:
            load_image_file(path)
        assert str(path) in str(info.value)


def test_pose_round_trip_uses_a_yaw_quaternion():
    stamp = Time(sec=1, nanosec=2)
    msg = pose4_to_pose_stamped([0.4, -0.1, 0.3, 2.5], stamp)
    assert isinstance(msg, PoseStamped)
    assert msg.header.frame_id == 'base_link' and msg.header.stamp == stamp
    q = msg.pose.orientation
    assert (q.x, q.y) == (0.0, 0.0)
    assert q.z == pytest.approx(math.sin(1.25)) and q.w == pytest.approx(math.cos(1.25))
    np.testing.assert_allclose(pose_stamped_to_pose4(msg), [0.4, -0.1, 0.3, 2.5])


def test_pose_yaw_is_wrapped_and_read_from_any_quaternion():
    msg = pose4_to_pose_stamped([0, 0, 0, 3 * math.pi / 2])
    assert pose_stamped_to_pose4(msg)[3] == pytest.approx(-math.pi / 2)
    q = msg.pose.orientation
    q.z, q.w = 2 * q.z, 2 * q.w           # not normalised: same yaw
    assert pose_stamped_to_pose4(msg.pose)[3] == pytest.approx(-math.pi / 2)
    q.z = q.w = 0.0
    with pytest.raises(ValueError, match='quaternion is zero'):
        pose_stamped_to_pose4(msg)


def test_nan_pose_passes_through():
    assert np.isnan(pose_stamped_to_pose4(pose4_to_pose_stamped([math.nan] * 4))).all()


def test_twist_round_trip_ignores_angular_x_y():
    msg = twist4_to_twist_stamped([0.01, -0.02, 0.03, -0.4], frame_id='tool0')
    assert isinstance(msg, TwistStamped) and msg.header.frame_id == 'tool0'
    assert (msg.twist.angular.x, msg.twist.angular.y) == (0.0, 0.0)
    msg.twist.angular.x = 9.0
    np.testing.assert_allclose(twist_stamped_to_twist4(msg), [0.01, -0.02, 0.03, -0.4])


@pytest.mark.parametrize('convert', [pose4_to_pose_stamped, twist4_to_twist_stamped])
def test_four_vector_shape_is_checked(convert):
    with pytest.raises(ValueError, match='4 elements'):
        convert([1.0, 2.0, 3.0])

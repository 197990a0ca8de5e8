"""sensor_msgs/Image <-> numpy RGB arrays, and image files -> RGB arrays.

No rclpy here: messages are read by duck typing (``height``, ``width``, ``encoding``, ``step``,
``data``) and ``sensor_msgs`` is imported only inside :func:`rgb_to_image_msg`.

Decoding accepts the 8-bit encodings in :data:`CHANNELS` and honours ``step`` row padding;
everything else (16-bit, float, Bayer, YUV, compressed) raises :class:`ImageConversionError`,
as does a header whose size does not match its data.  Each error has a ``kind`` (one of
:data:`ERROR_KINDS`), so callers can throttle their warnings per kind of problem
(:class:`WarningThrottle`): a second kind of bad frame is reported, not hidden by the first.
"""
import array
import math
import os
import time

import numpy as np

# encoding -> bytes per pixel, for the encodings image_msg_to_rgb accepts.
CHANNELS = {'rgb8': 3, 'bgr8': 3, 'mono8': 1, 'rgba8': 4, 'bgra8': 4}


ERROR_KINDS = ('encoding', 'size', 'data', 'file', 'array', 'other')


class ImageConversionError(ValueError):
    """An image message or file that cannot be turned into an RGB array; the message says why.

    ``kind``: 'encoding' (unsupported), 'size' (empty, step too small, or header and data sizes
    disagree), 'data' (not a byte buffer), 'file' (image files), 'array' (rgb_to_image_msg).
    """

    def __init__(self, message, kind='other'):
        super().__init__(message)
        self.kind = kind


class WarningThrottle:
    """At most one report per ``period`` seconds (monotonic) for each kind of problem."""

    def __init__(self, period=5.0, clock=time.monotonic):
        self.period = float(period)
        self._clock = clock
        self._last = {}

    def ready(self, kind):
        """True (and the kind's period restarts) when a report of ``kind`` may go out now."""
        now = self._clock()
        if now - self._last.get(kind, -math.inf) < self.period:
            return False
        self._last[kind] = now
        return True


def image_msg_to_rgb(msg):
    """Decode a sensor_msgs/Image into a new (height, width, 3) uint8 RGB array.

    Accepts the encodings in :data:`CHANNELS`; rows may be padded (``step`` > width * channels).
    Raises ImageConversionError naming the problem for an unknown encoding, a zero size, a
    ``step`` too small for the width, or ``data`` whose length is not ``step * height`` (a
    header that describes other data than it carries: decoding it would misplace every pixel).
    """
    encoding = msg.encoding.lower()
    if encoding not in CHANNELS:
        raise ImageConversionError(
            f"unsupported encoding '{msg.encoding}' (accepted: {', '.join(CHANNELS)})",
            'encoding')
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise ImageConversionError(f'empty image ({width}x{height})', 'size')
    channels = CHANNELS[encoding]
    row_bytes = width * channels
    if step < row_bytes:
        raise ImageConversionError(
            f'step {step} is less than width*channels = {width}*{channels} = {row_bytes} '
            f'for {msg.encoding}', 'size')
    try:
        buf = np.frombuffer(msg.data, dtype=np.uint8)
    except (TypeError, ValueError) as exc:
        raise ImageConversionError(f'data is not a byte buffer: {exc}', 'data') from None
    if buf.size != step * height:
        raise ImageConversionError(
            f"{'truncated' if buf.size < step * height else 'oversized'} data: {buf.size} bytes "
            f'for step*height = {step}*{height} = {step * height} (header {width}x{height} '
            f'{msg.encoding})', 'size')
    pixels = buf.reshape(height, step)[:, :row_bytes].reshape(
        height, width, channels)
    if encoding == 'rgb8':
        return pixels.copy()
    if encoding == 'bgr8':
        return pixels[..., ::-1].copy()
    if encoding == 'rgba8':
        return pixels[..., :3].copy()
    if encoding == 'bgra8':
        return pixels[..., 2::-1].copy()
    return np.repeat(pixels, 3, axis=2)  # mono8


def rgb_to_image_msg(image, stamp=None, frame_id=''):
    """Build an rgb8 sensor_msgs/Image (no row padding) from an (H, W, 3) uint8 array.

    ``stamp`` is a builtin_interfaces/Time (None leaves it zero).  ``data`` is filled with one
    buffer copy into an ``array.array('B')``, the fast path of the generated message class
    (assigning ``bytes`` or a list makes it check every element in Python).
    """
    from sensor_msgs.msg import Image

    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ImageConversionError(
            f'expected an (H, W, 3) uint8 RGB array, got shape {image.shape} dtype {image.dtype}',
            'array')
    msg = Image()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = image.shape[0], image.shape[1]
    msg.encoding = 'rgb8'
    msg.is_bigendian = 0
    msg.step = image.shape[1] * 3
    data = array.array('B')
    data.frombytes(np.ascontiguousarray(image).data)
    msg.data = data
    return msg


def load_image_file(path):
    """Read an image file (PNG, JPEG, ... anything cv2.imread reads) as (H, W, 3) uint8 RGB.

    Raises ImageConversionError naming the file for a missing file, a directory, a file that
    cannot be read, or one that is not a decodable image.
    """
    import cv2

    path = os.fspath(path)
    if not os.path.exists(path):
        raise ImageConversionError(f"image file '{path}': no such file", 'file')
    if not os.path.isfile(path):
        raise ImageConversionError(f"image file '{path}': not a regular file", 'file')
    if not os.access(path, os.R_OK):
        raise ImageConversionError(f"image file '{path}': permission denied", 'file')
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ImageConversionError(
            f"image file '{path}': not a readable image (cv2.imread could not decode it)", 'file')
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

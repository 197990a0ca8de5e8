"""The camera's pose over time, from the arm's joint states, looked up at an image's stamp.

The part rests still on its platform while the arm servos, so the arm's kinematics tell what
the images see worst: how far the camera rose or sank (z), and where the part lies in the
arm's base (an estimate that moves the part has slid).  :class:`ArmPoseHistory` keeps the
recent samples (stamp in s, and a 4-DOF camera pose (x, y, z, Rz) or what a ``pose`` function
turns into one: the joint positions, so that forward kinematics runs only for the samples a
lookup needs, not for every joint state of a 1 kHz driver), and :meth:`ArmPoseHistory.at`
gives the pose at an image's stamp, interpolated between the samples around it or, a little
past the newest, extrapolated from the last two: a camera frame is often published before the
joint states of its own instant.
"""
import bisect
import math

import numpy as np

from cnn_ibvs_ros.core.pose import wrap_angle


def _blend(a, b, s):
    """The pose a fraction ``s`` of the way from ``a`` to ``b`` (s > 1: beyond ``b``), the yaw
    along the shorter way round."""
    step = b - a
    step[3] = wrap_angle(step[3])
    pose = a + s * step
    pose[3] = wrap_angle(pose[3])
    return pose


class ArmPoseHistory:
    """Recent (stamp, sample) pairs, oldest first.

    span: seconds of samples kept behind the newest.
    max_ahead: how far (s) past the newest sample :meth:`at` extrapolates; further: unknown.
    max_gap: the longest gap (s) between two samples interpolated across; wider: unknown.
    pose: sample -> 4-DOF camera pose (x, y, z, Rz; m, rad), called once per sample a lookup
        uses (default: the sample is the pose).
    """

    def __init__(self, span=2.0, max_ahead=0.1, max_gap=0.2, pose=np.asarray):
        if not (span > 0 and max_ahead >= 0 and max_gap > 0):
            raise ValueError(f'span and max_gap must be > 0 and max_ahead >= 0, got '
                             f'{span}, {max_ahead}, {max_gap}')
        self.span, self.max_ahead, self.max_gap = float(span), float(max_ahead), float(max_gap)
        self._pose = pose
        self.clear()

    def __len__(self):
        return len(self._stamps)

    @property
    def newest(self):
        """The newest sample's stamp (s), -inf without samples."""
        return self._stamps[-1] if self._stamps else -math.inf

    def clear(self):
        """Forget every sample."""
        self._stamps, self._samples, self._poses = [], [], []   # (poses: None until used)

    def add(self, stamp, sample):
        """Append a sample.  One older than the newest (the clock went back: a restarted
        simulator, a replayed bag) starts the history afresh; a repeated stamp replaces."""
        stamp = float(stamp)
        if not math.isfinite(stamp):
            return
        if self._stamps and stamp < self._stamps[-1]:
            self.clear()
        if self._stamps and stamp == self._stamps[-1]:
            self._samples[-1], self._poses[-1] = sample, None
            return
        self._stamps.append(stamp)
        self._samples.append(sample)
        self._poses.append(None)
        drop = bisect.bisect_left(self._stamps, stamp - self.span)
        if drop:
            del self._stamps[:drop], self._samples[:drop], self._poses[:drop]

    def _pose_of(self, i):
        if self._poses[i] is None:
            pose = np.array(self._pose(self._samples[i]), dtype=float).reshape(4)
            self._poses[i] = pose
        return self._poses[i]

    def at(self, stamp):
        """The camera's pose (x, y, z, Rz) at ``stamp`` (s), or None where the samples do not
        tell: before the oldest, across a gap wider than ``max_gap``, more than ``max_ahead``
        past the newest, or from a sample without a finite pose."""
        stamps = self._stamps
        if not stamps or stamp < stamps[0]:
            return None
        i = bisect.bisect_left(stamps, stamp)
        if i < len(stamps) and stamps[i] == stamp:
            pose = self._pose_of(i).copy()
        elif i == len(stamps):            # past the newest: the last two's rate
            ahead = stamp - stamps[-1]
            if ahead > self.max_ahead or len(stamps) < 2 or stamps[-1] - stamps[-2] > self.max_gap:
                return None
            pose = _blend(self._pose_of(i - 2), self._pose_of(i - 1),
                          1.0 + ahead / (stamps[-1] - stamps[-2]))
        else:
            t0, t1 = stamps[i - 1], stamps[i]
            if t1 - t0 > self.max_gap:
                return None
            pose = _blend(self._pose_of(i - 1), self._pose_of(i), (stamp - t0) / (t1 - t0))
        return pose if np.all(np.isfinite(pose)) else None

"""The camera's height over time, from the arm's joint states, looked up at an image's stamp.

The part rests on the platform it was taught on, so the camera's height above it changes
exactly as the camera's height in the arm's base does: the arm measures z, the axis the
images see worst.  :class:`HeightHistory` keeps the recent samples (stamp in s, and a height in
m or what a ``height`` function turns into one: the joint positions, so that forward kinematics
runs only for the samples a lookup needs, not for every joint state of a 1 kHz driver), and
:meth:`HeightHistory.at` gives the height at an image's stamp, interpolated between the samples
around it or, a little past the newest, extrapolated from the last two: a camera frame is often
published before the joint states of its own instant.
"""
import bisect
import math


class HeightHistory:
    """Recent (stamp, sample) pairs, oldest first.

    span: seconds of samples kept behind the newest.
    max_ahead: how far (s) past the newest sample :meth:`at` extrapolates; further: unknown.
    max_gap: the longest gap (s) between two samples interpolated across; wider: unknown.
    height: sample -> height (m), called once per sample a lookup uses (default: the sample
        is the height).
    """

    def __init__(self, span=2.0, max_ahead=0.1, max_gap=0.2, height=float):
        if not (span > 0 and max_ahead >= 0 and max_gap > 0):
            raise ValueError(f'span and max_gap must be > 0 and max_ahead >= 0, got '
                             f'{span}, {max_ahead}, {max_gap}')
        self.span, self.max_ahead, self.max_gap = float(span), float(max_ahead), float(max_gap)
        self._height = height
        self.clear()

    def __len__(self):
        return len(self._stamps)

    @property
    def newest(self):
        """The newest sample's stamp (s), -inf without samples."""
        return self._stamps[-1] if self._stamps else -math.inf

    def clear(self):
        """Forget every sample."""
        self._stamps, self._samples, self._heights = [], [], []   # (heights: None until used)

    def add(self, stamp, sample):
        """Append a sample.  One older than the newest (the clock went back: a restarted
        simulator, a replayed bag) starts the history afresh; a repeated stamp replaces."""
        stamp = float(stamp)
        if not math.isfinite(stamp):
            return
        if self._stamps and stamp < self._stamps[-1]:
            self.clear()
        if self._stamps and stamp == self._stamps[-1]:
            self._samples[-1], self._heights[-1] = sample, None
            return
        self._stamps.append(stamp)
        self._samples.append(sample)
        self._heights.append(None)
        drop = bisect.bisect_left(self._stamps, stamp - self.span)
        if drop:
            del self._stamps[:drop], self._samples[:drop], self._heights[:drop]

    def _height_of(self, i):
        if self._heights[i] is None:
            self._heights[i] = float(self._height(self._samples[i]))
        return self._heights[i]

    def at(self, stamp):
        """The height (m) at ``stamp`` (s), or None where the samples do not tell: before the
        oldest, across a gap wider than ``max_gap``, more than ``max_ahead`` past the newest,
        or from a sample without a finite height."""
        stamps = self._stamps
        if not stamps or stamp < stamps[0]:
            return None
        i = bisect.bisect_left(stamps, stamp)
        if i < len(stamps) and stamps[i] == stamp:
            height = self._height_of(i)
        elif i == len(stamps):            # past the newest
            ahead = stamp - stamps[-1]
            if ahead > self.max_ahead or len(stamps) < 2 or stamps[-1] - stamps[-2] > self.max_gap:
                return None
            last, before = self._height_of(i - 1), self._height_of(i - 2)
            height = last + (last - before) / (stamps[-1] - stamps[-2]) * ahead
        else:
            t0, t1 = stamps[i - 1], stamps[i]
            if t1 - t0 > self.max_gap:
                return None
            h0, h1 = self._height_of(i - 1), self._height_of(i)
            height = h0 + (h1 - h0) * (stamp - t0) / (t1 - t0)
        return height if math.isfinite(height) else None

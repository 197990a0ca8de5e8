"""Gaps in a camera stream, from its stamps (no ROS): frames that went missing on the way."""
import collections

import numpy as np


class FrameGapDetector:
    """Counts frames missing from a stream of stamps (s).

    The frame period is the median of the last ``window`` stamp differences, so the detector
    needs no configured rate and follows a camera that changes it.  A difference above
    ``factor`` periods is a gap of round(difference / period) - 1 missing frames.  A repeated
    stamp is ignored; a stamp that goes back (a restarted source) starts afresh.
    """

    def __init__(self, window=30, factor=1.5):
        self._deltas = collections.deque(maxlen=int(window))
        self.factor = float(factor)
        self._last = None
        self.missing = 0      # frames missing so far
        self.gaps = 0         # gaps seen so far

    @property
    def period(self):
        """Current estimate of the frame period (s), or None before two frames."""
        return float(np.median(self._deltas)) if self._deltas else None

    def update(self, stamp):
        """Take the next frame's stamp (s); return how many frames went missing before it."""
        if self._last is not None and stamp == self._last:
            return 0                       # the same frame again
        last, self._last = self._last, float(stamp)
        if last is None or stamp < last:
            if last is not None:
                self._deltas.clear()
            return 0
        delta, period = stamp - last, self.period
        missing = 0
        if period and delta > self.factor * period:
            missing = max(1, int(round(delta / period)) - 1)
            self.missing += missing
            self.gaps += 1
        else:
            self._deltas.append(delta)
        return missing

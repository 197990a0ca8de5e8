"""Latency statistics shared by the ``bench-*`` commands and the nodes' diagnostics."""
import collections
import threading
import time

import numpy as np


def latency_stats(values_ms):
    """p50 / p99 / max / mean (ms) and the sample count of a list of latencies in ms."""
    if not len(values_ms):
        return {'p50_ms': None, 'p99_ms': None, 'max_ms': None, 'mean_ms': None, 'samples': 0}
    v = np.asarray(values_ms, dtype=float)
    return {'p50_ms': float(np.percentile(v, 50)), 'p99_ms': float(np.percentile(v, 99)),
            'max_ms': float(v.max()), 'mean_ms': float(v.mean()), 'samples': int(v.size)}


def time_calls(fn, runs, warmup=5, period=0.0):
    """Call ``fn`` ``warmup`` times untimed, then ``runs`` times; :func:`latency_stats` of those.

    ``period`` (s) > 0 starts the calls that far apart, as a camera's frames arrive (the CPU
    idles in between), instead of back to back.
    """
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - start))
        if period > 0:
            time.sleep(max(0.0, start + period - time.perf_counter()))
    return latency_stats(times)


class StageTimes:
    """Per-stage durations (ms) of the last ``window`` frames, for diagnostics and benchmarks.

    ``start()`` opens a frame; ``mark(stage)`` closes the stage that ran since the previous
    mark (or since ``start()``, or since ``since``, a ``time.perf_counter()`` value, for a stage
    that began before the frame was taken up, such as the wait in a queue); ``record`` adds a
    duration measured elsewhere.  One thread marks; any thread may read the summary.
    """

    def __init__(self, stages, window=1800):
        self.stages = tuple(stages)
        self._times = {stage: collections.deque(maxlen=int(window)) for stage in self.stages}
        self._last = None
        self._lock = threading.Lock()

    def start(self, since=None):
        self._last = time.perf_counter() if since is None else since

    def mark(self, stage):
        now = time.perf_counter()
        self.record(stage, 1e3 * (now - self._last))
        self._last = now

    def record(self, stage, ms):
        with self._lock:
            self._times[stage].append(float(ms))

    def summary(self):
        """``{stage: latency_stats}`` over the window."""
        with self._lock:
            copies = {stage: list(times) for stage, times in self._times.items()}
        return {stage: latency_stats(times) for stage, times in copies.items()}

    def key_values(self):
        """``[(key, text)]`` of each stage's p50 / p99, for a DiagnosticStatus."""
        pairs = []
        for stage, stats in self.summary().items():
            if stats['samples']:
                pairs.append((f'{stage} ms p50/p99',
                              f"{stats['p50_ms']:.2f}/{stats['p99_ms']:.2f}"))
        return pairs

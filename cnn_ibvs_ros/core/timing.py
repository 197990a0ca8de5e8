"""Latency statistics shared by the ``bench-*`` commands."""
import time

import numpy as np


def latency_stats(values_ms):
    """p50 / p99 / max / mean (ms) and the sample count of a list of latencies in ms."""
    if not len(values_ms):
        return {'p50_ms': None, 'p99_ms': None, 'max_ms': None, 'mean_ms': None, 'samples': 0}
    v = np.asarray(values_ms, dtype=float)
    return {'p50_ms': float(np.percentile(v, 50)), 'p99_ms': float(np.percentile(v, 99)),
            'max_ms': float(v.max()), 'mean_ms': float(v.mean()), 'samples': int(v.size)}


def time_calls(fn, runs, warmup=5):
    """Call ``fn`` ``warmup`` times untimed, then ``runs`` times; :func:`latency_stats` of those."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - start))
    return latency_stats(times)

"""Error statistics of ``cnn_ibvs evaluate`` and the training history."""
import math

import numpy as np

from cnn_ibvs_ros.learning.evaluation import error_stats, format_table


def test_errors_in_mm_and_degrees_and_end_for_end_flips_counted():
    true = np.zeros((4, 4))
    predicted = np.array([[0.001, 0, 0, 0], [0, -0.002, 0, math.radians(2)],
                          [0, 0, 0.004, math.radians(179)], [0, 0, 0, math.radians(-100)]])
    stats = error_stats(predicted, true)
    assert stats['x']['max'] == 1.0 and stats['y']['mae'] == 0.5 and stats['z']['median'] == 0.0
    assert stats['rz']['max'] == 179.0 and stats['rz']['flips'] == 2     # 179 and 100 deg
    assert 'flips (error > 90 deg): 2 of 4 images' in format_table(stats)

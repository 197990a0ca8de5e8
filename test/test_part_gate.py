"""The part gate: a classical estimate counts only while the CNN sees the part."""
import numpy as np
import pytest

from cnn_ibvs_ros.core.estimate import GOAL_CAMERA_FRAME, Estimate
from cnn_ibvs_ros.learning.part_gate import PartGatedEstimator


class FakePartModel:
    reference_frame = 'part'
    min_confidence = 0.5

    def __init__(self, confidence):
        self.confidence = confidence

    def predict_with_validity(self, image):
        return np.zeros((1, 4)), np.array([self.confidence])


class FakeOrb:
    reference_frame = GOAL_CAMERA_FRAME
    has_goal = True

    def __init__(self, valid=True):
        self.valid = valid
        self.goals = 0                   # goal images taken (each replaces the one held)

    def estimate(self, image):
        return Estimate(np.array([0.01, 0.0, 0.0, 0.1]), self.valid, 0.9, GOAL_CAMERA_FRAME,
                        reason='' if self.valid else 'too few matches (3)')

    def estimate_goal(self, image):
        self.goals += 1
        return self.estimate(image)


IMAGE = np.zeros((360, 480, 3), np.uint8)


def test_a_frame_without_the_part_is_refused_with_the_reason():
    gated = PartGatedEstimator(FakeOrb(), FakePartModel(confidence=0.2))
    for estimate in (gated.estimate(IMAGE), gated.estimate_goal(IMAGE)):
        assert not estimate.valid and 'part not (fully) in view' in estimate.reason
        assert estimate.confidence == pytest.approx(0.2)
        assert np.all(np.isinf(estimate.covariance_diagonal()))
    assert gated.goals == 0            # the refused goal image never replaced the one held


def test_with_the_part_in_view_the_estimate_is_the_classical_one():
    gated = PartGatedEstimator(FakeOrb(), FakePartModel(confidence=0.9))
    estimate = gated.estimate(IMAGE)
    assert estimate.valid and estimate.frame == GOAL_CAMERA_FRAME
    np.testing.assert_array_equal(estimate.pose, [0.01, 0.0, 0.0, 0.1])
    assert gated.reference_frame == GOAL_CAMERA_FRAME and gated.has_goal   # the wrapped one's


def test_an_invalid_classical_estimate_keeps_its_own_reason():
    estimate = PartGatedEstimator(FakeOrb(valid=False), FakePartModel(0.9)).estimate(IMAGE)
    assert not estimate.valid and estimate.reason == 'too few matches (3)'


def test_a_model_without_a_part_output_is_refused():
    model = FakePartModel(0.9)
    model.reference_frame = 'base_link'
    with pytest.raises(ValueError, match='part-relative'):
        PartGatedEstimator(FakeOrb(), model)

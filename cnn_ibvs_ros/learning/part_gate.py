"""An estimator whose estimates count only while the CNN sees the part.

The classical baseline (:mod:`cnn_ibvs_ros.learning.classical`) matches the whole image: with
the part taken away the platform's texture still matches the goal image, so it servos back to
where the goal was taught *in the world*.  :class:`PartGatedEstimator` runs a part-relative
CNN's validity head on every image as well and refuses (invalid estimate, with the reason) what
the CNN says shows no part, or not all of it.
"""
import numpy as np

from cnn_ibvs_ros.core.estimate import PART_FRAME, Estimate


class PartGatedEstimator:
    """``estimator`` (any ``estimate`` / ``estimate_goal`` of an image) gated by ``part_model``.

    ``part_model``: a :class:`~cnn_ibvs_ros.learning.checkpoint.PoseEstimator` of a
    part-relative checkpoint (the shipped one); its ``min_confidence`` is the threshold.  Every
    other attribute (``reference_frame``, ``has_goal``, ``set_goal_depth``...) is the wrapped
    estimator's.
    """

    def __init__(self, estimator, part_model):
        if part_model.reference_frame != PART_FRAME:
            raise ValueError(f'the part gate needs a part-relative model (frame '
                             f"'{PART_FRAME}'), got frame '{part_model.reference_frame}'")
        self.estimator = estimator
        self.part_model = part_model

    def __getattr__(self, name):
        return getattr(self.estimator, name)

    def _refusal(self, image):
        """An invalid estimate when the CNN sees no (whole) part in ``image``, else None."""
        confidence = float(self.part_model.predict_with_validity(image)[1][0])
        threshold = self.part_model.min_confidence
        if confidence >= threshold:
            return None
        return Estimate(np.zeros(4), False, confidence, self.estimator.reference_frame,
                        reason=f'part not (fully) in view (CNN confidence {confidence:.2f} < '
                               f'{threshold:.2f})')

    def estimate(self, image):
        """The wrapped estimate, or an invalid one where the CNN sees no (whole) part."""
        return self._refusal(image) or self.estimator.estimate(image)

    def estimate_goal(self, image):
        """As :meth:`estimate`, for the goal image.  A goal without the part is refused before
        the wrapped estimator sees it, so the goal it holds stays the previous one."""
        return self._refusal(image) or self.estimator.estimate_goal(image)

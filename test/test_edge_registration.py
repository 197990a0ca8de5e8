"""Edge points and their registration by a similarity (learning.edge_registration)."""
import math

import cv2
import numpy as np

from cnn_ibvs_ros.learning.edge_registration import edge_points, gradient_pyramid, register

SIZE = (200, 240)    # h, w


def pattern(colour=(200, 60, 40), background=(90, 90, 90)):
    """A filled L-shaped part with a hole: edges in every direction."""
    img = np.full(SIZE + (3,), background, np.uint8)
    cv2.fillPoly(img, [np.array([[80, 60], [170, 60], [170, 100], [120, 100], [120, 140],
                                 [80, 140]], np.int32)], colour)
    cv2.circle(img, (100, 80), 8, background, -1, cv2.LINE_AA)
    return cv2.GaussianBlur(img, (0, 0), 0.7)


def similarity(scale, angle_deg, tx, ty):
    a, b = scale * math.cos(math.radians(angle_deg)), scale * math.sin(math.radians(angle_deg))
    return np.array([[a, -b, tx], [b, a, ty]])


def test_edge_points_lie_on_the_edges_with_their_normals():
    img = pattern()
    points, normals, strength = edge_points(img, np.full(SIZE, 255, np.uint8), max_points=500)
    assert 100 < len(points) <= 500 and np.all(strength > 0)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    on_top = (np.abs(points[:, 1] - 59.5) < 0.6) & (np.abs(points[:, 0] - 125) < 35)   # top edge
    assert on_top.sum() > 10 and np.all(np.abs(np.abs(normals[on_top, 1]) - 1.0) < 0.05)
    nothing = edge_points(np.full(SIZE + (3,), 90, np.uint8), np.full(SIZE, 255, np.uint8))
    assert len(nothing[0]) == 0


def test_a_known_similarity_is_recovered_whatever_the_contrast():
    goal = pattern()
    points, normals, _ = edge_points(goal, np.full(SIZE, 255, np.uint8))
    truth = similarity(1.04, 3.0, -5.0, 4.0)
    # The current image: the same part moved, and another light (darker, polarity reversed).
    current = cv2.warpAffine(pattern(colour=(40, 40, 120), background=(150, 160, 150)), truth,
                             (SIZE[1], SIZE[0]), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE)
    pyramid = gradient_pyramid(current, origin=(0.0, 0.0))
    warp, inliers, rms = register(points, normals, pyramid, np.array([[1.0, 0, 0], [0, 1.0, 0]]))
    assert inliers > 0.9 and rms < 0.4
    moved, expected = (points @ w[:, :2].T + w[:, 2] for w in (warp, truth))
    assert np.max(np.linalg.norm(moved - expected, axis=1)) < 0.2      # px


def test_nothing_to_register_on_is_none():
    points, normals, _ = edge_points(pattern(), np.full(SIZE, 255, np.uint8))
    flat = gradient_pyramid(np.full(SIZE + (3,), 90, np.uint8), origin=(0.0, 0.0))
    assert register(points, normals, flat, np.array([[1.0, 0, 0], [0, 1.0, 0]])) is None

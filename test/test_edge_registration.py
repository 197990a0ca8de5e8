"""Edge points and their registration by a similarity (learning.edge_registration)."""
import math

import cv2
import numpy as np

from cnn_ibvs_ros.learning import edge_registration
from cnn_ibvs_ros.learning.edge_registration import (CHAMFER_CAP, chamfer_starts, colour_gradients,
                                                     edge_points, gradient_pyramid, on_edge,
                                                     orientation_distances, register)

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


def test_on_edge_tells_points_on_an_edge_from_points_beside_it():
    """The top edge of the pattern (y = 59.5) seen by points on it, 0.6 px and 2 px off it
    (normals along y), at full resolution and on a cropped level: within 1 px counts."""
    level = gradient_pyramid(pattern(), origin=(0.0, 0.0), levels=((1, (1.5,)),))[0]
    x = np.arange(100.0, 160.0, 3.0)
    normals = np.tile([0.0, 1.0], (len(x), 1))
    for dy, expected in ((0.0, True), (0.6, True), (-0.6, True), (2.0, False), (-2.0, False)):
        points = np.stack([x, np.full_like(x, 59.5 + dy)], axis=1)
        assert np.all(on_edge(points, normals, level) == expected), dy
    crop = gradient_pyramid(pattern()[40:120, 60:200], origin=(60.0, 40.0), levels=((1, (1.5,)),))
    points = np.stack([x, np.full_like(x, 59.5)], axis=1)
    assert np.all(on_edge(points, normals, crop[0]))
    inside = points[x >= 120] + [0.0, 30.0]                 # (the part's flat colour)
    assert not np.any(on_edge(inside, normals[:len(inside)], crop[0]))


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


def test_an_image_registered_onto_itself_comes_back_to_the_identity():
    # Edges at every sub-pixel phase (the part turned and scaled a little): sampling the
    # gradients between pixels must not pull an edge towards a pixel centre (with bilinear
    # sampling the scale settles 0.2-1.7e-3 off, 0.1-0.5 mm of z at 0.3 m, on renders).
    img = cv2.warpAffine(pattern(), similarity(1.013, 7.0, 3.3, -2.6), (SIZE[1], SIZE[0]),
                         flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    points, normals, _ = edge_points(img, np.full(SIZE, 255, np.uint8))
    pyramid = gradient_pyramid(img, origin=(0.0, 0.0))
    for start in (similarity(0.99, -1.0, 0.4, -0.3), similarity(1.01, 1.0, -0.3, 0.2)):
        warp, inliers, _ = register(points, normals, pyramid, start)
        assert inliers > 0.95
        assert abs(math.hypot(warp[0, 0], warp[1, 0]) - 1.0) < 2e-5     # (bilinear: 1.5e-4)
        moved = points @ warp[:, :2].T + warp[:, 2]
        assert np.max(np.linalg.norm(moved - points, axis=1)) < 0.005     # px (bilinear: 0.02)


def test_the_figures_of_a_settled_fit_are_those_at_its_warp(monkeypatch):
    """The inliers and rms come from the settling pass (no extra pass), yet are what the
    returned warp gives; a looser settled_px stops sooner, a fraction of a pixel away."""
    goal = pattern()
    points, normals, _ = edge_points(goal, np.full(SIZE, 255, np.uint8))
    truth = similarity(1.02, 2.0, 1.5, -1.0)
    current = cv2.warpAffine(goal, truth, (SIZE[1], SIZE[0]), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE)
    pyramid = gradient_pyramid(current, origin=(0.0, 0.0), levels=((1, (3.0, 1.5)),))
    start = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    calls = []
    real = edge_registration._distances

    def counted(*args):
        calls.append(args[-1])
        return real(*args)

    monkeypatch.setattr(edge_registration, '_distances', counted)
    warp, inliers, rms = register(points, normals, pyramid, start, 6, 0.02)
    strict = len(calls)
    calls.clear()
    loose = register(points, normals, pyramid, start, 6, 0.5)
    d = real(points, normals, *pyramid[0][1:4], warp, 1.5)[0]
    on_edge = np.abs(np.nan_to_num(d, nan=np.inf)) <= 1.0
    assert inliers > 0.9 and abs(on_edge.mean() - inliers) <= 2.0 / len(points)
    assert abs(float(np.sqrt(np.mean(d[on_edge] ** 2))) - rms) < 0.02
    assert len(calls) < strict
    moved = [points @ w[:, :2].T + w[:, 2] for w in (warp, loose[0])]
    assert np.max(np.linalg.norm(moved[0] - moved[1], axis=1)) < 0.5       # px


def test_nothing_to_register_on_is_none():
    points, normals, _ = edge_points(pattern(), np.full(SIZE, 255, np.uint8))
    flat = gradient_pyramid(np.full(SIZE + (3,), 90, np.uint8), origin=(0.0, 0.0))
    assert register(points, normals, flat, np.array([[1.0, 0, 0], [0, 1.0, 0]])) is None


def test_orientation_distances_see_only_edges_of_their_orientation():
    gx, gy = colour_gradients(pattern())
    distances = orientation_distances(gx, gy)
    # On the top edge (y = 59.5, gradient vertical: bin 3 of 6) at x = 125, far from any
    # vertical edge (gradient horizontal: bin 0).
    assert distances[3, 59:61, 125].min() == 0.0
    assert distances[0, 60, 125] == CHAMFER_CAP


def test_the_chamfer_search_finds_a_start_the_registration_cannot_reach():
    goal = pattern()
    points, normals, _ = edge_points(goal, np.full(SIZE, 255, np.uint8))
    truth = similarity(1.08, 8.0, 9.0, -8.0)
    current = cv2.warpAffine(pattern(colour=(40, 40, 120), background=(150, 160, 150)), truth,
                             (SIZE[1], SIZE[0]), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE)
    identity = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    pyramid = gradient_pyramid(current, origin=(0.0, 0.0))
    fine = [pyramid[-1][:4] + ((4.0, 3.0, 2.0, 1.5),)]
    moved_truth = points @ truth[:, :2].T + truth[:, 2]

    def error(warp):
        return np.max(np.linalg.norm(points @ warp[:, :2].T + warp[:, 2] - moved_truth, axis=1))

    lost = register(points, normals, fine, identity, 12)        # from identity: out of reach
    assert lost is None or error(lost[0]) > 2.0
    factor, gx, gy, origin, _ = pyramid[0]
    shifts = np.stack(np.meshgrid(*(np.arange(-12.0, 12.5, 3.0),) * 2), -1).reshape(-1, 2)
    starts = chamfer_starts(points, normals, orientation_distances(gx, gy), factor, origin,
                            identity, np.radians(np.arange(-10.0, 10.5, 2.5)),
                            np.arange(0.88, 1.125, 0.04), shifts, keep=2)
    assert len(starts) == 2 and min(error(w) for w in starts) < 8.0    # px, at the part's ends
    # As the fine stage uses them: each refined, the one with the most inliers kept.
    warp, inliers, _ = max((register(points, normals, fine, w, 12) for w in starts),
                           key=lambda r: r[1])
    assert inliers > 0.9 and error(warp) < 0.2


def test_a_prior_weight_keeps_points_whose_edges_moved_from_biasing_the_fit():
    """The hole's edge moved 1 px more than the part (as a shadow's edge inside the part
    moves with the light): its points pull the fit off; weighed 0 they do not, and still count
    as inliers."""
    goal = pattern()
    points, normals, _ = edge_points(goal, np.full(SIZE, 255, np.uint8))
    hole = np.linalg.norm(points - [100.0, 80.0], axis=1) < 12.0
    assert 20 < hole.sum() < len(points) / 4
    moved_hole = np.full(SIZE + (3,), (90, 90, 90), np.uint8)
    cv2.fillPoly(moved_hole, [np.array([[80, 60], [170, 60], [170, 100], [120, 100], [120, 140],
                                        [80, 140]], np.int32)], (200, 60, 40))
    cv2.circle(moved_hole, (101, 80), 8, (90, 90, 90), -1, cv2.LINE_AA)
    pyramid = gradient_pyramid(cv2.GaussianBlur(moved_hole, (0, 0), 0.7), origin=(0.0, 0.0))
    identity = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    errors = {}
    for name, prior in (('plain', None), ('prior', np.where(hole, 0.0, 1.0))):
        warp, inliers, _ = register(points, normals, pyramid, identity, prior=prior)
        assert inliers > 0.9, name
        errors[name] = np.max(np.linalg.norm(points[~hole] @ warp[:, :2].T + warp[:, 2]
                                             - points[~hole], axis=1))
    assert errors['plain'] > 0.08 and errors['prior'] < 0.02, errors

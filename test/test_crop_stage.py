"""The crop stage: a second network on a full-resolution crop around the part
(learning.crop_stage, learning.crop_training)."""
import math
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch

from cnn_ibvs_ros.core.estimate import BASE_FRAME, PART_FRAME, Estimate
from cnn_ibvs_ros.core.pose import wrap_angle
from cnn_ibvs_ros.learning import crop_stage
from cnn_ibvs_ros.learning.checkpoint import CheckpointError, DEFAULT_MODEL_PATH
from cnn_ibvs_ros.learning.classical import default_intrinsics
from cnn_ibvs_ros.learning.crop_stage import (
    SCAN_STRIDE, CropStageEstimator, crop_labels, crop_width, decode_crop_outputs,
    encode_crop_labels, half_turn_crops, load_crop_stage, part_centre_pixel, pose_from_crop,
    take_crop)
from cnn_ibvs_ros.learning.crop_training import crop_windows
from cnn_ibvs_ros.learning.geometric_augment import project_part_points
from cnn_ibvs_ros.learning.network import build_network
from cnn_ibvs_ros.simulation.sim import BLOCK_HEIGHT
from cnn_ibvs_ros.tools import cli

torch.set_num_threads(1)
K = default_intrinsics()


def poses(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.05, 0.05, (n, 2)), rng.uniform(0.23, 0.42, n),
                            rng.uniform(-math.pi, math.pi, n)])


def test_the_part_centre_is_where_the_training_labels_project_it():
    for pose in poses(10):
        uv, depth = part_centre_pixel(pose, K)
        top_centre = np.array([[0.0, 0.0, BLOCK_HEIGHT]])
        np.testing.assert_allclose(uv, project_part_points(top_centre, pose[None], K)[0, 0],
                                   atol=1e-9)
        assert depth == pose[2]


def test_labels_and_poses_are_inverse():
    rng = np.random.default_rng(1)
    for pose in poses(20, seed=1):
        uv, depth = part_centre_pixel(pose, K)
        centre, window_depth = uv + rng.normal(0, 10, 2), depth * math.exp(rng.normal(0, 0.05))
        label = crop_labels(pose, centre, window_depth, K)
        np.testing.assert_allclose(pose_from_crop(label, centre, window_depth, K), pose,
                                   atol=1e-12)
        raw = np.hstack([encode_crop_labels(label[None]), [[0.0]]])
        decoded, validity = decode_crop_outputs(raw)
        np.testing.assert_allclose(decoded[0], label, atol=1e-6)
        assert validity[0] == pytest.approx(0.5)


def test_a_crop_is_centred_on_its_window_and_sized_by_its_depth():
    image = np.zeros((K['height'], K['width'], 3), np.uint8)
    image[170:190, 230:250] = 255             # a 20 px square centred on (239.5, 179.5)
    depth = K['fx'] * crop_stage.EXTENT / 80.0     # a crop 80 px wide
    assert crop_width(depth, K) == pytest.approx(80.0)
    crop = take_crop(image, (239.5, 179.5), depth, K)
    lit = np.argwhere(crop[..., 0] > 127)
    np.testing.assert_allclose(lit.mean(axis=0), [(crop_stage.SIZE - 1) / 2] * 2, atol=0.01)
    assert len(lit) == pytest.approx((20 * crop_stage.SIZE / 80) ** 2, rel=0.1)
    assert take_crop(image, (-500.0, -500.0), depth, K).max() == 0     # outside: black


def test_a_half_turned_crop_is_the_crop_of_the_half_turned_image():
    rng = np.random.default_rng(2)     # a smooth image: OpenCV builds (4.6 on Jazzy, 4.10+)
    coarse = rng.integers(0, 256, (K['height'] // 24, K['width'] // 24, 3), dtype=np.uint8)
    image = cv2.resize(coarse, (K['width'], K['height']), interpolation=cv2.INTER_CUBIC)
    pose = poses(1, seed=3)[0]
    uv, depth = part_centre_pixel(pose, K)
    turned_pose = pose.copy()
    turned_pose[3] = wrap_angle(pose[3] + math.pi)
    turned_uv, _ = part_centre_pixel(turned_pose, K)
    np.testing.assert_allclose(turned_uv, [K['width'] - 1, K['height'] - 1] - uv, atol=1e-9)
    crop = take_crop(image, uv, depth, K)
    turned_crop, turned_label = half_turn_crops(crop[None], crop_labels(pose, uv, depth, K)[None])
    # (equal but for warpAffine's fixed-point rounding of the sample positions, 1/32 px)
    np.testing.assert_allclose(turned_crop[0].astype(int),
                               take_crop(image[::-1, ::-1], turned_uv, depth, K).astype(int),
                               atol=2)
    np.testing.assert_allclose(turned_label[0], crop_labels(turned_pose, turned_uv, depth, K),
                               atol=1e-9)


def test_training_windows_lie_around_the_part_and_anywhere_for_a_negative():
    pose = poses(1, seed=4)[0]
    uv, depth = part_centre_pixel(pose, K)
    offsets = []
    for seed in range(200):
        for centre, d in crop_windows(pose, True, K, np.random.default_rng(seed)):
            offsets.append(crop_labels(pose, centre, d, K))
    offsets = np.array(offsets)
    # At most 25 mm off on the part's plane (the crop is 100 mm wide) and 15 % in depth.
    assert np.abs(offsets[:, :2]).max() <= 0.25 * 1.2
    assert np.abs(offsets[:, 2]).max() <= 0.15 + 1e-9
    assert 0.02 < np.std(offsets[:, 0]) < 0.15
    far = [crop_labels(pose, *crop_windows(pose, False, K, np.random.default_rng(s))[-1], K)
           for s in range(50)]
    assert np.mean(np.abs(np.array(far)[:, :2]).max(axis=1) > 0.2) > 0.5


class StubCNN:
    reference_frame = PART_FRAME
    input_size = (160, 120)

    def __init__(self, pose, confidence):
        self.pose, self.confidence = np.asarray(pose, float), confidence

    def estimate(self, image):
        return Estimate(self.pose, self.confidence >= 0.5, self.confidence, PART_FRAME)

    @staticmethod
    def outside_trained_range(pose):
        return ['z'] if pose[2] > 0.5 else []


class FixedCropNet(torch.nn.Module):
    """A 'crop network' that says the part is where the crop is, with a given validity, and
    records the crops it sees."""

    def __init__(self, label, logit):
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(1))
        self.raw = torch.as_tensor(np.hstack([encode_crop_labels(np.asarray(label)[None])[0],
                                              [logit]]), dtype=torch.float32)
        self.seen = []

    def forward(self, batch):
        self.seen.append(batch.clone())
        return self.raw[None].repeat(len(batch), 1)


def test_the_crop_stage_refines_the_pose_and_decides_validity():
    first = np.array([0.01, -0.02, 0.30, 0.5])
    image = np.full((K['height'], K['width'], 3), 90, np.uint8)
    # The crop network says: the part is 5 % of the crop right of its centre, 2 % nearer.
    net = FixedCropNet([0.05, 0.0, math.log(0.98), 0.6], logit=4.0)
    estimator = CropStageEstimator(StubCNN(first, 0.4), net, K, passes=2, optimize=False)
    estimate = estimator.estimate(image)
    assert estimate.valid and estimate.confidence > 0.98 and estimate.frame == PART_FRAME
    assert len(net.seen) == 2                     # two passes, the second on the first's pose
    once = pose_from_crop([0.05, 0.0, math.log(0.98), 0.6], *part_centre_pixel(first, K), K)
    np.testing.assert_allclose(estimate.pose, pose_from_crop(
        [0.05, 0.0, math.log(0.98), 0.6], *part_centre_pixel(once, K), K), atol=1e-9)
    # A doubting crop network makes the estimate invalid, whatever the first network says.
    doubting = CropStageEstimator(StubCNN(first, 0.99), FixedCropNet([0, 0, 0, 0], -2.0), K,
                                  optimize=False)
    estimate = doubting.estimate(image)
    assert not estimate.valid and 'crop confidence 0.12' in estimate.reason
    assert np.all(np.isinf(estimate.covariance_diagonal()))
    # A sure crop network whose pose leaves the trained range: invalid, as the first network's.
    far = CropStageEstimator(StubCNN(first, 0.9), FixedCropNet([0, 0, math.log(1.8), 0], 4.0),
                             K, passes=1, optimize=False)
    estimate = far.estimate(image)
    assert not estimate.valid and estimate.reason == 'pose outside the trained range in z'


def test_a_smaller_image_is_cropped_as_the_same_camera_resized():
    image = np.zeros((K['height'], K['width'], 3), np.uint8)
    image[150:210, 200:280] = 200
    small = image[::3, ::3].copy()      # 160x120 (pixel centres shifted by a third: < 0.4 px)
    crops = []
    for im in (image, small):
        net = FixedCropNet([0, 0, 0, 0], logit=9.0)
        CropStageEstimator(StubCNN([0.0, 0.0, 0.3, 0.0], 0.9), net, K, passes=1,
                           optimize=False).estimate(im)
        crops.append(net.seen[0][0, 0].numpy())
    lit = [np.argwhere(c > 0) for c in crops]
    np.testing.assert_allclose(lit[1].mean(axis=0), lit[0].mean(axis=0), atol=1.5)


def test_frames_the_first_network_rejects_are_not_looked_at_again():
    net = FixedCropNet([0, 0, 0, 0], logit=9.0)
    estimator = CropStageEstimator(StubCNN([0, 0, 0.3, 0], 0.05), net, K, optimize=False)
    estimate = estimator.estimate(np.zeros((K['height'], K['width'], 3), np.uint8))
    assert not estimate.valid and not net.seen


class BrightMiddleCropNet(torch.nn.Module):
    """A 'crop network' sure of the part where its crop's middle is bright, and that puts the
    part at the crop's centre, heading 0; records the batch sizes it sees."""

    def __init__(self):
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(1))
        self.seen = []

    def forward(self, batch):
        self.seen.append(len(batch))
        middle = batch[:, :, 44:52, 44:52].mean(dim=(1, 2, 3))   # (white 2.0, black -2.0)
        raw = torch.zeros(len(batch), 8)
        raw[:, 3] = raw[:, 5] = 1.0
        raw[:, 7] = 8.0 * (middle - 1.0)
        return raw


def test_a_scan_finds_the_part_anywhere_in_the_image_at_a_known_standoff():
    """The scan tiles the whole image with crops SCAN_STRIDE of their width apart in one
    batch, looks again at the most confident, and puts out the valid ones, best first; the
    first network is not asked.  Nothing valid on a black frame; no crop at all at a
    standoff outside DEPTH_LIMITS."""
    depth = 0.3
    step = SCAN_STRIDE * crop_width(depth, K)
    tiles = [(u, v) for v in np.arange(step / 2, K['height'], step)
             for u in np.arange(step / 2, K['width'], step)]
    part = np.array(tiles[len(tiles) // 2 + 3])       # a tile's centre, far from the first's
    image = np.zeros((K['height'], K['width'], 3), np.uint8)
    lo, hi = np.round(part - 12).astype(int), np.round(part + 12).astype(int)
    image[lo[1]:hi[1], lo[0]:hi[0]] = 255
    net = BrightMiddleCropNet()
    first = StubCNN([0.05, 0.05, 0.3, 0.0], 0.9)
    first.estimate = None                             # (never asked)
    estimator = CropStageEstimator(first, net, K, optimize=False)
    found = estimator.scan(image, depth)
    assert net.seen[0] == len(tiles) and net.seen[1:] == [1, 1, 1]   # keep 3, looked again
    assert found and all(e.valid for e in found)
    assert [e.confidence for e in found] == sorted((e.confidence for e in found), reverse=True)
    centre, seen_depth = part_centre_pixel(found[0].pose, K)
    np.testing.assert_allclose(centre, part, atol=1e-6)
    assert seen_depth == pytest.approx(depth) and found[0].frame == PART_FRAME
    assert estimator.scan(np.zeros_like(image), depth) == []
    net.seen.clear()
    assert estimator.scan(image, 2.0) == [] and not net.seen


def test_bad_inputs_are_refused():
    net = FixedCropNet([0, 0, 0, 0], logit=9.0)
    base = StubCNN([0, 0, 0.3, 0], 0.9)
    base.reference_frame = BASE_FRAME
    with pytest.raises(ValueError, match='part-relative'):
        CropStageEstimator(base, net, K, optimize=False)
    with pytest.raises(ValueError, match='passes'):
        CropStageEstimator(StubCNN([0, 0, 0.3, 0], 0.9), net, K, passes=0, optimize=False)
    with pytest.raises(CheckpointError, match='not a crop-stage checkpoint'):
        load_crop_stage(StubCNN([0, 0, 0.3, 0], 0.9), DEFAULT_MODEL_PATH, device='cpu')


def test_the_shipped_crop_stage_loads_and_sees_the_nominal_part():
    from cnn_ibvs_ros.learning.checkpoint import load_estimator
    from cnn_ibvs_ros.simulation.sim import MH5Sim
    estimator = load_crop_stage(load_estimator(None, device='cpu'), None, device='cpu')
    sim = MH5Sim()
    try:
        sim.reset()
        image, truth = sim.render().copy(), sim.part_relative_camera_pose()
    finally:
        sim.close()
    estimate = estimator.estimate(image)
    assert estimate.valid
    assert np.all(np.abs(estimate.pose[:3] - truth[:3]) < [0.005, 0.005, 0.015])
    assert not estimator.estimate(np.zeros_like(image)).valid
    # Its variances from its validation MAE (sigma = 1.25 MAE), below the first network's.
    assert np.all(estimator.variances < estimator.cnn.variances)
    eager = load_crop_stage(estimator.cnn, None, device='cpu', optimize=False)
    assert estimator._forward is not estimator.crop_net and eager._forward is eager.crop_net
    # The frozen graph fuses and reorders float32 ops: the same pose to ~1e-5 (m, rad).
    np.testing.assert_allclose(eager.estimate(image).pose, estimate.pose, atol=5e-5)


@pytest.fixture(scope='module')
def crop_data(tmp_path_factory):
    """A small part dataset at the camera's full resolution."""
    data = tmp_path_factory.mktemp('crop') / 'data'
    assert cli.main(['collect', '--out', str(data), '--samples', '40', '--seed', '2',
                     '--workers', '1']) == 0
    return data


def test_train_crop_writes_a_crop_stage_checkpoint(crop_data, tmp_path, capsys):
    data = crop_data
    model = tmp_path / 'crop' / 'model.pt'
    assert cli.main(['train-crop', '--dataset', str(data), '--out', str(model), '--epochs', '2',
                     '--batch-size', '8', '--threads', '1', '--device', 'cpu']) == 0
    out = capsys.readouterr().out
    assert 'best epoch' in out and 'false accepts' in out
    assert model.with_name('model.history.csv').is_file()
    assert (data / 'cache' / 'crops96_seed0.npy').is_file()     # the crops, cached
    estimator = load_crop_stage(StubCNN([0, 0, 0.3, 0], 0.9), model, device='cpu')
    assert estimator.crop_net.preset == 'crop' and estimator.crop_net.input_size == (96, 96)
    assert cli.main(['train-crop', '--dataset', str(data), '--out', str(model),
                     '--garbage', '1.5']) == 1
    assert '--garbage must be in [0, 1)' in capsys.readouterr().err


def test_train_crop_can_start_from_a_crop_checkpoint(crop_data, tmp_path, capsys):
    """``train-crop --init``: the weights are the checkpoint's (a learning rate of ~0 leaves
    them so), its path is recorded; a first-network checkpoint is refused with what differs."""
    from cnn_ibvs_ros.learning.checkpoint import load_checkpoint
    first, tuned = tmp_path / 'first.pt', tmp_path / 'tuned.pt'
    common = ['train-crop', '--dataset', str(crop_data), '--epochs', '1', '--batch-size', '8',
              '--threads', '1', '--device', 'cpu', '--no-plot']
    assert cli.main([*common, '--out', str(first)]) == 0
    assert cli.main([*common, '--out', str(tuned), '--init', str(first), '--lr', '1e-12']) == 0
    (before, _), (after, info) = (load_checkpoint(path) for path in (first, tuned))
    for (name, a), b in zip(before.stream.named_parameters(), after.stream.parameters()):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=0, msg=name)
    assert info['metadata']['training']['init'] == str(first)
    capsys.readouterr()
    assert cli.main([*common, '--out', str(tmp_path / 'refused.pt'),
                     '--init', str(DEFAULT_MODEL_PATH)]) == 1
    assert 'its preset default differs' in capsys.readouterr().err
    assert not (tmp_path / 'refused.pt').exists()


def test_the_crop_preset_is_not_a_first_stage_preset(capsys):
    with pytest.raises(SystemExit):
        cli.main(['train', '--dataset', 'x', '--preset', 'crop'])
    assert "invalid choice: 'crop'" in capsys.readouterr().err
    assert build_network('crop', head='part').input_size == (96, 96)


def test_train_crop_under_torchrun_with_two_cpu_processes(crop_data, tmp_path):
    model = tmp_path / 'ddp' / 'model.pt'
    cmd = [sys.executable, '-m', 'torch.distributed.run', '--nproc_per_node', '2',
           '--master_port', str(30500 + os.getpid() % 1000), '-m', 'cnn_ibvs_ros.tools.cli',
           'train-crop', '--dataset', str(crop_data), '--out', str(model), '--epochs', '2',
           '--batch-size', '8', '--threads', '1', '--device', 'cpu', '--no-plot']
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300,
                            env=dict(os.environ, OMP_NUM_THREADS='1'))
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert result.stdout.count('best epoch') == 1              # rank 0 reports, once
    from cnn_ibvs_ros.learning.checkpoint import load_checkpoint
    _, info = load_checkpoint(model)
    assert info['metadata']['training']['processes'] == 2
    assert info['metadata']['stage'] == 'crop'

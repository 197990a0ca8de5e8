"""Network presets, preprocessing, the two-stream error layer and pose normalisation."""
import json
import math

import numpy as np
import pytest
import torch
from torch import nn

from cnn_ibvs_ros.tools import cli
from cnn_ibvs_ros.learning.network import (PRESETS, PoseNet, TwoStreamNet, build_network, preprocess,
                                  resize_images)
from cnn_ibvs_ros.learning.normalization import PoseNormalizer, wrap_angle_any
from cnn_ibvs_ros.core.pose import pose_error, wrap_angle

torch.set_num_threads(1)

RANGES = {'x': (0.35, 0.45), 'y': (-0.05, 0.05), 'z': (0.292, 0.482), 'rz': (-0.61, 0.61)}


def count_parameters(net):
    return sum(p.numel() for p in net.parameters())


def count_layers(net, kind):
    return sum(isinstance(m, kind) for m in net.modules())


@pytest.mark.parametrize('preset', sorted(PRESETS))
def test_presets_have_paper_structure_and_output_four_values(preset):
    net = build_network(preset).eval()
    assert count_layers(net, nn.Conv2d) == 5
    assert count_layers(net, nn.Linear) == 3
    assert count_layers(net, nn.MaxPool2d) >= 3
    width, height = net.input_size
    with torch.no_grad():
        out = net(torch.zeros(2, 3, height, width))
    assert out.shape == (2, 4)


def test_paper_preset_is_alexnet_sized():
    net = build_network('paper')
    convs = [m.out_channels for m in net.modules() if isinstance(m, nn.Conv2d)]
    fcs = [m.out_features for m in net.modules() if isinstance(m, nn.Linear)]
    assert convs == [96, 256, 384, 384, 256]
    assert fcs == [4096, 4096, 4]
    assert net.input_size == (224, 224)
    assert all(m.p == 0.5 for m in net.modules() if isinstance(m, nn.Dropout))
    assert count_layers(net, nn.Dropout) == 2


def test_default_preset_uses_batch_norm_and_is_much_smaller():
    small, paper = build_network('default'), build_network('paper')
    assert count_layers(small, nn.BatchNorm2d) == 5
    assert count_parameters(small) < count_parameters(paper) / 10


def test_unknown_preset_and_too_small_input_are_refused():
    with pytest.raises(ValueError, match='unknown network preset'):
        build_network('huge')
    config = dict(PRESETS['default'], input_size=[8, 8])
    with pytest.raises((ValueError, RuntimeError)):
        PoseNet(config)


def test_preprocess_accepts_single_batch_and_list_of_any_size():
    rng = np.random.default_rng(0)
    single = rng.integers(0, 256, (360, 480, 3), dtype=np.uint8)
    out = preprocess(single, (192, 144))
    assert out.shape == (1, 3, 144, 192) and out.dtype == torch.float32
    batch = rng.integers(0, 256, (3, 90, 120, 3), dtype=np.uint8)
    assert preprocess(batch, (64, 48)).shape == (3, 3, 48, 64)
    mixed = [single, batch[0]]
    assert preprocess(mixed, (64, 48)).shape == (2, 3, 48, 64)
    black = preprocess(np.zeros((10, 10, 3), np.uint8), (10, 10))
    white = preprocess(np.full((10, 10, 3), 255, np.uint8), (10, 10))
    assert torch.allclose(black, torch.full_like(black, -2.0))
    assert torch.allclose(white, torch.full_like(white, 2.0))


def test_preprocess_of_a_pre_resized_image_equals_preprocess_of_the_original():
    image = np.random.default_rng(1).integers(0, 256, (360, 480, 3), dtype=np.uint8)
    cached = resize_images(image, (192, 144))
    assert torch.equal(preprocess(cached, (192, 144)), preprocess(image, (192, 144)))


@pytest.mark.parametrize('bad', [np.zeros((10, 10, 3), np.float32), np.zeros((10, 10), np.uint8),
                                 np.zeros((10, 10, 4), np.uint8)])
def test_preprocess_rejects_non_rgb8(bad):
    with pytest.raises(ValueError, match='uint8 RGB'):
        preprocess(bad, (10, 10))


class LookupStream(nn.Module):
    """Stub stream: normalised pose row 0 for dark images, row 1 for bright ones."""

    def __init__(self, table):
        super().__init__()
        self.table = torch.as_tensor(table, dtype=torch.float32)
        self.input_size = (8, 8)
        self.head_kind = 'pose'

    def forward(self, images):
        return self.table[(images[:, 0, 0, 0] > 0).long()]


def test_two_stream_error_layer_on_known_inputs_wraps_rz():
    normalizer = PoseNormalizer({'x': (0.3, 0.5), 'y': (-0.1, 0.1), 'z': (0.2, 0.4),
                                 'rz': (2.6, 3.6)})
    table = normalizer.normalize(np.array([[0.40, 0.00, 0.30, 3.10],     # goal (dark image)
                                           [0.42, -0.01, 0.35, -3.10]]))  # current (bright)
    model = TwoStreamNet(LookupStream(table), normalizer)
    dark = preprocess(np.zeros((2, 8, 8, 3), np.uint8), (8, 8))
    bright = preprocess(np.full((2, 8, 8, 3), 255, np.uint8), (8, 8))
    e = model(dark, bright).double().numpy()
    expected = pose_error([0.42, -0.01, 0.35, -3.10], [0.40, 0.00, 0.30, 3.10])
    assert expected[3] == pytest.approx(2 * math.pi - 6.2)
    np.testing.assert_allclose(e, np.tile(expected, (2, 1)), atol=1e-5)
    assert torch.allclose(model(dark, dark), torch.zeros(2, 4))


def test_two_stream_shares_one_network_and_identical_images_give_zero_error():
    stream = build_network('default').eval()
    model = TwoStreamNet(stream, PoseNormalizer(RANGES)).eval()
    assert count_layers(model, PoseNet) == 1 and model.stream is stream
    assert count_parameters(model) == count_parameters(stream)
    images = preprocess(np.random.default_rng(2).integers(0, 256, (2, 144, 192, 3), np.uint8),
                        stream.input_size)
    with torch.no_grad():
        assert torch.equal(model(images, images), torch.zeros(2, 4))
        goal, current = images[:1], images[1:]
        expected = TwoStreamNet.error(model.pose(goal), model.pose(current))
        assert torch.equal(model(goal, current), expected)
    # Both inputs drive the one set of weights.
    model.train()
    model(goal, current).abs().sum().backward()
    assert all(p.grad is not None for p in stream.parameters())


def test_torch_wrap_matches_pose_wrap_angle():
    angles = np.array([-3 * math.pi, -math.pi, -3.0, 0.0, 3.0, math.pi, 2 * math.pi + 0.1, 7.0])
    expected = wrap_angle(angles)
    got = wrap_angle_any(torch.tensor(angles, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(got, expected, atol=1e-12)
    assert wrap_angle_any(math.pi) == pytest.approx(math.pi)


def test_normalisation_round_trips_numpy_and_torch():
    normalizer = PoseNormalizer(RANGES)
    poses = np.random.default_rng(3).uniform([0.35, -0.05, 0.292, -0.61],
                                             [0.45, 0.05, 0.482, 0.61], (50, 4))
    n = normalizer.normalize(poses)
    assert np.all(np.abs(n) <= 1.0)
    np.testing.assert_allclose(normalizer.denormalize(n), poses, atol=1e-12)
    nt = normalizer.normalize(torch.tensor(poses))
    np.testing.assert_allclose(nt.numpy(), n, atol=1e-12)
    np.testing.assert_allclose(normalizer.denormalize(nt).numpy(), poses, atol=1e-12)
    lows = np.array([RANGES[n][0] for n in ('x', 'y', 'z', 'rz')])
    highs = np.array([RANGES[n][1] for n in ('x', 'y', 'z', 'rz')])
    np.testing.assert_allclose(normalizer.normalize(lows), -1.0)
    np.testing.assert_allclose(normalizer.normalize(highs), 1.0)
    assert PoseNormalizer.from_dict(normalizer.to_dict()) == normalizer


def test_normalisation_of_rz_cannot_wrap_badly_near_pi():
    normalizer = PoseNormalizer({'x': (0, 1), 'y': (0, 1), 'z': (0, 1),
                                 'rz': (math.pi - 0.6, math.pi + 0.6)})
    pose = np.array([0.5, 0.5, 0.5, -3.0])          # = pi + 0.1416 on the other side of +-pi
    n = normalizer.normalize(pose)
    assert n[3] == pytest.approx((2 * math.pi - 3.0 - math.pi) / 0.6)
    assert normalizer.denormalize(n)[3] == pytest.approx(-3.0)


@pytest.mark.parametrize('ranges', [{'x': (0, 1), 'y': (0, 1), 'z': (0, 1)},
                                    {'x': (1, 0), 'y': (0, 1), 'z': (0, 1), 'rz': (0, 1)},
                                    {'x': (0, 1), 'y': (0, 1), 'z': (0, 1), 'rz': (-4, 4)}])
def test_bad_ranges_are_refused(ranges):
    with pytest.raises(ValueError):
        PoseNormalizer(ranges)


def test_bench_net_prints_json_figures(capsys):
    assert cli.main(['bench-net', '--presets', 'default', '--runs', '3', '--warmup', '1',
                     '--train-iters', '1', '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    figures = report['results'][0]
    assert figures['preset'] == 'default'
    assert figures['net']['p50_ms'] > 0
    assert figures['predict']['p99_ms'] >= figures['predict']['p50_ms']
    assert figures['train']['images_per_s'] > 0


def test_bench_net_times_the_crop_preset_without_a_training_recipe(capsys):
    assert cli.main(['bench-net', '--presets', 'crop', '--runs', '2', '--warmup', '1']) == 0
    out = capsys.readouterr().out
    assert '96x96' in out and 'not measured' in out


def test_part_head_encodes_the_heading_on_the_circle_and_decodes_validity():
    ranges = {'x': (-0.07, 0.07), 'y': (-0.07, 0.07), 'z': (0.23, 0.42), 'rz': (-math.pi, math.pi)}
    stream = build_network('default', head='part').eval()
    assert stream.head_kind == 'part' and stream.head[-1].out_features == 8
    model = TwoStreamNet(stream, PoseNormalizer(ranges))
    poses = np.array([[0.01, -0.02, 0.3, math.pi - 0.01], [0.0, 0.0, 0.25, -math.pi + 0.01]])
    targets = model.encode(poses)
    assert targets.shape == (2, 7)
    np.testing.assert_allclose(targets[:, 3:5], np.stack([np.cos(poses[:, 3]), np.sin(poses[:, 3])], 1))
    np.testing.assert_allclose(targets[:, 5:], np.stack([np.cos(2 * poses[:, 3]), np.sin(2 * poses[:, 3])], 1))
    raw = torch.cat([torch.as_tensor(targets, dtype=torch.float32),
                     torch.tensor([[4.0], [-4.0]])], dim=1)
    decoded, validity = model.decode(raw)
    np.testing.assert_allclose(decoded.numpy(), poses, atol=1e-6)   # both sides of +-pi
    assert validity[0] > 0.98 and validity[1] < 0.02
    torch_targets = model.encode(torch.as_tensor(poses))
    np.testing.assert_allclose(torch_targets.numpy(), targets, atol=1e-12)

"""Checkpoint save / load, the inference API and every bad-checkpoint error."""
import pickle

import numpy as np
import pytest
import torch

from cnn_ibvs_ros.learning import checkpoint
from cnn_ibvs_ros.learning.checkpoint import (DEFAULT_MODEL_PATH, CheckpointError, PoseEstimator,
                                     load_checkpoint, load_estimator, resolve_device,
                                     save_checkpoint)
from cnn_ibvs_ros.learning.network import PRESETS, TwoStreamNet, build_network, preprocess
from cnn_ibvs_ros.learning.normalization import PoseNormalizer

torch.set_num_threads(1)

RANGES = {'x': (0.35, 0.45), 'y': (-0.05, 0.05), 'z': (0.292, 0.482), 'rz': (-0.61, 0.61)}
METADATA = {'scene': {'block_xy_yaw': [0.4, 0.0, 0.0]}, 'metrics': {'val_mae': {'x': 1.5}},
            'intrinsics': {'fx': 434.6, 'width': 480}}


@pytest.fixture(scope='module')
def saved(tmp_path_factory):
    torch.manual_seed(0)
    network = build_network('default').eval()
    path = tmp_path_factory.mktemp('ckpt') / 'model.pt'
    save_checkpoint(path, network, PoseNormalizer(RANGES), METADATA)
    return path, network


@pytest.fixture
def payload(saved):
    return torch.load(saved[0], weights_only=True)


def images(n, shape=(360, 480, 3), seed=0):
    return np.random.default_rng(seed).integers(0, 256, (n,) + shape, dtype=np.uint8)


def test_round_trip_predicts_like_the_saved_network(saved):
    path, network = saved
    estimator = load_estimator(path, device='cpu')
    batch = images(3)
    expected = TwoStreamNet(network, PoseNormalizer(RANGES)).eval().pose(
        preprocess(batch, network.input_size)).detach().double().numpy()
    poses = estimator.predict(batch)
    assert poses.shape == (3, 4) and poses.dtype == np.float64
    np.testing.assert_allclose(poses, expected, atol=1e-6)
    np.testing.assert_allclose(estimator.predict_one(batch[1]), expected[1], atol=1e-6)
    mixed = estimator.predict([batch[0], images(1, (120, 160, 3))[0]])
    assert mixed.shape == (2, 4)


def test_estimator_exposes_input_size_device_and_metadata(saved):
    estimator = load_estimator(saved[0], device='auto')
    assert estimator.input_size == tuple(PRESETS['default']['input_size'])
    assert estimator.device.type in ('cpu', 'cuda')
    meta = estimator.metadata
    assert meta['preset'] == 'default' and meta['metadata'] == METADATA
    assert meta['normalization']['ranges']['z'] == list(RANGES['z'])
    assert 'torch' in meta['versions'] and meta['path'] == str(saved[0])
    assert not estimator.model.training


def test_checkpoint_is_plain_enough_for_weights_only(saved):
    data = torch.load(saved[0], weights_only=True)
    assert data['format'] == checkpoint.FORMAT_NAME
    assert data['format_version'] == checkpoint.FORMAT_VERSION
    assert data['input_size'] == PRESETS['default']['input_size']
    assert all(isinstance(v, torch.Tensor) for v in data['state_dict'].values())


def test_predict_one_rejects_a_batch(saved):
    with pytest.raises(ValueError, match='one'):
        load_estimator(saved[0], 'cpu').predict_one(images(2))


def test_missing_file(tmp_path):
    path = tmp_path / 'nope.pt'
    with pytest.raises(CheckpointError, match='nope.pt: no such checkpoint file'):
        load_estimator(path)


def test_missing_shipped_model_names_the_default_path(tmp_path, monkeypatch):
    missing = tmp_path / 'models' / 'default.pt'
    monkeypatch.setattr(checkpoint, 'DEFAULT_MODEL_PATH', missing)
    for arg in (None, ''):
        with pytest.raises(CheckpointError, match='shipped model') as info:
            load_estimator(arg)
        assert str(missing) in str(info.value)
    assert DEFAULT_MODEL_PATH.parts[-2:] == ('models', 'default.pt')


def test_truncated_file(saved, tmp_path):
    path = tmp_path / 'cut.pt'
    data = saved[0].read_bytes()
    path.write_bytes(data[:len(data) // 2])
    with pytest.raises(CheckpointError, match='cut.pt: not a readable PyTorch checkpoint'):
        load_checkpoint(path)


def test_not_a_checkpoint(tmp_path):
    text = tmp_path / 'notes.pt'
    text.write_text('hello')
    with pytest.raises(CheckpointError, match='notes.pt: not a readable'):
        load_checkpoint(text)
    foreign = tmp_path / 'foreign.pt'
    torch.save({'weights': torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match='foreign.pt: not a cnn_ibvs_ros.checkpoint'):
        load_checkpoint(foreign)
    with pytest.raises(CheckpointError, match='not a file'):
        load_checkpoint(tmp_path)


def test_arbitrary_pickles_are_refused(tmp_path):
    path = tmp_path / 'evil.pt'
    torch.save({'format': checkpoint.FORMAT_NAME, 'obj': PoseNormalizer(RANGES)}, path)
    with pytest.raises(CheckpointError, match='evil.pt: not a readable'):
        load_checkpoint(path)
    raw = tmp_path / 'raw.pt'
    raw.write_bytes(pickle.dumps({'format': checkpoint.FORMAT_NAME}, protocol=2))
    with pytest.raises(CheckpointError, match='raw.pt'):
        load_checkpoint(raw)


@pytest.mark.parametrize('change, message', [
    (lambda p: p.update(format_version=99), 'format version 99'),
    (lambda p: p.update(preset='huge'), "unknown network preset 'huge'"),
    (lambda p: p['config'].update(fc=[128, 128]), 'weights do not fit'),
    (lambda p: p['state_dict'].pop(next(iter(p['state_dict']))), 'weights do not fit'),
    (lambda p: p.pop('normalization'), "missing \\['normalization'\\]"),
    (lambda p: p.update(normalization={'ranges': {'x': [0, 1]}}), 'invalid network config'),
    (lambda p: p.update(input_size=[100, 100]), 'input_size'),
])
def test_incompatible_checkpoints(payload, tmp_path, change, message):
    change(payload)
    path = tmp_path / 'bad.pt'
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match=message) as info:
        load_estimator(path, device='cpu')
    assert 'bad.pt' in str(info.value)


def test_save_is_atomic_and_makes_directories(tmp_path):
    path = tmp_path / 'a' / 'b' / 'm.pt'
    save_checkpoint(path, build_network('default'), PoseNormalizer(RANGES))
    assert path.is_file() and not list(path.parent.glob('*.tmp'))


def test_resolve_device():
    assert resolve_device('cpu') == torch.device('cpu')
    assert resolve_device('auto').type == ('cuda' if torch.cuda.is_available() else 'cpu')
    with pytest.raises(ValueError, match='unknown device'):
        resolve_device('quantum')
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match='CUDA is not available'):
            resolve_device('cuda')


def test_estimator_wraps_a_model_directly():
    model = TwoStreamNet(build_network('default'), PoseNormalizer(RANGES))
    estimator = PoseEstimator(model, {'note': 'untrained'})
    assert estimator.predict(images(1, (144, 192, 3))).shape == (1, 4)


def test_single_cpu_images_take_the_optimized_path_and_failures_stay_eager(saved, monkeypatch):
    path, _ = saved
    estimator = load_estimator(path, device='cpu')
    assert estimator.optimized is not None
    calls = []
    real = estimator.optimized
    estimator.optimized = lambda batch: calls.append(len(batch)) or real(batch)
    estimator.predict_one(images(1)[0])
    estimator.predict(images(2))                       # a batch: the eager model
    assert calls == [1]
    assert load_estimator(path, device='cpu', optimize=False).optimized is None

    def broken(*args, **kwargs):
        raise RuntimeError('tracing failed')
    monkeypatch.setattr(torch.jit, 'trace', broken)
    fallback = load_estimator(path, device='cpu')
    assert fallback.optimized is None
    np.testing.assert_allclose(fallback.predict_one(images(1)[0]),
                               estimator.predict(images(1))[0], atol=1e-6)

"""A tiny collect -> train -> evaluate run through the ``cnn_ibvs`` CLI, and the same training
under ``torchrun`` with two CPU processes (DistributedDataParallel, gloo)."""
import csv
import json
import os
import subprocess
import sys

import numpy as np
import torch

from cnn_ibvs_ros.tools import cli
from cnn_ibvs_ros.learning.checkpoint import DEFAULT_MODEL_PATH, load_estimator
from cnn_ibvs_ros.learning.dataset import Dataset

torch.set_num_threads(1)
BASE_FRAME_MODEL = DEFAULT_MODEL_PATH.parent / 'base_frame.pt'


def test_collect_train_evaluate(tmp_path, capsys):
    data_dir, model = tmp_path / 'data', tmp_path / 'run' / 'model.pt'
    assert cli.main(['collect', '--out', str(data_dir), '--samples', '24', '--seed', '1',
                     '--width', '96', '--height', '72', '--workers', '1']) == 0
    data = Dataset(data_dir)
    assert len(data) == 24 and data.frame == 'part' and not data.valid.all()
    more, other_camera = tmp_path / 'more', tmp_path / 'other_camera'
    assert cli.main(['collect', '--out', str(more), '--samples', '6', '--seed', '3',
                     '--width', '96', '--height', '72', '--workers', '1']) == 0
    assert cli.main(['collect', '--out', str(other_camera), '--samples', '2', '--seed', '4',
                     '--width', '80', '--height', '60', '--workers', '1']) == 0
    capsys.readouterr()
    assert cli.main(['train', '--dataset', str(data_dir), str(other_camera), '--epochs', '1',
                     '--out', str(tmp_path / 'refused.pt')]) == 1
    assert 'differ in their camera intrinsics' in capsys.readouterr().err

    assert cli.main(['train', '--dataset', str(data_dir), str(more), '--out', str(model),
                     '--epochs', '16', '--batch-size', '5', '--val', '4', '--threads', '1',
                     '--device', 'cpu', '--no-geometric']) == 0   # 26 images: let it fit them
    out = capsys.readouterr().out
    assert 'best epoch' in out and 'rz' in out and 'false accepts' in out
    with open(model.with_name('model.history.csv')) as f:
        history = list(csv.DictReader(f))
    assert len(history) == 16
    losses = [float(row['train_loss']) for row in history]
    assert losses[-1] < 0.75 * losses[0], losses   # pose + validity + garbage frames: it falls
    assert model.with_name('model.loss.png').stat().st_size > 0

    estimator = load_estimator(model, device='cpu')
    meta = estimator.metadata['metadata']
    assert meta['dataset']['fingerprint'] == Dataset(data_dir).fingerprint
    assert [d['samples'] for d in meta['datasets']] == [24, 6]
    assert meta['dataset']['samples_used'] == 30 and meta['training']['geometric'] is False
    assert meta['dataset']['spec']['seed'] == 1 and meta['intrinsics']['width'] == 96
    assert set(meta['metrics']['val_mae']) == {'x', 'y', 'z', 'rz'}
    assert meta['frame'] == 'part' and estimator.reference_frame == 'part'

    plot = tmp_path / 'eval.png'
    assert cli.main(['evaluate', '--model', str(model), '--samples', '8', '--seed', '77',
                     '--workers', '1', '--device', 'cpu', '--plot', str(plot), '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['source'] == {'rendered': True, 'seed': 77, 'samples': 8, 'randomize': True,
                                'variant': 'eval', 'negatives': 0.15}
    assert set(report['validity']) >= {'false_accept', 'false_reject', 'garbage_false_accept'}
    assert report['frame'] == 'part'
    assert report['paper_mae'] == {'x': 3.72, 'y': 3.58, 'z': 4.02, 'rz': 3.02}
    for name in ('x', 'y', 'z', 'rz'):
        stats = report['stats'][name]
        assert 0 <= stats['median'] <= stats['max'] and np.isfinite(stats['mae'])
        assert stats['p95'] <= stats['max'] + 1e-9
    assert 0 <= report['stats']['rz']['flips'] <= 8
    assert plot.stat().st_size > 0

    # The fine stage's outline fit at full resolution (its own figures beside the CNN's).
    assert cli.main(['evaluate', '--model', str(model), '--samples', '4', '--seed', '77',
                     '--workers', '1', '--device', 'cpu', '--no-plot', '--garbage', '2',
                     '--method', 'cnn_aligned', '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['method'] == 'cnn_aligned' and set(report['stats']) == {'x', 'y', 'z', 'rz'}
    assert 0 <= report['refined']['images'] <= report['refined']['of'] <= 4
    assert report['validity']['garbage_frames'] == 2     # (the outline check on them too)
    assert 0 <= report['accepted']['images'] <= report['accepted']['of'] == report['refined']['of']
    assert report['crop_model'].endswith('crop.pt')      # from the shipped crop stage's pose

    # The CNN with its crop stage, one image at a time, garbage frames included.
    assert cli.main(['evaluate', '--model', str(model), '--samples', '4', '--seed', '77',
                     '--workers', '1', '--device', 'cpu', '--no-plot', '--garbage', '4',
                     '--method', 'cnn_crop', '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['method'] == 'cnn_crop' and 'garbage_false_accept' in report['validity']
    assert 'refined' not in report

    # The same figures from the stored dataset, as a table.
    assert cli.main(['evaluate', '--model', str(model), '--dataset', str(data_dir),
                     '--no-plot', '--device', 'cpu']) == 0
    captured = capsys.readouterr()
    assert 'paper MAE' in captured.out and '3.72' in captured.out
    assert 'valid estimates on' in captured.out
    assert 'training dataset' in captured.err


def test_training_can_start_from_a_checkpoint(tmp_path, capsys):
    """``train --init``: the weights are the checkpoint's (a learning rate of ~0 leaves them
    so), its path is recorded; another network's checkpoint is refused with what differs."""
    data_dir, first, tuned = tmp_path / 'data', tmp_path / 'first.pt', tmp_path / 'tuned.pt'
    assert cli.main(['collect', '--out', str(data_dir), '--samples', '10', '--seed', '5',
                     '--width', '96', '--height', '72', '--workers', '1']) == 0
    common = ['--dataset', str(data_dir), '--epochs', '1', '--batch-size', '4', '--val', '2',
              '--threads', '1', '--device', 'cpu', '--no-plot', '--no-geometric']
    assert cli.main(['train', *common, '--out', str(first)]) == 0
    assert cli.main(['train', *common, '--out', str(tuned), '--init', str(first),
                     '--lr', '1e-12']) == 0
    before, after = (load_estimator(path, device='cpu') for path in (first, tuned))
    for (name, a), b in zip(before.model.stream.named_parameters(),
                            after.model.stream.parameters()):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=0, msg=name)
    assert after.metadata['metadata']['training']['init'] == str(first)
    assert before.metadata['metadata']['training']['init'] is None
    capsys.readouterr()
    assert cli.main(['train', *common, '--out', str(tmp_path / 'refused.pt'),
                     '--init', str(BASE_FRAME_MODEL)]) == 1
    assert 'differs from this training' in capsys.readouterr().err
    assert not (tmp_path / 'refused.pt').exists()


def test_cli_errors_are_one_line_messages(tmp_path, capsys):
    assert cli.main(['evaluate', '--model', str(tmp_path / 'missing.pt'), '--no-plot']) == 1
    assert 'missing.pt: no such checkpoint file' in capsys.readouterr().err
    assert cli.main(['evaluate', '--model', str(BASE_FRAME_MODEL), '--method', 'cnn_aligned',
                     '--no-plot']) == 1
    assert "needs a part-relative model (frame 'part'), not frame 'base_link'" in \
        capsys.readouterr().err
    assert cli.main(['evaluate', '--method', 'cnn_crop', '--crop-model', 'none',
                     '--no-plot']) == 1
    assert 'needs a crop stage' in capsys.readouterr().err
    assert cli.main(['train', '--dataset', str(tmp_path / 'nothing')]) == 1
    assert 'no such dataset directory' in capsys.readouterr().err


def test_training_under_torchrun_with_two_cpu_processes(tmp_path):
    data_dir, model = tmp_path / 'data', tmp_path / 'ddp' / 'model.pt'
    assert cli.main(['collect', '--out', str(data_dir), '--samples', '16', '--seed', '2',
                     '--width', '96', '--height', '72', '--workers', '1']) == 0
    cmd = [sys.executable, '-m', 'torch.distributed.run', '--nproc_per_node', '2',
           '--master_port', str(29500 + os.getpid() % 1000), '-m', 'cnn_ibvs_ros.tools.cli', 'train',
           '--dataset', str(data_dir), '--out', str(model), '--epochs', '2', '--batch-size', '4',
           '--val', '4', '--threads', '1', '--device', 'cpu', '--no-plot']
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300,
                            env=dict(os.environ, OMP_NUM_THREADS='1'))
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert 'on 2 processes' in result.stdout                 # rank 0 reports, once
    assert result.stdout.count('best epoch') == 1
    estimator = load_estimator(model, device='cpu')
    assert estimator.metadata['metadata']['training']['processes'] == 2
    assert estimator.metadata['metadata']['training']['geometric'] is True   # part data: on
    with open(model.with_name('model.history.csv')) as f:
        assert len(list(csv.DictReader(f))) == 2

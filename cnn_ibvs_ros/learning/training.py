"""``cnn_ibvs train``: fit the pose CNN to a dataset written by ``cnn_ibvs collect``.

The head follows the dataset's label frame (:mod:`cnn_ibvs_ros.learning.network`): ``base`` datasets
train the paper's 4-output head with MSE on per-DOF normalised poses
(:mod:`cnn_ibvs_ros.learning.normalization`); ``part`` datasets train the part-relative head: MSE on
normalised x, y, z and (cos Rz, sin Rz) of the valid images plus a binary cross-entropy on the
validity logit of every image, with synthetic garbage frames (noise, black, white, flat colours,
gradients) mixed into every batch as extra negatives (``--garbage``, default 4 %).  A seeded
shuffle holds out ``--val`` samples (default 5 %, the paper's 20 of 400); the checkpoint with
the lowest validation loss is kept.

Runs unchanged under ``torchrun --nproc_per_node N`` (DistributedDataParallel; gloo on CPUs,
nccl on GPUs): each process trains on its share of every epoch with batch ``batch_size / N``,
rank 0 validates, writes the checkpoint and shows the progress bars (with an ETA).  Two
recipes:

- ``paper`` (with ``--preset paper``): exactly the paper's training: SGD, lr 0.0005, weight
  decay 0.001, batch 20, 100 epochs, constant rate, no augmentation.  The paper does not state
  a momentum; 0.9 (AlexNet's and Caffe's usual value) is used, ``--momentum 0`` gives plain SGD.
- ``default``: AdamW (lr 3e-3 peak, weight decay 1e-4) with a OneCycle schedule, batch 32.
  ``--augment`` adds photometric jitter that leaves labels unchanged (brightness, contrast,
  colour gain, pixel noise).  It is off by default: on clean simulator images, augmentation together with
  dropout 0.1 left the validation MAE about 1.7x higher after the same 8 epochs.  Use it with
  ``collect --randomize`` datasets or for images that differ from the renders.

Part datasets also get geometric augmentation (``--geometric``, on by default for them):
half turns and zoom-ins of the images with the exact poses they imply
(:mod:`cnn_ibvs_ros.learning.geometric_augment`), so the network sees every scene at more
headings and standoffs.  ``--dataset`` takes several directories, trained on as one.
``--init CHECKPOINT`` starts from a checkpoint's weights instead of a random init (fine-tuning,
e.g. the shipped model on more varied data): the same preset, head and pose ranges, else an
error says which differs.

Next to the checkpoint ``<out>`` it writes ``<out stem>.history.csv`` (per-epoch loss, validation
MAE per DOF in mm / deg, learning rate, time) and ``<out stem>.loss.png``.
"""
import argparse
import csv
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from cnn_ibvs_ros.learning.checkpoint import (PoseEstimator, add_torch_arguments, apply_torch_arguments,
                                     resolve_device, save_checkpoint)
from cnn_ibvs_ros.learning.dataset import Dataset, DatasetError
from cnn_ibvs_ros.learning.dataset_collect import synthetic_garbage
from cnn_ibvs_ros.learning.geometric_augment import (half_turn_images, half_turn_poses,
                                                      zoom_factors, zoom_poses, zoomed_images)
from cnn_ibvs_ros.learning.evaluation import (UNITS, error_stats, format_mae, predict_in_batches,
                                     validity_stats)
from cnn_ibvs_ros.learning.network import (VALIDITY_OUTPUT, TwoStreamNet, build_network,
                                  preprocess, resize_images)
from cnn_ibvs_ros.learning.normalization import PoseNormalizer
from cnn_ibvs_ros.core.pose import DOF_NAMES

RECIPES = {
    'paper': {'optimizer': 'sgd', 'lr': 5e-4, 'momentum': 0.9, 'weight_decay': 1e-3,
              'batch_size': 20, 'epochs': 100, 'schedule': 'constant', 'augment': False},
    'default': {'optimizer': 'adamw', 'lr': 3e-3, 'momentum': 0.9, 'weight_decay': 1e-4,
                'batch_size': 32, 'epochs': 100, 'schedule': 'onecycle', 'augment': False,
                'geometric': False},
}
VAL_FRACTION = 0.05
VALIDITY_WEIGHT = 0.05   # weight of the validity cross-entropy against the pose MSE
GARBAGE_FRACTION = 0.04  # share of each batch replaced by synthetic garbage frames (part head)


def augment(batch, generator):
    """Label-preserving photometric jitter of a preprocessed (N, 3, H, W) batch, in place."""
    n = batch.shape[0]
    shape = (n, 1, 1, 1)

    def uniform(low, high, size):
        return torch.rand(size, generator=generator, device='cpu').to(batch.device) \
            * (high - low) + low

    mean = batch.mean(dim=(1, 2, 3), keepdim=True)
    batch.sub_(mean).mul_(uniform(0.8, 1.2, shape)).add_(mean)             # contrast
    batch.add_(uniform(-0.3, 0.3, shape))                                 # brightness
    batch.mul_(uniform(0.95, 1.05, (n, 3, 1, 1)))                         # colour gain
    noise = torch.randn(batch.shape, generator=generator, device='cpu').to(batch.device)
    batch.add_(noise.mul_(uniform(0.0, 0.06, shape)))                     # sensor noise
    return batch


def geometric_batch(model, idx, images, zoomed, poses, zoomed_poses, rng):
    """A batch where each image is, with odds 1/2 each, zoomed in and half turned
    (:mod:`cnn_ibvs_ros.learning.geometric_augment`); returns (images, encoded targets)."""
    zoom = rng.random(len(idx)) < 0.5
    turn = rng.random(len(idx)) < 0.5
    batch = np.where(zoom[:, None, None, None], zoomed[idx], images[idx])
    batch[turn] = half_turn_images(batch[turn])
    batch_poses = np.where(zoom[:, None], zoomed_poses[idx], poses[idx])
    batch_poses[turn] = half_turn_poses(batch_poses[turn])
    return batch, torch.as_tensor(model.encode(batch_poses), dtype=torch.float32)


def open_datasets(dirs):
    """The datasets at ``dirs`` (one path or several), checked to share frame, ranges and camera."""
    dirs = [dirs] if isinstance(dirs, (str, os.PathLike)) else list(dirs)
    if not dirs:
        raise ValueError('no dataset given')
    datasets = [Dataset(d) for d in dirs]
    first = datasets[0]
    for other in datasets[1:]:
        for what, get in (('label frame', lambda d: d.frame),
                          ('pose ranges', lambda d: d.pose_ranges),
                          ('camera intrinsics', lambda d: d.metadata['intrinsics'])):
            if get(other) != get(first):
                raise ValueError(f'{other.directory} and {first.directory} differ in their '
                                 f'{what}: {get(other)} vs {get(first)}')
    return datasets


def make_optimizer(params, recipe, steps_per_epoch):
    """Optimizer and per-batch LR scheduler of a recipe."""
    if recipe['optimizer'] == 'sgd':
        optimizer = torch.optim.SGD(params, lr=recipe['lr'], momentum=recipe['momentum'],
                                    weight_decay=recipe['weight_decay'])
    else:
        optimizer = torch.optim.AdamW(params, lr=recipe['lr'], weight_decay=recipe['weight_decay'])
    total = max(1, recipe['epochs'] * steps_per_epoch)
    if recipe['schedule'] == 'onecycle':
        scheduler = torch.optim.lr_scheduler.OneCycleLR(optimizer, max_lr=recipe['lr'],
                                                        total_steps=total, pct_start=0.15)
    elif recipe['schedule'] == 'cosine':
        scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=total)
    else:
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: 1.0)
    return optimizer, scheduler


def split_indices(count, val_count, seed):
    """Seeded shuffle -> (train indices, validation indices)."""
    order = np.random.default_rng(seed).permutation(count)
    return np.sort(order[val_count:]), np.sort(order[:val_count])


def batch_loss(model, raw, targets, valid):
    """Loss of raw network outputs: MSE (pose head) or masked pose MSE + validity BCE."""
    if model.stream.head_kind == 'pose':
        return nn.functional.mse_loss(raw, targets)
    per_sample = ((raw[:, :VALIDITY_OUTPUT] - targets) ** 2).mean(dim=1)
    pose_loss = (per_sample * valid).sum() / valid.sum().clamp(min=1.0)
    validity = nn.functional.binary_cross_entropy_with_logits(raw[:, VALIDITY_OUTPUT], valid)
    return pose_loss + VALIDITY_WEIGHT * validity


def train_step(model, stream, images, targets, valid, optimizer, scheduler, generator=None):
    """One optimisation step on a batch of uint8 images: returns the batch loss.

    ``model`` is the TwoStreamNet (head and normalisation), ``stream`` the module that runs the
    forward pass (its PoseNet, or the DistributedDataParallel wrapper of it).  ``generator`` (a
    torch.Generator) switches on :func:`augment`.
    """
    device = next(stream.parameters()).device
    batch = preprocess(images, model.input_size, device)
    if generator is not None:
        augment(batch, generator)
    loss = batch_loss(model, stream(batch), targets.to(device), valid.to(device))
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    scheduler.step()
    return loss.item()


def validation_loss(model, predicted, validity, poses, valid):
    """Loss of validation predictions, on the same scale as :func:`batch_loss` (numpy)."""
    encoded = model.encode(predicted) - model.encode(poses)
    if model.stream.head_kind == 'pose':
        return float(np.mean(encoded ** 2))
    pose_loss = float(np.mean(encoded[valid] ** 2)) if valid.any() else 0.0
    p = np.clip(validity, 1e-6, 1 - 1e-6)
    bce = float(-np.mean(np.where(valid, np.log(p), np.log(1 - p))))
    return pose_loss + VALIDITY_WEIGHT * bce


class Distributed:
    """The torchrun environment (WORLD_SIZE, RANK, LOCAL_RANK); one process when absent."""

    def __init__(self, device):
        self.world = int(os.environ.get('WORLD_SIZE', '1'))
        self.rank = int(os.environ.get('RANK', '0'))
        self.device = device
        if self.world > 1:
            import torch.distributed as dist
            if device.type == 'cuda':
                self.device = torch.device('cuda', int(os.environ.get('LOCAL_RANK', '0')))
                torch.cuda.set_device(self.device)
            dist.init_process_group('nccl' if device.type == 'cuda' else 'gloo')

    @property
    def main(self):
        return self.rank == 0

    def wrap(self, module):
        if self.world == 1:
            return module
        from torch.nn.parallel import DistributedDataParallel
        return DistributedDataParallel(
            module, device_ids=[self.device.index] if self.device.type == 'cuda' else None)

    def share(self, order):
        """This process's equal share of an epoch's sample order."""
        per = len(order) // self.world
        return order[self.rank::self.world][:per]

    def barrier(self):
        if self.world > 1:
            import torch.distributed as dist
            dist.barrier()

    def close(self):
        if self.world > 1:
            import torch.distributed as dist
            dist.destroy_process_group()


class TrainingLog:
    """The per-epoch history of a training run to ``out`` and its best epoch: writes
    ``<out stem>.history.csv`` every epoch and the loss plot at the end."""

    def __init__(self, out):
        self.out = Path(out)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.history_path = self.out.with_name(self.out.stem + '.history.csv')
        self.plot_path = self.out.with_name(self.out.stem + '.loss.png')
        self.history, self.best, self.start = [], None, time.monotonic()

    def record(self, epoch, train_loss, val_loss, stats, checks, lr, save):
        """Log an epoch; ``save(best)`` writes the checkpoint when its validation loss is the
        lowest so far.  Returns the progress bar's summary."""
        self.history.append({'epoch': epoch, 'train_loss': train_loss, 'val_loss': val_loss,
                             **{f'val_mae_{n}': stats[n]['mae'] for n in DOF_NAMES},
                             **{f'val_{k}': v for k, v in checks.items()},
                             'lr': lr, 'seconds': round(time.monotonic() - self.start, 2)})
        if self.best is None or val_loss < self.best['val_loss']:
            self.best = {'epoch': epoch, 'val_loss': val_loss, 'val_stats': stats,
                         'validity': checks}
            save(self.best)
        write_history(self.history_path, self.history)
        return f'loss {train_loss:.2e} val {val_loss:.2e} | {format_mae(stats)}'

    def summary(self, plot, epochs, processes):
        """The run's summary dict (plotting the losses first when ``plot``)."""
        if plot:
            plot_history(self.plot_path, self.history)
        best = self.best
        return {'checkpoint': str(self.out), 'history': str(self.history_path),
                'plot': str(self.plot_path) if plot else None, 'best_epoch': best['epoch'],
                'val_loss': best['val_loss'], 'val_stats': best['val_stats'],
                'validity': best['validity'], 'first_train_loss': self.history[0]['train_loss'],
                'last_train_loss': self.history[-1]['train_loss'],
                'seconds': round(time.monotonic() - self.start, 1), 'epochs': epochs,
                'processes': processes}


def write_history(path, history):
    """Write the per-epoch history as CSV."""
    with open(path, 'w', newline='') as f:
        writer = csv.DictWriter(f, fieldnames=list(history[0]))
        writer.writeheader()
        writer.writerows(history)


def plot_history(path, history):
    """Loss curves and validation MAE per DOF over epochs -> PNG."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    epochs = [h['epoch'] for h in history]
    fig, (ax_loss, ax_mae) = plt.subplots(1, 2, figsize=(11, 4))
    ax_loss.semilogy(epochs, [h['train_loss'] for h in history], label='train')
    ax_loss.semilogy(epochs, [h['val_loss'] for h in history], label='validation')
    ax_loss.set(xlabel='epoch', ylabel='MSE (normalised)', title='loss')
    ax_loss.legend()
    for name in DOF_NAMES:
        ax_mae.semilogy(epochs, [h[f'val_mae_{name}'] for h in history],
                        label=f'{name} ({UNITS[name]})')
    ax_mae.set(xlabel='epoch', ylabel='MAE', title='validation MAE (mm / deg)')
    ax_mae.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def train(dataset_dir, out, preset='default', samples=None, val=None, seed=0, device='auto',
          progress=True, plot=True, garbage=None, init=None, **recipe_overrides):
    """Train a PoseNet of ``preset`` on a dataset; write the best checkpoint to ``out``.

    ``recipe_overrides`` replace entries of ``RECIPES[preset]`` (None values are ignored);
    ``garbage`` is the share of synthetic garbage frames per batch (part head only);
    ``init``: a checkpoint whose weights the network starts from (see the module docstring).
    Returns a summary dict (best epoch, validation metrics, timings, file paths); under
    torchrun only rank 0 returns one (the others return None).
    """
    from tqdm import tqdm
    recipe = dict(RECIPES[preset])
    unknown = set(recipe_overrides) - set(recipe)
    if unknown:
        raise ValueError(f'unknown training option(s) {sorted(unknown)}')
    datasets = open_datasets(dataset_dir)
    data = datasets[0]
    head = 'part' if data.frame == 'part' else 'pose'
    if head == 'part':
        recipe['augment'] = True   # part datasets are randomised: jitter them further
        recipe['geometric'] = True
    recipe.update({k: v for k, v in recipe_overrides.items() if v is not None})
    garbage = GARBAGE_FRACTION if garbage is None else float(garbage)
    if not 0.0 <= garbage < 1.0:
        raise ValueError(f'--garbage must be in [0, 1), got {garbage}')
    total = sum(len(d) for d in datasets)
    count = total if samples is None else int(samples)
    if not 2 <= count <= total:
        raise ValueError(f'--samples must be in 2..{total} (the dataset size), got {count}')
    if recipe['geometric'] and head != 'part':
        raise ValueError('--geometric needs a part dataset (collect --frame part)')
    val_count = max(1, round(VAL_FRACTION * count)) if val is None else int(val)
    if not 1 <= val_count < count:
        raise ValueError(f'--val must be in 1..{count - 1}, got {val_count}')
    dist = Distributed(resolve_device(device))
    device = dist.device
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    garbage_rng = np.random.default_rng([seed, dist.rank])
    geometric_rng = np.random.default_rng([seed, dist.rank, 1])
    progress = progress and dist.main

    network = build_network(preset, head=head)
    normalizer = PoseNormalizer(data.pose_ranges)
    if init is not None:
        load_initial_weights(network, normalizer, init, preset)
    model = TwoStreamNet(network, normalizer).to(device)
    stream = dist.wrap(network)
    images = np.concatenate([d.images(resize_images, network.input_size, progress=progress)
                             for d in datasets])[:count]
    poses = np.concatenate([d.poses for d in datasets])[:count]
    valid = np.concatenate([d.valid for d in datasets])[:count]
    zoomed = zoomed_poses = None
    if recipe['geometric']:
        factors = [zoom_factors(d.poses, d.valid, d.metadata['intrinsics'],
                                d.pose_ranges['z'][0], np.random.default_rng([seed, k]))
                   for k, d in enumerate(datasets)]
        zoomed = np.concatenate([zoomed_images(d, f, resize_images, network.input_size, progress)
                                 for d, f in zip(datasets, factors)])[:count]
        zoomed_poses = zoom_poses(poses, np.concatenate(factors)[:count])
    targets = torch.as_tensor(model.encode(poses), dtype=torch.float32)
    valid_t = torch.as_tensor(valid, dtype=torch.float32)
    train_idx, val_idx = split_indices(count, val_count, seed)
    batch_size = max(1, recipe['batch_size'] // dist.world)
    n_garbage = int(round(garbage * batch_size)) if head == 'part' else 0
    steps = math.ceil(len(dist.share(train_idx)) / batch_size)
    optimizer, scheduler = make_optimizer(network.parameters(), recipe, steps)
    estimator = PoseEstimator(model, {})
    augment_generator = generator if recipe['augment'] else None
    val_valid = valid[val_idx]

    log = TrainingLog(out)
    bar = tqdm(range(1, recipe['epochs'] + 1), desc=f'train {preset}', unit='epoch',
               disable=not progress)
    for epoch in bar:
        model.train()
        order = dist.share(train_idx[torch.randperm(len(train_idx), generator=generator).numpy()])
        total = 0.0
        for first in tqdm(range(0, len(order), batch_size), leave=False,
                          desc=f'epoch {epoch}', unit='batch', disable=not progress):
            idx = order[first:first + batch_size]
            batch_images, batch_targets, batch_valid = images[idx], targets[idx], valid_t[idx]
            if zoomed is not None:
                batch_images, batch_targets = geometric_batch(
                    model, idx, images, zoomed, poses, zoomed_poses, geometric_rng)
            if n_garbage:
                batch_images = np.concatenate(
                    [batch_images, synthetic_garbage(n_garbage, network.input_size, garbage_rng)])
                batch_targets = torch.cat([batch_targets, batch_targets[:n_garbage]])
                batch_valid = torch.cat([batch_valid, torch.zeros(n_garbage)])
            total += len(idx) * train_step(model, stream, batch_images, batch_targets,
                                           batch_valid, optimizer, scheduler, augment_generator)
        train_loss = total / len(order)
        if dist.main:
            predicted, validity = predict_in_batches(estimator, images[val_idx])
            val_loss = validation_loss(model, predicted, validity, poses[val_idx], val_valid)
            stats = error_stats(predicted[val_valid], poses[val_idx][val_valid])
            checks = validity_stats(validity, val_valid) if head == 'part' else {}
            bar.set_postfix_str(log.record(
                epoch, train_loss, val_loss, stats, checks, optimizer.param_groups[0]['lr'],
                lambda best: save_checkpoint(log.out, network, normalizer, _checkpoint_metadata(
                    datasets, count, val_count, seed, dict(recipe, init=init and str(init)),
                    device, best, train_loss, dist.world))))
        dist.barrier()
    bar.close()
    dist.close()
    if not dist.main:
        return None
    return dict(log.summary(plot, recipe['epochs'], dist.world), train_samples=len(train_idx),
                val_samples=val_count)


def load_initial_weights(network, normalizer, path, preset):
    """Copy a checkpoint's weights into ``network`` (``--init``); ValueError if it is another
    network (preset, layers or pose ranges)."""
    from cnn_ibvs_ros.learning.checkpoint import CheckpointError, load_checkpoint
    try:
        model, info = load_checkpoint(path)
    except CheckpointError as exc:
        raise ValueError(f'--init: {exc}') from None
    theirs, ours = model.normalizer.to_dict(), normalizer.to_dict()
    for what, mine, other in (('preset', preset, info['preset']),
                              ('config', network.config, model.stream.config),
                              ('pose ranges', ours, theirs)):
        if mine != other:
            raise ValueError(f'--init {path}: its {what} {other} differs from this '
                             f"training's {mine}")
    network.load_state_dict(model.stream.state_dict())


def _checkpoint_metadata(datasets, count, val_count, seed, recipe, device, best, train_loss,
                         processes=1):
    data = datasets[0]
    meta = data.metadata
    return {
        'frame': data.frame,
        'pose_ranges': meta['pose_ranges'],
        'scene': meta['scene'],
        'intrinsics': meta['intrinsics'],
        'dataset': {'path': str(data.directory), 'fingerprint': data.fingerprint,
                    'spec': meta['spec'], 'samples_used': count, 'val_samples': val_count},
        'datasets': [{'path': str(d.directory), 'fingerprint': d.fingerprint, 'samples': len(d)}
                     for d in datasets],
        'training': dict(recipe, seed=seed, device=str(device), threads=torch.get_num_threads(),
                         processes=processes),
        'metrics': {'epoch': best['epoch'], 'val_loss': best['val_loss'], 'train_loss': train_loss,
                    'validity': best['validity'],
                    'val_mae': {n: best['val_stats'][n]['mae'] for n in DOF_NAMES},
                    'units': dict(UNITS)},
    }


def add_arguments(parser):
    parser.add_argument('--dataset', required=True, type=Path, nargs='+',
                        help='dataset directory (collect); several are trained on as one (same '
                             'label frame, pose ranges and camera)')
    parser.add_argument('--out', type=Path, default=None,
                        help='checkpoint to write (default: runs/<preset>/model.pt)')
    parser.add_argument('--preset', choices=sorted(RECIPES), default='default',
                        help='network and recipe preset (default: %(default)s)')
    parser.add_argument('--samples', type=int, help='use the first N samples (default: all)')
    parser.add_argument('--val', type=int, help='held-out samples (default: 5%% of --samples)')
    parser.add_argument('--epochs', type=int, help='epochs (default: 100 for both recipes)')
    parser.add_argument('--batch-size', type=int, help='batch size (paper 20, default 32)')
    parser.add_argument('--lr', type=float, help='(peak) learning rate (paper 5e-4, default 3e-3)')
    parser.add_argument('--weight-decay', type=float,
                        help='weight decay (paper 1e-3, default 1e-4)')
    parser.add_argument('--momentum', type=float, help='SGD momentum (paper recipe: 0.9)')
    parser.add_argument('--optimizer', choices=['sgd', 'adamw'], help='optimizer')
    parser.add_argument('--schedule', choices=['constant', 'cosine', 'onecycle'],
                        help='learning-rate schedule')
    parser.add_argument('--augment', action=argparse.BooleanOptionalAction, default=None,
                        help='label-preserving photometric augmentation (default: on for part '
                             'datasets, off for base datasets)')
    parser.add_argument('--geometric', action=argparse.BooleanOptionalAction, default=None,
                        help='half turns and zoom-ins of the images with the poses they imply '
                             '(default: on for part datasets; needs one)')
    parser.add_argument('--garbage', type=float,
                        help=f'share of synthetic garbage frames per batch, part datasets '
                             f'(default {GARBAGE_FRACTION})')
    parser.add_argument('--seed', type=int, default=0,
                        help='seed of split, init and shuffling (default: 0)')
    add_torch_arguments(parser)
    parser.add_argument('--no-plot', action='store_true', help='skip the loss-curve PNG')
    parser.add_argument('--init', type=Path, default=None,
                        help='start from this checkpoint\'s weights (fine-tuning; same preset, '
                             'head and pose ranges)')


def run(args):
    out = args.out or Path('runs') / args.preset / 'model.pt'
    try:
        apply_torch_arguments(args)
        result = train(args.dataset, out, preset=args.preset, samples=args.samples, val=args.val,
                       seed=args.seed, device=args.device, plot=not args.no_plot,
                       epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                       weight_decay=args.weight_decay, momentum=args.momentum,
                       optimizer=args.optimizer, schedule=args.schedule, augment=args.augment,
                       geometric=args.geometric, garbage=args.garbage, init=args.init)
    except (ValueError, DatasetError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    if result is None:   # a torchrun worker other than rank 0
        return 0
    stats = result['val_stats']
    print(f'best epoch {result["best_epoch"]}/{result["epochs"]} in {result["seconds"]} s'
          f'{" on %d processes" % result["processes"] if result["processes"] > 1 else ""}; '
          f'validation ({result["val_samples"]} images) MAE: {format_mae(stats)}')
    if result['validity']:
        v = result['validity']
        print(f'validity: false accepts {v["false_accept"]:.2%} of negatives, '
              f'false rejects {v["false_reject"]:.2%} of positives')
    print(f'checkpoint {result["checkpoint"]}, history {result["history"]}'
          + (f', plot {result["plot"]}' if result['plot'] else ''))
    return 0

"""``cnn_ibvs train-crop``: the crop network of :mod:`~cnn_ibvs_ros.learning.crop_stage`.

Trained on the full-resolution images of part datasets (``cnn_ibvs collect``), each giving
:data:`CROPS_PER_IMAGE` crops where the first network would take them: on the part's true
centre moved by an error drawn like the first network's (x, y 6 mm rms, 15 mm for one crop in
five, at most 25 mm; the standoff 5 % rms, at most 15 %) and, for an image whose part is not
(fully) in view, one crop anywhere in it.  The labels are exact
(:func:`~cnn_ibvs_ros.learning.crop_stage.crop_labels`); a crop is valid where its image's
part is in view and the part's centre lies within ``MAX_CENTRE_OFFSET`` of the crop's.  The
crops are cached in the dataset's ``cache/`` (keyed by the seed).

The recipe is the first network's: AdamW with a OneCycle schedule, photometric jitter, half
turns (the crop and its labels turned), synthetic garbage frames as extra negatives; a seeded
5 % of the images (all their crops) is held out, and the checkpoint with the lowest validation
loss is kept, with its validation MAE decoded to part-frame poses (mm / deg).  ``--init``
starts from a crop checkpoint's weights (fine-tuning, e.g. the shipped crop stage on renders of
another camera), as ``cnn_ibvs train --init``.  Runs unchanged
under ``torchrun --nproc_per_node N``, as ``cnn_ibvs train``.
"""
import math
import sys
from pathlib import Path

import numpy as np
import torch

from cnn_ibvs_ros.core.pose import DOF_NAMES
from cnn_ibvs_ros.learning.checkpoint import (add_torch_arguments, apply_torch_arguments,
                                              resolve_device, save_checkpoint)
from cnn_ibvs_ros.learning.crop_stage import (
    EXTENT, LOG_DEPTH_SCALE, MAX_CENTRE_OFFSET, OFFSET_SCALE, SIZE, crop_labels,
    decode_crop_outputs, encode_crop_labels, half_turn_crops, part_centre_pixel, pose_from_crop,
    take_crop)
from cnn_ibvs_ros.learning.dataset import CACHE_DIR, DatasetError, cached_array
from cnn_ibvs_ros.learning.dataset_collect import synthetic_garbage
from cnn_ibvs_ros.learning.evaluation import UNITS, error_stats, format_mae, validity_stats
from cnn_ibvs_ros.learning.network import VALIDITY_OUTPUT, build_network, preprocess
from cnn_ibvs_ros.learning.normalization import PoseNormalizer
from cnn_ibvs_ros.learning.training import (
    GARBAGE_FRACTION, VAL_FRACTION, VALIDITY_WEIGHT, Distributed, TrainingLog, augment,
    load_initial_weights, make_optimizer, open_datasets, split_indices)

CROPS_PER_IMAGE = 2
RECIPE = {'optimizer': 'adamw', 'lr': 3e-3, 'weight_decay': 1e-4, 'batch_size': 64,
          'epochs': 12, 'schedule': 'onecycle'}
# The crop labels (du, dv, log depth ratio, rz) as the normaliser's "pose ranges".
LABEL_RANGES = {'x': [-OFFSET_SCALE, OFFSET_SCALE], 'y': [-OFFSET_SCALE, OFFSET_SCALE],
                'z': [-LOG_DEPTH_SCALE, LOG_DEPTH_SCALE], 'rz': [-math.pi, math.pi]}


def crop_windows(pose, valid, intrinsics, rng, count=CROPS_PER_IMAGE):
    """``count`` (centre (u, v), depth) windows for one image: around the part seen from
    ``pose`` with a first-network-like error; for an invalid image the last one anywhere."""
    uv, depth = part_centre_pixel(pose, intrinsics)
    windows = []
    for k in range(count):
        if not valid and k == count - 1:
            centre = rng.uniform([0.0, 0.0], [intrinsics['width'], intrinsics['height']])
            windows.append((centre, float(rng.uniform(0.23, 0.42))))
            continue
        sigma = 0.006 if rng.random() < 0.8 else 0.015
        error = np.clip(rng.normal(0.0, sigma, 2), -0.025, 0.025)     # m on the part's plane
        windows.append((uv + error * intrinsics['fx'] / depth,
                        depth * math.exp(float(np.clip(rng.normal(0.0, 0.05), -0.15, 0.15)))))
    return windows


def dataset_crops(data, seed, progress=True):
    """(crops (M, SIZE, SIZE, 3) uint8, labels (M, 4), valid (M,) bool, windows (M, 3):
    centre u, v and depth, image index (M,)) of a part dataset's images."""
    from tqdm import tqdm
    k = data.metadata['intrinsics']
    windows, labels, valid, owner = [], [], [], []
    for i, (pose, ok) in enumerate(zip(data.poses, data.valid)):
        for centre, depth in crop_windows(pose, ok, k, np.random.default_rng([seed, i])):
            label = crop_labels(pose, centre, depth, k)
            windows.append((centre[0], centre[1], depth))
            labels.append(label)
            valid.append(bool(ok) and bool(np.all(np.abs(label[:2]) <= MAX_CENTRE_OFFSET)))
            owner.append(i)
    windows = np.array(windows)

    def build():
        out = np.empty((len(windows), SIZE, SIZE, 3), np.uint8)
        for i in tqdm(range(len(data)), desc=f'crop {data.directory.name}', unit='img',
                      disable=not progress, leave=False):
            image = data.image(i)
            for j in range(CROPS_PER_IMAGE):
                n = i * CROPS_PER_IMAGE + j
                out[n] = take_crop(image, windows[n, :2], windows[n, 2], k)
        return out

    crops = cached_array(data.directory / CACHE_DIR / f'crops{SIZE}_seed{seed}.npy',
                         (len(windows), SIZE, SIZE, 3), build)
    return crops, np.array(labels), np.array(valid), windows, np.array(owner)


def _batch(crops, labels, valid, rng, garbage):
    """A training batch: half of it half-turned, ``garbage`` of it garbage frames."""
    crops, labels, valid = crops.copy(), labels.copy(), valid.astype(np.float32)
    turn = rng.random(len(crops)) < 0.5
    crops[turn], labels[turn] = half_turn_crops(crops[turn], labels[turn])
    n = int(round(garbage * len(crops)))
    if n:
        crops[:n] = synthetic_garbage(n, (SIZE, SIZE), rng)
        valid[:n] = 0.0
    return crops, torch.from_numpy(encode_crop_labels(labels)), torch.from_numpy(valid)


def _loss(raw, targets, valid):
    per_sample = ((raw[:, :VALIDITY_OUTPUT] - targets) ** 2).mean(dim=1)
    pose_loss = (per_sample * valid).sum() / valid.sum().clamp(min=1.0)
    bce = torch.nn.functional.binary_cross_entropy_with_logits(raw[:, VALIDITY_OUTPUT], valid)
    return pose_loss + VALIDITY_WEIGHT * bce


def _validate(network, crops, labels, valid, windows, poses, intrinsics, device):
    """(loss, error stats of the decoded poses of the valid crops, validity stats)."""
    network.eval()
    with torch.inference_mode():
        raw = torch.cat([network(preprocess(crops[i:i + 256], (SIZE, SIZE), device)).cpu()
                         for i in range(0, len(crops), 256)])
    loss = float(_loss(raw, torch.from_numpy(encode_crop_labels(labels)),
                       torch.from_numpy(valid.astype(np.float32))))
    decoded, validity = decode_crop_outputs(raw.double().numpy())
    predicted = np.array([pose_from_crop(d, w[:2], w[2], intrinsics)
                          for d, w in zip(decoded[valid], windows[valid])])
    return loss, error_stats(predicted, poses[valid]), validity_stats(validity, valid)


def train_crop_stage(dataset_dirs, out, seed=0, device='auto', progress=True, plot=True,
                     garbage=GARBAGE_FRACTION, init=None, **recipe_overrides):
    """Train the crop network on part datasets; write the best checkpoint to ``out``.

    ``init``: a crop checkpoint whose weights the network starts from.  ``recipe_overrides``
    replace entries of :data:`RECIPE` (None values are ignored).  Returns a summary dict (best
    epoch, validation metrics, timings, paths); under torchrun only rank 0 returns one.
    """
    from tqdm import tqdm
    recipe = dict(RECIPE, **{k: v for k, v in recipe_overrides.items() if v is not None})
    if set(recipe) != set(RECIPE):
        raise ValueError(f'unknown training option(s) {sorted(set(recipe) - set(RECIPE))}')
    datasets = open_datasets(dataset_dirs)
    if datasets[0].frame != 'part':
        raise ValueError(f'the crop stage needs part datasets (collect --frame part), '
                         f'{datasets[0].directory} is {datasets[0].frame!r}')
    intrinsics = datasets[0].metadata['intrinsics']
    dist = Distributed(resolve_device(device))
    progress = progress and dist.main
    torch.manual_seed(seed)
    network = build_network('crop', head='part')
    if init is not None:
        load_initial_weights(network, PoseNormalizer(LABEL_RANGES), init, 'crop')
    rng = np.random.default_rng([seed, dist.rank])
    parts = [dataset_crops(d, seed, progress) for d in datasets]
    offsets = np.cumsum([0] + [len(d) for d in datasets])[:-1]
    crops = np.concatenate([p[0] for p in parts])
    labels, valid, windows = (np.concatenate([p[k] for p in parts]) for k in (1, 2, 3))
    owner = np.concatenate([p[4] + o for p, o in zip(parts, offsets)])
    poses = np.concatenate([d.poses for d in datasets])[owner]
    n_images = int(offsets[-1] + len(datasets[-1]))
    train_images, val_images = split_indices(n_images, max(1, round(VAL_FRACTION * n_images)),
                                             seed)
    train_idx = np.flatnonzero(np.isin(owner, train_images))
    val_idx = np.flatnonzero(np.isin(owner, val_images))
    if not valid[val_idx].any() or not valid[train_idx].any():
        raise ValueError(f'{n_images} images are too few: the validation share '
                         f'({len(val_images)} images) or the rest holds no crop of a part in '
                         f'view; collect more')

    network = network.to(dist.device)
    stream = dist.wrap(network)
    batch_size = max(1, recipe['batch_size'] // dist.world)
    steps = math.ceil(len(dist.share(train_idx)) / batch_size)
    optimizer, scheduler = make_optimizer(network.parameters(), recipe, steps)
    generator = torch.Generator().manual_seed(seed)
    log = TrainingLog(out)
    bar = tqdm(range(1, recipe['epochs'] + 1), desc='train crop', unit='epoch',
               disable=not progress)
    for epoch in bar:
        network.train()
        order = dist.share(train_idx[rng.permutation(len(train_idx))])
        total = 0.0
        for first in tqdm(range(0, len(order), batch_size), leave=False,
                          desc=f'epoch {epoch}', unit='batch', disable=not progress):
            idx = np.sort(order[first:first + batch_size])
            images, targets, batch_valid = _batch(crops[idx], labels[idx], valid[idx], rng,
                                                  garbage)
            batch = augment(preprocess(images, (SIZE, SIZE), dist.device), generator)
            loss = _loss(stream(batch), targets.to(dist.device), batch_valid.to(dist.device))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            scheduler.step()
            total += len(idx) * loss.item()
        train_loss = total / len(order)
        if dist.main:
            val_loss, stats, checks = _validate(network, crops[val_idx], labels[val_idx],
                                                valid[val_idx], windows[val_idx],
                                                poses[val_idx], intrinsics, dist.device)
            bar.set_postfix_str(log.record(
                epoch, train_loss, val_loss, stats, checks, optimizer.param_groups[0]['lr'],
                lambda best: save_checkpoint(log.out, network, PoseNormalizer(LABEL_RANGES),
                                             _metadata(datasets, seed,
                                                       dict(recipe, init=init and str(init)),
                                                       dist, best, train_loss,
                                                       len(train_idx)))))
        dist.barrier()
    bar.close()
    dist.close()
    if not dist.main:
        return None
    return dict(log.summary(plot, recipe['epochs'], dist.world), train_crops=len(train_idx),
                val_crops=len(val_idx))


def _metadata(datasets, seed, recipe, dist, best, train_loss, train_crops):
    meta = datasets[0].metadata
    return {
        'frame': 'part', 'stage': 'crop',
        'crop': {'extent_m': EXTENT, 'size_px': SIZE, 'per_image': CROPS_PER_IMAGE,
                 'max_centre_offset': MAX_CENTRE_OFFSET},
        'pose_ranges': meta['pose_ranges'], 'scene': meta['scene'],
        'intrinsics': meta['intrinsics'],
        'datasets': [{'path': str(d.directory), 'fingerprint': d.fingerprint, 'samples': len(d)}
                     for d in datasets],
        'training': dict(recipe, seed=seed, device=str(dist.device),
                         threads=torch.get_num_threads(), processes=dist.world,
                         train_crops=train_crops),
        'metrics': {'epoch': best['epoch'], 'val_loss': best['val_loss'],
                    'train_loss': train_loss, 'validity': best['validity'],
                    'val_mae': {n: best['val_stats'][n]['mae'] for n in DOF_NAMES},
                    'units': dict(UNITS)},
    }


def add_arguments(parser):
    parser.add_argument('--dataset', required=True, type=Path, nargs='+',
                        help='part dataset directories (collect); trained on as one')
    parser.add_argument('--out', type=Path, default=Path('runs/crop/model.pt'),
                        help='checkpoint to write (default: %(default)s)')
    parser.add_argument('--epochs', type=int, help=f'epochs (default {RECIPE["epochs"]})')
    parser.add_argument('--batch-size', type=int,
                        help=f'batch size (default {RECIPE["batch_size"]})')
    parser.add_argument('--lr', type=float, help=f'peak learning rate (default {RECIPE["lr"]})')
    parser.add_argument('--garbage', type=float, default=GARBAGE_FRACTION,
                        help='share of synthetic garbage frames per batch (default %(default)s)')
    parser.add_argument('--seed', type=int, default=0,
                        help='seed of the crops, split, init and shuffling (default: 0)')
    parser.add_argument('--init', type=Path, default=None,
                        help="start from this crop checkpoint's weights (fine-tuning)")
    add_torch_arguments(parser)
    parser.add_argument('--no-plot', action='store_true', help='skip the loss-curve PNG')


def run(args):
    try:
        apply_torch_arguments(args)
        if not 0.0 <= args.garbage < 1.0:
            raise ValueError(f'--garbage must be in [0, 1), got {args.garbage}')
        result = train_crop_stage(args.dataset, args.out, seed=args.seed, device=args.device,
                                  plot=not args.no_plot, garbage=args.garbage, init=args.init,
                                  epochs=args.epochs, batch_size=args.batch_size, lr=args.lr)
    except (ValueError, DatasetError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    if result is None:
        return 0
    v = result['validity']
    print(f'best epoch {result["best_epoch"]}/{result["epochs"]} in {result["seconds"]} s; '
          f'validation ({result["val_crops"]} crops) MAE: {format_mae(result["val_stats"])}; '
          f'validity: false accepts {v["false_accept"]:.2%}, false rejects '
          f'{v["false_reject"]:.2%}')
    print(f'checkpoint {result["checkpoint"]}, history {result["history"]}'
          + (f', plot {result["plot"]}' if result['plot'] else ''))
    return 0

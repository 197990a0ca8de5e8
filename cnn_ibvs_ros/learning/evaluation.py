"""``cnn_ibvs evaluate``: per-DOF error of a checkpoint on fresh or stored images.

By default it renders a fresh held-out set with the sampling code of ``cnn_ibvs collect``
(same ranges, scene and image size as the model's training set, a different seed and, for
randomised training sets, the ``eval`` randomisation variant: platform surfaces no training
image shows), or it reads a dataset directory with ``--dataset``.  It prints MAE, median and
95th percentile of the absolute error per DOF in mm / deg (over the images whose part is fully
in view) beside the paper's MAE, the validity classifier's false-accept rate (negatives taken
as valid) and false-reject rate (positives refused), saves a predicted-vs-true plot and, with
``--json``, prints the figures as JSON instead of the table.

``--method cnn_crop`` scores the CNN with its crop stage
(:mod:`~cnn_ibvs_ros.learning.crop_stage`, ``--crop-model``: a second network on a
full-resolution crop around the part), pose and validity, one image at a time as the estimator
runs it.  ``--method cnn_aligned`` scores the shipped estimator's fine stage on its own: the
part's outline fitted to each full-resolution image from the coarse pose (the crop stage's, or
the CNN's with ``--crop-model none``), as it refines the goal image
(:meth:`~cnn_ibvs_ros.learning.part_alignment.PartAlignedEstimator.estimate_goal`); where it
does not fit, the coarse pose counts.  Validity is the coarse stage's, and with
``cnn_aligned`` also the fine stage's outline check of the pose
(:meth:`~cnn_ibvs_ros.learning.part_alignment.PartAlignedEstimator.checked`), as in the loop;
the figures over the images whose estimate is valid are printed beside those over all.
"""
import json
import sys
from pathlib import Path

import numpy as np

from cnn_ibvs_ros.learning import dataset_collect
from cnn_ibvs_ros.learning.checkpoint import (CheckpointError, add_torch_arguments, apply_torch_arguments,
                                     load_estimator)
from cnn_ibvs_ros.learning.crop_stage import DEFAULT_CROP_MODEL_PATH, load_crop_stage
from cnn_ibvs_ros.learning.dataset import Dataset, DatasetError
from cnn_ibvs_ros.learning.network import resize_images
from cnn_ibvs_ros.learning.part_alignment import PartAlignedEstimator
from cnn_ibvs_ros.core.estimate import PART_FRAME
from cnn_ibvs_ros.core.pose import DOF_NAMES, pose_error, to_display_units

PAPER_MAE = {'x': 3.72, 'y': 3.58, 'z': 4.02, 'rz': 3.02}   # mm, mm, mm, deg (paper sec. 4.1)
UNITS = {'x': 'mm', 'y': 'mm', 'z': 'mm', 'rz': 'deg'}
DEFAULT_SEED = 1000
DEFAULT_SAMPLES = 500
DEFAULT_GARBAGE = 200
METHODS = ('cnn', 'cnn_crop', 'cnn_aligned')


FLIP_DEG = 90.0   # an Rz error beyond this is an end-for-end flip of the part's heading


def error_stats(predicted, true):
    """Per-DOF absolute error statistics in mm / deg: {dof: {mae, median, p95, max}}; rz also
    counts its end-for-end ``flips`` (error > 90 deg)."""
    err = np.abs(to_display_units(pose_error(predicted, true)))
    stats = {name: {'mae': float(err[:, i].mean()), 'median': float(np.median(err[:, i])),
                    'p95': float(np.percentile(err[:, i], 95)), 'max': float(err[:, i].max())}
             for i, name in enumerate(DOF_NAMES)}
    stats['rz']['flips'] = int((err[:, DOF_NAMES.index('rz')] > FLIP_DEG).sum())
    stats['rz']['samples'] = len(err)
    return stats


def format_mae(stats):
    """'x 1.23 mm  y ...  rz 0.45 deg' from :func:`error_stats` output."""
    return '  '.join(f'{n} {stats[n]["mae"]:.2f} {UNITS[n]}' for n in DOF_NAMES)


def predict_in_batches(estimator, images, batch_size=64):
    """((N, 4) poses, (N,) validity) of N images with a PoseEstimator, ``batch_size`` at a time."""
    parts = [estimator.predict_with_validity(images[i:i + batch_size])
             for i in range(0, len(images), batch_size)]
    return np.concatenate([p for p, _ in parts]), np.concatenate([v for _, v in parts])


def validity_stats(validity, valid, threshold=0.5):
    """False-accept rate (negatives taken as valid) and false-reject rate (positives refused)."""
    accepted = np.asarray(validity) >= threshold
    valid = np.asarray(valid, dtype=bool)
    negatives, positives = int((~valid).sum()), int(valid.sum())
    return {'false_accept': float(accepted[~valid].mean()) if negatives else 0.0,
            'false_reject': float((~accepted[valid]).mean()) if positives else 0.0,
            'negatives': negatives, 'positives': positives}


def render_heldout(spec, input_size=None, workers=1, progress=True):
    """Render all samples of ``spec`` -> (images resized to ``input_size`` (W, H), or at the
    camera's resolution when None, true poses, valid)."""
    from tqdm import tqdm
    images = None
    poses = np.empty((spec.samples, 4))
    valid = np.empty(spec.samples, bool)
    for index, pose, ok, image in tqdm(
            dataset_collect.render_samples(spec, range(spec.samples), workers),
            total=spec.samples, desc='render', unit='img', disable=not progress):
        if input_size is not None:
            image = resize_images(image, input_size)[0]
        if images is None:
            images = np.empty((spec.samples,) + image.shape, np.uint8)
        images[index] = image
        poses[index], valid[index] = pose, ok
    return images, poses, valid


def predict_one_by_one(estimator, images, progress=True):
    """((N, 4) poses, (N,) confidence) of N images, each through ``estimator.estimate``; the
    confidence of an invalid estimate (whatever made it so) counts as 0."""
    from tqdm import tqdm
    estimates = [estimator.estimate(image) for image in tqdm(
        images, desc='estimate', unit='img', disable=not progress)]
    return (np.array([e.pose for e in estimates]),
            np.array([e.confidence if e.valid else 0.0 for e in estimates]))


def predict_aligned(estimator, images, progress=True):
    """((N, 4) poses, (N,) confidence, (N,) refined) of the fine stage's goal refinement of a
    sequence of N full-resolution images (the coarse ``estimator``'s pose where the part's
    outline does not fit: refined False); the confidence of an estimate the coarse stage or
    the outline check refuses counts as 0."""
    from tqdm import tqdm
    aligned = PartAlignedEstimator(estimator)
    poses, confidence = np.empty((len(images), 4)), np.zeros(len(images))
    refined = np.zeros(len(images), bool)
    for i, image in enumerate(tqdm(images, desc='fine stage', unit='img',
                                   disable=not progress)):
        estimate = aligned.checked(image, aligned.estimate_goal(image))
        poses[i], confidence[i] = estimate.pose, estimate.confidence if estimate.valid else 0.0
        refined[i] = aligned.last_stats['goal_outline']
    return poses, confidence, refined


def heldout_spec(metadata, seed, samples, randomize=None, config=None, variant='eval'):
    """The model's training-set CollectSpec with a new seed / size and the ``variant``
    randomisation set (config file as fallback)."""
    stored = metadata.get('metadata', {}).get('dataset', {}).get('spec')
    spec = (dataset_collect.CollectSpec.from_dict(stored) if stored
            else dataset_collect.load_spec(config))
    return spec.replace(seed=seed, samples=samples, randomize=randomize,
                        variant=variant), stored


def plot_predictions(path, predicted, true, stats, title):
    """Per DOF: predicted vs true (top) and the error vs true (bottom), mm / deg -> PNG.

    The error row shows what the top row cannot at sub-millimetre accuracy: its size, and
    whether it depends on where in the range the pose is.
    """
    from matplotlib.figure import Figure
    pred, gt = to_display_units(predicted), to_display_units(true)
    err = to_display_units(pose_error(predicted, true))
    fig = Figure(figsize=(16, 7.5))
    axes = fig.subplots(2, 4)
    for i, name in enumerate(DOF_NAMES):
        unit = UNITS[name]
        top, bottom = axes[0, i], axes[1, i]
        lo, hi = gt[:, i].min(), gt[:, i].max()
        top.plot([lo, hi], [lo, hi], color='0.6', lw=1, label='ideal')
        top.scatter(gt[:, i], pred[:, i], s=6, alpha=0.6, label='prediction')
        top.set(xlabel=f'true {name} ({unit})', ylabel=f'predicted {name} ({unit})',
                title=f'{name}: MAE {stats[name]["mae"]:.2f} {unit}, p95 {stats[name]["p95"]:.2f} '
                      f'(paper MAE {PAPER_MAE[name]})')
        top.title.set_fontsize(9)
        top.legend(loc='upper left', fontsize=8)
        bottom.axhline(0.0, color='0.6', lw=1)
        for sign in (-1, 1):
            bottom.axhline(sign * PAPER_MAE[name], color='C3', lw=1, ls=':',
                           label='paper MAE' if sign > 0 else None)
        bottom.scatter(gt[:, i], err[:, i], s=6, alpha=0.6)
        bottom.set(xlabel=f'true {name} ({unit})', ylabel=f'error {name} ({unit})')
        bottom.legend(loc='upper right', fontsize=8)
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def format_table(stats):
    """Text table of :func:`error_stats` beside the paper's MAE."""
    lines = [f'{"DOF":<4}{"MAE":>9}{"median":>9}{"p95":>9}{"max":>9}{"paper MAE":>11}  unit']
    for name in DOF_NAMES:
        s = stats[name]
        lines.append(f'{name:<4}{s["mae"]:>9.3f}{s["median"]:>9.3f}{s["p95"]:>9.3f}'
                     f'{s["max"]:>9.3f}{PAPER_MAE[name]:>11.2f}  {UNITS[name]}')
    lines.append(f'rz end-for-end flips (error > {FLIP_DEG:g} deg): {stats["rz"]["flips"]} of '
                 f'{stats["rz"]["samples"]} images')
    return '\n'.join(lines)


def add_arguments(parser):
    parser.add_argument('--model', default='',
                        help='checkpoint (default: the shipped model models/default.pt)')
    parser.add_argument('--method', choices=METHODS, default='cnn',
                        help='cnn: the network alone; cnn_crop: with its crop stage; '
                             "cnn_aligned: the coarse pose refined by the fine stage's outline "
                             'fit at full resolution (both: part-relative models; default: '
                             '%(default)s)')
    parser.add_argument('--crop-model', default='',
                        help="crop-stage checkpoint of methods cnn_crop and cnn_aligned ('' = "
                             "the shipped one; 'none': cnn_aligned from the CNN's pose)")
    parser.add_argument('--dataset', type=Path, default=None,
                        help='evaluate on this dataset directory instead of fresh renders')
    parser.add_argument('--samples', type=int, default=None,
                        help=f'images to render (default {DEFAULT_SAMPLES}) or, with --dataset, '
                             f'use the first N (default all)')
    parser.add_argument('--seed', type=int, default=DEFAULT_SEED,
                        help='seed of the fresh poses; pick one not used for training '
                             '(default: %(default)s)')
    parser.add_argument('--randomize', action='store_true', default=None,
                        help='render with domain randomisation (default: as the training set)')
    parser.add_argument('--garbage', type=int, default=DEFAULT_GARBAGE,
                        help='synthetic garbage frames (noise, black, white, flat, gradients) '
                             'scored for false accepts (default: %(default)s)')
    parser.add_argument('--variant', choices=dataset_collect.SCENE_VARIANTS, default='eval',
                        help='randomisation set of fresh renders (default: eval, disjoint from '
                             'the training surfaces)')
    parser.add_argument('--config', type=Path, default=None,
                        help='dataset YAML for models that do not record their dataset spec')
    parser.add_argument('--workers', type=int, default=dataset_collect.default_workers(),
                        help='render processes (default: %(default)s)')
    add_torch_arguments(parser)
    parser.add_argument('--plot', type=Path, default=None,
                        help='predicted-vs-true PNG (default: ./<model name>_evaluation.png)')
    parser.add_argument('--no-plot', action='store_true', help='skip the plot')
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')


def evaluate(args, progress=True):
    """Run an evaluation from parsed arguments -> result dict (see ``--json``)."""
    estimator = load_estimator(args.model, apply_torch_arguments(args))
    info = estimator.metadata
    aligned = args.method != 'cnn'      # (full-resolution images: the crop, the outline fit)
    if aligned and estimator.reference_frame != PART_FRAME:
        raise ValueError(f"--method {args.method} needs a part-relative model (frame "
                         f"'{PART_FRAME}'), not frame '{estimator.reference_frame}'")
    if args.method == 'cnn_crop' and args.crop_model == 'none':
        raise ValueError('--method cnn_crop needs a crop stage, not --crop-model none')
    coarse = estimator
    if aligned and args.crop_model != 'none':
        coarse = load_crop_stage(estimator, args.crop_model or None, estimator.device,
                                 min_confidence=estimator.min_confidence)
    size = None if aligned else estimator.input_size
    if args.dataset is not None:
        data = Dataset(args.dataset)
        count = len(data) if args.samples is None else min(args.samples, len(data))
        images = (data.images(progress=progress) if aligned else
                  data.images(resize_images, size, progress=progress))[:count]
        poses, valid = data.poses[:count], data.valid[:count]
        source = {'dataset': str(data.directory), 'fingerprint': data.fingerprint,
                  'samples': count}
        if data.fingerprint == info.get('metadata', {}).get('dataset', {}).get('fingerprint'):
            print('warning: this is the training dataset of the model; the figures are not '
                  'held-out', file=sys.stderr)
    else:
        samples = DEFAULT_SAMPLES if args.samples is None else args.samples
        spec, stored = heldout_spec(info, args.seed, samples, args.randomize, args.config,
                                    args.variant)
        if stored and stored.get('seed') == spec.seed:
            print(f'warning: seed {spec.seed} is the training set\'s seed: these poses were '
                  f'trained on; choose another --seed', file=sys.stderr)
        images, poses, valid = render_heldout(spec, size, args.workers, progress)
        source = {'rendered': True, 'seed': spec.seed, 'samples': spec.samples,
                  'randomize': spec.randomize, 'variant': spec.variant,
                  'negatives': spec.negatives if spec.frame == 'part' else 0.0}
    if not valid.any():
        raise ValueError('no image of the set has the part fully in view: nothing to score')
    refined = None
    if args.method == 'cnn_aligned':     # (every image: the outline check decides validity too)
        predicted, validity, refined = predict_aligned(coarse, images, progress)
        refined = refined[valid]
    elif coarse is not estimator:
        predicted, validity = predict_one_by_one(coarse, images, progress)
    else:
        predicted, validity = predict_in_batches(
            estimator, resize_images(images, estimator.input_size) if aligned else images)
    stats = error_stats(predicted[valid], poses[valid])
    checks = validity_stats(validity, valid, estimator.min_confidence)
    if args.garbage:
        junk_size = (images.shape[2], images.shape[1]) if aligned else estimator.input_size
        junk = dataset_collect.synthetic_garbage(args.garbage, junk_size,
                                                 np.random.default_rng(args.seed))
        if args.method == 'cnn_aligned':
            junk_validity = predict_aligned(coarse, junk, False)[1]
        elif coarse is not estimator:
            junk_validity = predict_one_by_one(coarse, junk, False)[1]
        else:
            junk_validity = predict_in_batches(estimator, junk)[1]
        checks['garbage_false_accept'] = float(np.mean(junk_validity >= estimator.min_confidence))
        checks['garbage_frames'] = int(args.garbage)
    model_path = Path(info['path'])
    plot = None
    if not args.no_plot:
        plot = args.plot or Path(f'{model_path.stem}_evaluation.png')
        plot_predictions(plot, predicted[valid], poses[valid], stats,
                         f'{model_path.name} ({info["preset"]}, frame '
                         f'{estimator.reference_frame}, method {args.method}) on '
                         f'{int(valid.sum())} images with the part in view')
        plot = str(plot)
    result = {'model': str(model_path), 'preset': info['preset'], 'method': args.method,
              'crop_model': (str(args.crop_model or DEFAULT_CROP_MODEL_PATH)
                             if coarse is not estimator else None),
              'input_size': list(estimator.input_size), 'frame': estimator.reference_frame,
              'source': source, 'stats': stats, 'validity': checks,
              'units': UNITS, 'paper_mae': PAPER_MAE, 'plot': plot}
    accepted = validity[valid] >= estimator.min_confidence
    result['accepted'] = {'images': int(accepted.sum()), 'of': int(valid.sum()),
                          'stats': (error_stats(predicted[valid][accepted], poses[valid][accepted])
                                    if accepted.any() else None)}
    if refined is not None:     # the images the outline fitted on, and the figures there
        result['refined'] = {'images': int(refined.sum()), 'of': int(valid.sum()),
                             'stats': (error_stats(predicted[valid][refined],
                                                   poses[valid][refined])
                                       if refined.any() else None)}
    return result


def run(args):
    try:
        result = evaluate(args)
    except (CheckpointError, DatasetError, ValueError, FileNotFoundError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    source = result['source']
    where = (f'dataset {source["dataset"]}' if 'dataset' in source
             else f'fresh renders, seed {source["seed"]}')
    width, height = result['input_size']
    print(f'model {result["model"]} (preset {result["preset"]}, input {width}x{height}, '
          f'method {result["method"]}): {source["samples"]} images, {where}')
    print(format_table(result['stats']))
    accepted = result['accepted']
    print(f'valid estimates on {accepted["images"]} of {accepted["of"]} images with the part in '
          f'view' + (f'; on those: {format_mae(accepted["stats"])} (MAE)'
                     if accepted['stats'] else ''))
    refined = result.get('refined')
    if refined:
        print(f'the outline fitted on {refined["images"]} of {refined["of"]} images'
              + (f'; on those: {format_mae(refined["stats"])} (MAE)' if refined['stats'] else ''))
    v = result['validity']
    print(f'validity: '
          f'false accepts {v["false_accept"]:.2%} of {v["negatives"]} negatives, '
          f'false rejects {v["false_reject"]:.2%} of {v["positives"]} positives'
          + (f'; false accepts {v["garbage_false_accept"]:.2%} of {v["garbage_frames"]} garbage '
             f'frames' if 'garbage_frames' in v else ''))
    if result['plot']:
        print(f'plot {result["plot"]}')
    return 0

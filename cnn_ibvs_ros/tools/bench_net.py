"""``cnn_ibvs bench-net``: inference latency and training throughput of the network presets.

For each preset (untrained weights: timing does not depend on them) it measures, after a
warm-up, per-image latency at batch 1 of

- ``net``: the network alone on a preprocessed tensor, and
- ``predict``: ``PoseEstimator.predict_one`` on a 480x360 uint8 camera image (resize,
  normalise, network, denormalise: what the pose estimator node pays per frame),

as p50 / p99 over ``--runs`` runs (back to back, or ``--period-ms`` apart as a camera's
frames come, with the CPU idle in between), and the training throughput (images/s) of the preset's
recipe (``training.train_step``: preprocess, forward, backward, optimizer step; not for the
``crop`` preset, which ``cnn_ibvs train-crop`` trains, nor with ``--train-iters 0``).
"""
import json
import sys
import time

import numpy as np
import torch

from cnn_ibvs_ros.learning.checkpoint import PoseEstimator, add_torch_arguments, apply_torch_arguments
from cnn_ibvs_ros.learning.network import PRESETS, TwoStreamNet, build_network, preprocess
from cnn_ibvs_ros.learning.normalization import PoseNormalizer
from cnn_ibvs_ros.core.timing import time_calls
from cnn_ibvs_ros.learning.training import RECIPES, make_optimizer, train_step

# Timing does not depend on the normalisation ranges; any valid ones will do.
BENCH_RANGES = {'x': (0.35, 0.45), 'y': (-0.05, 0.05), 'z': (0.29, 0.48), 'rz': (-0.6, 0.6)}
CAMERA_SHAPE = (360, 480, 3)


def bench_preset(preset, device, runs=100, warmup=10, train_iters=5, seed=0, period=0.0):
    """Latency and throughput figures of one preset (see the module docstring)."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    network = build_network(preset, head='part')   # the head of the shipped models
    model = TwoStreamNet(network, PoseNormalizer(BENCH_RANGES)).to(device)
    estimator = PoseEstimator(model, {})
    camera_image = rng.integers(0, 256, CAMERA_SHAPE, dtype=np.uint8)
    tensor = preprocess(camera_image, network.input_size, device)

    def net_only():
        with torch.inference_mode():
            network(tensor)
        if device.type == 'cuda':
            torch.cuda.synchronize()

    result = {'preset': preset, 'input_size': list(network.input_size),
              'parameters': sum(p.numel() for p in network.parameters()),
              'net': time_calls(net_only, runs, warmup, period),
              'predict': time_calls(lambda: estimator.predict_one(camera_image), runs, warmup,
                                    period)}

    recipe = RECIPES.get(preset)
    if recipe is None or train_iters < 1:   # (the crop preset trains with `cnn_ibvs train-crop`)
        result['train'] = None
        return result
    batch = recipe['batch_size']
    width, height = network.input_size
    images = rng.integers(0, 256, (batch, height, width, 3), dtype=np.uint8)
    targets, valid = torch.zeros(batch, 7), torch.ones(batch)
    optimizer, scheduler = make_optimizer(network.parameters(), recipe, train_iters + 1)
    model.train()
    train_step(model, network, images, targets, valid, optimizer, scheduler)   # warm-up
    start = time.perf_counter()
    for _ in range(train_iters):
        train_step(model, network, images, targets, valid, optimizer, scheduler)
    seconds = time.perf_counter() - start
    result['train'] = {'images_per_s': batch * train_iters / seconds, 'batch_size': batch}
    return result


def _p50_p99(timing):
    return f'{timing["p50_ms"]:.2f} / {timing["p99_ms"]:.2f}'


def format_table(results, threads, period=0.0):
    """Side-by-side text table of :func:`bench_preset` results."""
    rows = [('input (W x H)', lambda r: '{}x{}'.format(*r['input_size'])),
            ('parameters (M)', lambda r: f'{r["parameters"] / 1e6:.2f}'),
            ('net p50 / p99 (ms)', lambda r: _p50_p99(r['net'])),
            ('predict_one p50 / p99 (ms)', lambda r: _p50_p99(r['predict'])),
            ('train (images/s)', lambda r: f'{r["train"]["images_per_s"]:.1f} '
                                           f'(batch {r["train"]["batch_size"]})'
             if r['train'] else 'not measured')]
    width = 28
    spacing = f'calls {1e3 * period:g} ms apart' if period > 0 else 'calls back to back'
    lines = [f'batch-1 latency ({spacing}) and training throughput, {threads} torch thread(s)',
             f'{"":<{width}}' + ''.join(f'{r["preset"]:>22}' for r in results)]
    for label, cell in rows:
        lines.append(f'{label:<{width}}' + ''.join(f'{cell(r):>22}' for r in results))
    if len(results) == 2:
        ratio = results[1]['net']['p50_ms'] / results[0]['net']['p50_ms']
        lines.append(f'{results[0]["preset"]} net latency = 1/{ratio:.1f} of '
                     f'{results[1]["preset"]}')
    return '\n'.join(lines)


def add_arguments(parser):
    parser.add_argument('--presets', nargs='+', choices=sorted(PRESETS),
                        default=['default', 'paper'],
                        help='presets to compare (default: default paper)')
    parser.add_argument('--runs', type=int, default=100, help='timed runs (default: %(default)s)')
    parser.add_argument('--warmup', type=int, default=10,
                        help='untimed runs first (default: %(default)s)')
    parser.add_argument('--train-iters', type=int, default=5,
                        help='timed training steps per preset (default: %(default)s)')
    parser.add_argument('--period-ms', type=float, default=0.0,
                        help='start the timed calls this far apart, as camera frames '
                             '(33.3 = 30 Hz); 0 = back to back (default)')
    add_torch_arguments(parser, device='cpu')
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')


def run(args):
    try:
        device = apply_torch_arguments(args)
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    if args.period_ms < 0:
        print(f'error: --period-ms must be >= 0, got {args.period_ms:g}', file=sys.stderr)
        return 1
    period = args.period_ms / 1e3
    results = [bench_preset(p, device, args.runs, args.warmup, args.train_iters, period=period)
               for p in args.presets]
    threads = torch.get_num_threads()
    if args.json:
        report = {'device': str(device), 'threads': threads, 'period_ms': args.period_ms,
                  'results': results}
        print(json.dumps(report, indent=2))
    else:
        print(format_table(results, threads, period))
    return 0

"""Model checkpoints and the inference API used by the pose estimator node.

A checkpoint is one ``torch.save`` file of plain python types and tensors only, so it loads
with ``torch.load(weights_only=True)``::

    format, format_version   'cnn_ibvs_ros.checkpoint', 1
    preset, config           network preset name and its full layer config (rebuilds PoseNet)
    input_size               [width, height] of the network input
    normalization            {'ranges': {dof: [low, high]}} (m, rad): target normalisation
    state_dict               PoseNet weights (CPU tensors)
    metadata                 scene, camera intrinsics, pose ranges, dataset fingerprint and spec,
                             training recipe, metrics (free-form plain dict)
    versions                 software versions at save time

Inference::

    est = load_estimator(path=None, device='auto')   # None / '' -> the shipped model
    poses = est.predict(images)                      # (N, 4) float64: x, y, z (m), rz (rad)
    poses, validity = est.predict_with_validity(images)   # validity: (N,) probability 0..1
    pose = est.predict_one(image)                    # (4,)
    estimate = est.estimate(image)                   # cnn_ibvs_ros.core.estimate.Estimate
"""
import os
from pathlib import Path

import math

import numpy as np
import torch

from cnn_ibvs_ros.learning.dataset import software_versions
from cnn_ibvs_ros.core.estimate import BASE_FRAME, Estimate
from cnn_ibvs_ros.learning.network import PRESETS, PoseNet, TwoStreamNet, preprocess
from cnn_ibvs_ros.learning.normalization import PoseNormalizer

FORMAT_NAME = 'cnn_ibvs_ros.checkpoint'   # a format marker, not a module path
FORMAT_VERSION = 1
DEFAULT_MODEL_PATH = Path(__file__).parent / 'models' / 'default.pt'
REQUIRED_KEYS = ('preset', 'config', 'input_size', 'normalization', 'state_dict')


class CheckpointError(Exception):
    """A checkpoint is missing, unreadable or incompatible (the message names file and cause)."""


def resolve_device(device='auto'):
    """'cpu' | 'cuda' | 'cuda:N' | 'auto' (CUDA when present) -> torch.device."""
    name = str(device or 'auto')
    if name == 'auto':
        name = 'cuda' if torch.cuda.is_available() else 'cpu'
    try:
        resolved = torch.device(name)
    except RuntimeError:
        raise ValueError(f'unknown device {device!r}; use cpu, cuda or auto') from None
    if resolved.type == 'cuda' and not torch.cuda.is_available():
        raise ValueError(f'device {device!r} requested but CUDA is not available; use cpu or auto')
    if resolved.type not in ('cpu', 'cuda'):
        raise ValueError(f'unsupported device {device!r}; use cpu, cuda or auto')
    return resolved


def add_torch_arguments(parser, device='auto'):
    """The ``--device`` / ``--threads`` options shared by the torch commands."""
    parser.add_argument('--device', default=device, help=f'cpu, cuda or auto (default: {device})')
    parser.add_argument('--threads', type=int, help="torch.set_num_threads (default: torch's)")


def apply_torch_arguments(args):
    """Apply ``--threads``; return the torch.device of ``--device`` (ValueError if unusable)."""
    if args.threads:
        torch.set_num_threads(args.threads)
    return resolve_device(args.device)


def save_checkpoint(path, network, normalizer, metadata=None):
    """Write ``network`` (a PoseNet) and ``normalizer`` to ``path`` atomically.

    ``metadata`` is a plain dict (str keys; str / int / float / bool / list / dict values).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    versions = dict(software_versions(), torch=str(torch.__version__))
    payload = {
        'format': FORMAT_NAME,
        'format_version': FORMAT_VERSION,
        'preset': network.preset,
        'config': network.config,
        'input_size': list(network.input_size),
        'normalization': normalizer.to_dict(),
        'state_dict': {k: v.detach().cpu().clone() for k, v in network.state_dict().items()},
        'metadata': dict(metadata or {}),
        'versions': versions,
    }
    tmp = path.with_name(path.name + '.tmp')
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def _first_reason(exc):
    """The informative line of a torch.load error (its unpickler line when there is one)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    for line in lines:
        if 'WeightsUnpickler error' in line:
            return line
    return lines[0] if lines else type(exc).__name__


def _read_payload(path):
    if not path.exists():
        hint = (' (the shipped model is not installed: train one with `cnn_ibvs train` and '
                'pass its path)') if path == DEFAULT_MODEL_PATH else ''
        raise CheckpointError(f'{path}: no such checkpoint file{hint}')
    if not path.is_file():
        raise CheckpointError(f'{path}: not a file')
    try:
        payload = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as exc:   # torch raises RuntimeError, UnpicklingError, EOFError, ...
        reason = _first_reason(exc)
        raise CheckpointError(f'{path}: not a readable PyTorch checkpoint (truncated, corrupt or '
                              f'not saved by torch.save?): {reason}') from None
    if not isinstance(payload, dict) or payload.get('format') != FORMAT_NAME:
        raise CheckpointError(f'{path}: not a {FORMAT_NAME} checkpoint (no format marker)')
    version = payload.get('format_version')
    if version != FORMAT_VERSION:
        raise CheckpointError(f'{path}: checkpoint format version {version!r}; this software '
                              f'reads version {FORMAT_VERSION}')
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise CheckpointError(f'{path}: incomplete checkpoint, missing {missing}')
    return payload


def load_checkpoint(path, device='cpu'):
    """Load a checkpoint -> (TwoStreamNet in eval mode on ``device``, payload without weights).

    Raises CheckpointError naming the file and the problem.
    """
    path = Path(path)
    payload = _read_payload(path)
    preset = payload['preset']
    if preset not in PRESETS:
        raise CheckpointError(f'{path}: unknown network preset {preset!r} '
                              f'(this software knows {sorted(PRESETS)})')
    try:
        stream = PoseNet(payload['config'], preset=preset)
        normalizer = PoseNormalizer.from_dict(payload['normalization'])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(
            f'{path}: invalid network config or normalisation: {exc!r}') from None
    if list(stream.input_size) != list(payload['input_size']):
        raise CheckpointError(f'{path}: input_size {payload["input_size"]} does not match the '
                              f'network config {list(stream.input_size)}')
    try:
        stream.load_state_dict(payload['state_dict'])
    except (RuntimeError, TypeError, AttributeError) as exc:
        first = str(exc).strip().splitlines()
        detail = ' '.join(line.strip() for line in first[:3])
        raise CheckpointError(f'{path}: weights do not fit the {preset!r} network '
                              f'(shape mismatch or missing layers): {detail}') from None
    model = TwoStreamNet(stream, normalizer).to(resolve_device(device)).eval()
    info = {k: v for k, v in payload.items() if k != 'state_dict'}
    info['path'] = str(path)
    return model, info


RANGE_MARGIN = 0.1   # fraction of a range's width an estimate may lie outside it and count


class _Outputs(torch.nn.Module):
    """``PoseNet.outputs`` as a module's ``forward``, so TorchScript can trace it."""

    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, images):
        return self.model.outputs(images)


def optimized_for_cpu(module, input_size):
    """A frozen, inference-optimised TorchScript of ``module`` (its forward: one CPU image of
    ``input_size`` -> a tensor or a tuple of tensors), or None.

    ``torch.jit.optimize_for_inference`` folds batch norm into the convolutions and picks
    oneDNN kernels (on this VM 26 % less time per frame at p50 and 35 % at p99 with frames
    33 ms apart; docs/safety.md).  The result is checked against the eager model on a probe
    image; on any difference or failure the caller keeps the eager model (None).
    """
    import warnings
    width, height = input_size
    probe = torch.randn(1, 3, height, width, generator=torch.Generator().manual_seed(0))
    try:
        with warnings.catch_warnings(), torch.inference_mode():
            warnings.simplefilter('ignore')     # TracerWarning: constants baked in, as intended
            traced = torch.jit.trace(module.eval(), probe, check_trace=False)
            fast = torch.jit.optimize_for_inference(torch.jit.freeze(traced))
            for _ in range(3):                   # the profiling executor optimises on first calls
                got = fast(probe)
            expected = module(probe)
    except Exception:   # any tracing / freezing problem: stay eager
        return None
    pairs = zip(expected, got) if isinstance(expected, tuple) else [(expected, got)]
    same = all(torch.allclose(a, b, rtol=1e-4, atol=1e-5) for a, b in pairs)
    return fast if same else None


def expected_variances(metadata):
    """(4,) variances (m^2, rad^2) of a valid estimate from a checkpoint's validation MAE
    (``metadata['metrics']['val_mae']``, mm / deg; 1 where absent): sigma ~ 1.25 MAE, as for a
    normal error."""
    mae = metadata.get('metrics', {}).get('val_mae', {})
    scale = (1e-3, 1e-3, 1e-3, math.pi / 180.0)
    return np.array([(1.25 * float(mae.get(n, 1.0)) * k) ** 2
                     for n, k in zip(('x', 'y', 'z', 'rz'), scale)])


class PoseEstimator:
    """Single-image pose inference with a loaded checkpoint (the pose estimator's core).

    ``min_confidence``: an estimate whose validity probability is below it is invalid.
    ``optimize``: on the CPU, single images go through :func:`optimized_for_cpu` (same
    outputs, less time); batches and GPUs use the eager model.
    """

    def __init__(self, model, metadata, min_confidence=0.5, optimize=True):
        self.model = model.eval()
        self.metadata = metadata
        self.device = next(model.parameters()).device
        self.min_confidence = float(min_confidence)
        meta = metadata.get('metadata', {})
        self.reference_frame = meta.get('frame', BASE_FRAME)
        self.pose_ranges = meta.get('pose_ranges') or model.normalizer.to_dict()['ranges']
        self.variances = expected_variances(meta)
        self.optimized = None    # TorchScript for single CPU images (None: eager only)
        if optimize and self.device.type == 'cpu':
            self.optimized = optimized_for_cpu(_Outputs(self.model), self.input_size)

    @property
    def input_size(self):
        """(width, height) the images are resized to."""
        return self.model.input_size

    def predict_with_validity(self, images):
        """Images (as :meth:`predict`) -> ((N, 4) float64 poses, (N,) validity probability)."""
        batch = preprocess(images, self.input_size, self.device)
        forward = self.optimized if self.optimized is not None and len(batch) == 1 \
            else self.model.outputs
        with torch.inference_mode():
            poses, validity = forward(batch)
        return (poses.to('cpu', torch.float64).numpy(),
                validity.to('cpu', torch.float64).numpy())

    def predict(self, images):
        """(N, H, W, 3) uint8 RGB array or list of (H, W, 3), any size -> (N, 4) float64 poses."""
        return self.predict_with_validity(images)[0]

    def predict_one(self, image):
        """(H, W, 3) uint8 RGB -> (4,) pose (x, y, z in m, rz in rad)."""
        image = np.asarray(image)
        if image.ndim != 3:
            raise ValueError(f'predict_one takes one (H, W, 3) image, got shape {image.shape}')
        return self.predict(image)[0]

    def outside_trained_range(self, pose):
        """Names of the DOF of ``pose`` outside the training ranges (+ RANGE_MARGIN), [] if none."""
        out = []
        for name, value in zip(('x', 'y', 'z', 'rz'), pose):
            low, high = self.pose_ranges[name]
            if name == 'rz' and high - low >= 2 * math.pi - 1e-6:
                continue
            margin = RANGE_MARGIN * (high - low)
            if not low - margin <= value <= high + margin:
                out.append(name)
        return out

    def estimate(self, image):
        """(H, W, 3) uint8 RGB -> :class:`~cnn_ibvs_ros.core.estimate.Estimate` of one image."""
        image = np.asarray(image)
        if image.ndim != 3:
            raise ValueError(f'estimate takes one (H, W, 3) image, got shape {image.shape}')
        poses, validity = self.predict_with_validity(image)
        pose, confidence = poses[0], float(validity[0])
        reason, outside = '', self.outside_trained_range(pose)
        if confidence < self.min_confidence:
            reason = (f'part not (fully) in view: confidence {confidence:.2f} < '
                      f'{self.min_confidence:.2f}')
        elif outside:
            reason = f'pose outside the trained range in {", ".join(outside)}'
        return Estimate(pose, not reason, confidence, self.reference_frame, self.variances, reason)

    estimate_goal = estimate


def load_estimator(path=None, device='auto', min_confidence=0.5, optimize=True):
    """PoseEstimator of the checkpoint at ``path`` (None or '' -> the shipped model)."""
    model, info = load_checkpoint(Path(path) if path else DEFAULT_MODEL_PATH,
                                  device=resolve_device(device))
    return PoseEstimator(model, info, min_confidence, optimize)

"""``cnn_ibvs collect``: render a labelled image dataset from the simulator.

Two label frames (``frame`` in ``config/dataset.yaml``):

* ``part`` (default): every image first puts the part somewhere in a region around its nominal
  place at a random yaw, then the camera (straight down) at an offset from it; the label is the
  camera pose in the part's frame (:func:`cnn_ibvs_ros.simulation.sim.part_relative_pose`).  A fraction
  ``negatives`` of the images are negatives (label valid = 0): the part taken out, or moved so
  that it is partly or fully out of view.
* ``base``: the paper's formulation, the part fixed at its nominal place and the camera pose in
  base_link as the label.

Standoff, x / y offsets and Rz come from the config, overridable by flags.  Sample ``i`` (its
poses and, with ``--randomize``, its scene, distractors and sensor effects) comes from a
generator seeded with ``(seed, i)`` only, so a dataset is the same whatever the worker count or
interruptions.
The format is described in :mod:`cnn_ibvs_ros.learning.dataset`.  ``render_samples`` is shared with
``cnn_ibvs evaluate``, which renders fresh held-out sets the same way.
"""
import argparse
import csv
import dataclasses
import json
import math
import multiprocessing
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

from cnn_ibvs_ros.learning import dataset as ds
from cnn_ibvs_ros.core.pose import DOF_NAMES, wrap_angle
from cnn_ibvs_ros.simulation.sim import (DISTRACTOR_REACH, SCENE_VARIANTS, MH5Sim, SimConfig,
                                         add_camera_noise)

CONFIG_NAME = 'dataset.yaml'
PARTIAL_LABELS = 'labels.partial.csv'
MAX_PLACE_ATTEMPTS = 100
FRAMES = {'part': 'part', 'base': 'base_link'}   # spec.frame -> frame id of the labels


@dataclasses.dataclass(frozen=True)
class CollectSpec:
    """What to render; see config/dataset.yaml for the meaning of each field."""

    samples: int = 5000
    seed: int = 0
    standoff_m: tuple = (0.23, 0.42)
    x_offset_m: float = 0.05
    y_offset_m: float = 0.05
    rz_deg: float = 180.0
    randomize: bool = False
    noise_std: float = 3.0
    frame: str = 'part'
    part_offset_m: float = 0.03
    part_yaw_deg: float = 180.0
    negatives: float = 0.15
    variant: str = 'train'
    max_distractors: int = 5
    sensor_effects: bool = True
    sim: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        lo, hi = self.standoff_m
        problems = []
        if not (isinstance(self.samples, int) and self.samples >= 1):
            problems.append(f'samples must be a positive integer, got {self.samples!r}')
        if not 0.0 < lo < hi:
            problems.append(f'standoff_m must be [low, high] with 0 < low < high, got {[lo, hi]}')
        if self.x_offset_m < 0 or self.y_offset_m < 0:
            problems.append('x_offset_m and y_offset_m must be >= 0')
        if not 0.0 < self.rz_deg <= 180.0:
            problems.append(f'rz_deg must be in (0, 180], got {self.rz_deg}')
        if self.frame not in FRAMES:
            problems.append(f'frame must be one of {sorted(FRAMES)}, got {self.frame!r}')
        if self.frame == 'base' and self.rz_deg >= 180.0:
            problems.append('frame base needs rz_deg < 180 (its Rz is normalised over a range)')
        if not 0.0 <= self.negatives < 1.0:
            problems.append(f'negatives must be in [0, 1), got {self.negatives}')
        if self.variant not in SCENE_VARIANTS:
            problems.append(f'variant must be one of {list(SCENE_VARIANTS)}, got {self.variant!r}')
        if not 0.0 <= self.part_yaw_deg <= 180.0 or self.part_offset_m < 0:
            problems.append('part_yaw_deg must be in [0, 180] and part_offset_m >= 0')
        if self.noise_std < 0:
            problems.append(f'noise_std must be >= 0, got {self.noise_std}')
        if problems:
            raise ValueError('; '.join(problems))
        SimConfig.from_dict(self.sim)   # refuses unknown simulator settings

    @classmethod
    def from_dict(cls, values):
        """Build from a mapping (YAML / metadata), refusing unknown keys."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f'unknown dataset setting(s) {sorted(unknown)}; '
                             f'known: {sorted(known)}')
        values = dict(values)
        if 'standoff_m' in values:
            values['standoff_m'] = tuple(float(v) for v in values['standoff_m'])
        for key in ('x_offset_m', 'y_offset_m', 'rz_deg', 'noise_std', 'part_offset_m',
                    'part_yaw_deg', 'negatives'):
            if key in values:
                values[key] = float(values[key])
        values['sim'] = dict(values.get('sim') or {})
        return cls(**values)

    def to_dict(self):
        """Plain JSON-able form (stored in metadata.json and checkpoints)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def replace(self, **changes):
        """A copy with some fields changed (``None`` values are ignored)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def sim_config(self):
        """The SimConfig the images are rendered with."""
        return SimConfig.from_dict(self.sim)


def _share_dir():
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('cnn_ibvs_ros'))
    except (ImportError, LookupError, OSError, ValueError):
        return Path(sys.prefix) / 'share' / 'cnn_ibvs_ros'


def default_config_path():
    """config/dataset.yaml of the source tree, else of the installed package's share dir."""
    source = Path(__file__).resolve().parents[2] / 'config' / CONFIG_NAME
    if source.is_file():
        return source
    installed = _share_dir() / 'config' / CONFIG_NAME
    if installed.is_file():
        return installed
    raise FileNotFoundError(f'{CONFIG_NAME} not found in {source.parent} or {installed.parent}; '
                            f'pass --config')


def load_spec(config_path=None, **overrides):
    """The CollectSpec of a YAML file (default: config/dataset.yaml) with ``overrides`` applied."""
    path = Path(config_path) if config_path else default_config_path()
    try:
        values = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f'{path}: cannot read dataset config: {exc}') from None
    if not isinstance(values, dict):
        raise ValueError(f'{path}: expected a mapping of dataset settings')
    sim = dict(values.get('sim') or {})
    sim.update(overrides.pop('sim', None) or {})
    values.update({k: v for k, v in overrides.items() if v is not None}, sim=sim)
    try:
        return CollectSpec.from_dict(values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{path}: {exc}') from None


def pose_ranges(spec, block_xy_yaw, block_top_z):
    """Label ranges {dof: [low, high]} (m, rad): in base_link, or in the part frame."""
    lo, hi = spec.standoff_m
    if spec.frame == 'part':
        reach = math.hypot(spec.x_offset_m, spec.y_offset_m)
        return {'x': [-reach, reach], 'y': [-reach, reach], 'z': [lo, hi],
                'rz': [-math.radians(spec.rz_deg), math.radians(spec.rz_deg)]}
    bx, by, byaw = block_xy_yaw
    rz = math.radians(spec.rz_deg)
    return {'x': [bx - spec.x_offset_m, bx + spec.x_offset_m],
            'y': [by - spec.y_offset_m, by + spec.y_offset_m],
            'z': [block_top_z + lo, block_top_z + hi],
            'rz': [byaw - rz, byaw + rz]}


def sample_pose(ranges, rng):
    """One uniformly drawn camera pose (x, y, z, rz) within ``ranges``."""
    lows = np.array([ranges[n][0] for n in DOF_NAMES])
    highs = np.array([ranges[n][1] for n in DOF_NAMES])
    pose = rng.uniform(lows, highs)
    pose[3] = wrap_angle(pose[3])
    return pose


def _place_camera(sim, draw, index):
    for _ in range(MAX_PLACE_ATTEMPTS):
        try:
            sim.place(draw())
            return
        except ValueError:
            continue   # unreachable draw: the next draw of the same generator replaces it
    raise RuntimeError(f'sample {index}: no reachable pose in {MAX_PLACE_ATTEMPTS} draws; '
                       f'are the ranges inside the workspace {sim.workspace}?')


def _camera_near_part(spec, sim, rng):
    """A camera pose (base_link) at the spec's offsets from the part's current pose."""
    px, py, yaw = sim.part_pose()
    lo, hi = spec.standoff_m
    return np.array([px + rng.uniform(-spec.x_offset_m, spec.x_offset_m),
                     py + rng.uniform(-spec.y_offset_m, spec.y_offset_m),
                     sim.block_top_z + rng.uniform(lo, hi),
                     wrap_angle(yaw + rng.uniform(-1.0, 1.0) * math.radians(spec.rz_deg))])


def _negative(sim, rng):
    """Turn the scene into a negative: the part out, straddling the image border, or elsewhere."""
    kind = rng.uniform()
    if kind < 0.3:
        sim.remove_part()
        return
    lo, hi = sim.platform_bounds()
    for _ in range(50):
        if kind < 0.65:   # centre on a random point of the image border: partly out of view
            k = sim.intrinsics()
            edge = rng.integers(4)
            t = rng.uniform()
            u = (0.0, k['width'] - 1.0, t * (k['width'] - 1.0), t * (k['width'] - 1.0))[edge]
            v = (t * (k['height'] - 1.0), t * (k['height'] - 1.0), 0.0, k['height'] - 1.0)[edge]
            xy = sim.ground_point(u, v)
        else:
            xy = rng.uniform(lo + 0.03, hi - 0.03)
        if np.all(xy >= lo + 0.01) and np.all(xy <= hi - 0.01):
            sim.set_part_pose(xy[0], xy[1], rng.uniform(-math.pi, math.pi))
            if sim.part_visibility() < 1.0:
                return
    sim.remove_part()


def apply_sensor_effects(image, rng, noise_std):
    """Camera effects on an (H, W, 3) uint8 image: exposure, gamma, blur and sensor noise."""
    levels = np.arange(256, dtype=np.float32) * (rng.uniform(0.6, 1.5) / 255.0)
    lut = np.clip(np.clip(levels, 0.0, 1.0) ** rng.uniform(0.7, 1.4) * 255.0 + 0.5, 0, 255)
    out = cv2.LUT(image, lut.astype(np.uint8))
    if rng.uniform() < 0.3:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.5, 1.8))
    std = rng.uniform(0.0, 2.0) * noise_std
    return add_camera_noise(out, rng, std) if std > 0 else out


def synthetic_garbage(count, size, rng):
    """``count`` frames a broken camera sends, (count, H, W, 3) uint8 at ``size`` (W, H):
    uniform noise, black, white, flat colours, colour gradients and blocky noise."""
    width, height = size
    out = np.empty((count, height, width, 3), np.uint8)
    for i in range(count):
        kind = rng.integers(5)
        if kind == 0:
            out[i] = rng.integers(0, 256, (height, width, 3))
        elif kind == 1:
            out[i] = rng.choice([0, 255]) if rng.uniform() < 0.5 else rng.integers(0, 256, 3)
        elif kind == 2:
            ramp = np.linspace(0.0, 1.0, width)[None, :, None] * rng.uniform(-255, 255, 3)
            out[i] = np.clip(rng.uniform(0, 255, 3) + ramp, 0, 255)
        elif kind == 3:
            blocks = rng.integers(0, 256, (height // 8 + 1, width // 8 + 1, 3))
            out[i] = np.repeat(np.repeat(blocks, 8, 0), 8, 1)[:height, :width]
        else:
            grey = rng.integers(0, 256, (height, width, 1))
            out[i] = np.clip(grey * rng.uniform(0.1, 1.0) + rng.uniform(0, 128), 0, 255)
    return out


def render_sample(sim, spec, ranges, index):
    """Render sample ``index`` of ``spec`` -> (image, label pose (4,), valid).

    The label is the measured camera pose after placing, in the spec's frame.
    """
    rng = np.random.default_rng([spec.seed, index])
    sim.reset_scene()
    if spec.frame == 'base':
        _place_camera(sim, lambda: sample_pose(ranges, rng), index)
        if spec.randomize:   # after the pose draw: the same poses as without randomisation
            sim.randomize_appearance(rng, spec.variant)
    else:
        if spec.randomize:
            sim.randomize_appearance(rng, spec.variant)
        bx, by, _ = sim.block_xy_yaw
        sim.set_part_pose(bx + rng.uniform(-spec.part_offset_m, spec.part_offset_m),
                          by + rng.uniform(-spec.part_offset_m, spec.part_offset_m),
                          rng.uniform(-1.0, 1.0) * math.radians(spec.part_yaw_deg))
        _place_camera(sim, lambda: _camera_near_part(spec, sim, rng), index)
        if spec.randomize and spec.max_distractors:
            sim.place_distractors(rng, int(rng.integers(0, spec.max_distractors + 1)),
                                  reach=DISTRACTOR_REACH[spec.variant])
        if rng.uniform() < spec.negatives:
            _negative(sim, rng)
    image = sim.render()
    if spec.randomize and spec.sensor_effects:
        image = apply_sensor_effects(image, rng, spec.noise_std)
    elif spec.randomize and spec.noise_std > 0:
        noisy = image.astype(np.float32) + rng.normal(0.0, spec.noise_std, image.shape)
        image = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    if spec.frame == 'base':
        return image, sim.camera_pose(), True
    valid = sim.part_present and sim.part_visibility() == 1.0
    return image, sim.part_relative_camera_pose(), valid


class _Renderer:
    """One simulator (its own GL context) rendering samples of one spec."""

    def __init__(self, spec_dict):
        self.spec = CollectSpec.from_dict(spec_dict)
        self.sim = MH5Sim(self.spec.sim_config())
        self.ranges = pose_ranges(self.spec, self.sim.block_xy_yaw, self.sim.block_top_z)

    def __call__(self, task):
        index, root = task
        image, pose, valid = render_sample(self.sim, self.spec, self.ranges, index)
        if root is not None:
            ds.write_image(Path(root) / ds.image_name(index), image)
            image = None
        return index, pose, valid, image


_worker_renderer = None


def _init_worker(spec_dict):
    global _worker_renderer
    _worker_renderer = _Renderer(spec_dict)


def _worker_task(task):
    return _worker_renderer(task)


def render_samples(spec, indices, workers=1, root=None):
    """Yield (index, label pose, valid, image) for sample ``indices``, in completion order.

    With ``root`` each image is written to ``root/images/NNNNNN.png`` by the worker and
    ``None`` is yielded in its place.  ``workers > 1`` renders in 'spawn' processes, each
    with its own simulator (GL contexts belong to one thread).
    """
    tasks = [(int(i), None if root is None else str(root)) for i in indices]
    if workers <= 1 or len(tasks) <= 1:
        renderer = _Renderer(spec.to_dict())
        try:
            for task in tasks:
                yield renderer(task)
        finally:
            renderer.sim.close()
        return
    context = multiprocessing.get_context('spawn')
    with context.Pool(min(workers, len(tasks)), _init_worker, (spec.to_dict(),)) as pool:
        yield from pool.imap_unordered(_worker_task, tasks, chunksize=4)


def build_metadata(spec):
    """metadata.json content for ``spec`` (without the completion time)."""
    sim = MH5Sim(spec.sim_config(), render=False)
    config = sim.config
    metadata = {
        'format': ds.FORMAT_NAME,
        'format_version': ds.FORMAT_VERSION,
        'num_samples': spec.samples,
        'spec': spec.to_dict(),
        'pose_ranges': pose_ranges(spec, sim.block_xy_yaw, sim.block_top_z),
        'scene': {'block_xy_yaw': list(sim.block_xy_yaw), 'block_top_z': sim.block_top_z,
                  'sim_config': dataclasses.asdict(config)},
        'intrinsics': sim.intrinsics(),
        'image': {'width': config.width, 'height': config.height, 'encoding': 'PNG, RGB 8 bit'},
        'labels': {'file': ds.LABELS_FILE, 'columns': list(ds.LABEL_COLUMNS),
                   'units': {'x': 'm', 'y': 'm', 'z': 'm', 'rz': 'rad'},
                   'frame_id': FRAMES[spec.frame],
                   'frame': ('camera optical centre in the part frame (z above the part top), '
                             'measured after placing' if spec.frame == 'part' else
                             'base_link, camera optical centre, measured after placing')},
        'versions': ds.software_versions(),
    }
    return json.loads(json.dumps(metadata))


def _comparable(metadata):
    return {k: v for k, v in metadata.items() if k not in ('created', 'collect_seconds')}


def _differences(a, b):
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


def _read_done(partial):
    """Rows of an interrupted run whose image exists; a torn last line is dropped."""
    path = partial / PARTIAL_LABELS
    if not path.is_file():
        return {}
    text = path.read_text()
    lines = text.splitlines()
    if not text.endswith('\n'):
        lines = lines[:-1]
    rows = ds.parse_label_lines(lines, path, strict=False)
    return {i: (pose, valid) for i, (name, pose, valid) in rows.items()
            if (partial / name).is_file()}


def collect(out, spec, workers=1, progress=True):
    """Render ``spec`` into dataset directory ``out`` (via ``out.partial``); return ``out``.

    Resumes an interrupted ``out.partial`` of the same metadata, refuses one that differs, and
    returns at once when ``out`` is already this dataset.  Raises DatasetError otherwise.
    """
    from tqdm import tqdm
    out = Path(out)
    partial = ds.partial_dir(out)
    metadata = build_metadata(spec)
    if out.exists():
        if (out / ds.METADATA_FILE).is_file():
            if _comparable(ds.read_metadata(out / ds.METADATA_FILE)) == _comparable(metadata):
                return out
        raise ds.DatasetError(f'{out}: already exists with other contents; choose another '
                              f'--out or delete it')
    if (partial / ds.METADATA_FILE).is_file():
        existing = _comparable(ds.read_metadata(partial / ds.METADATA_FILE))
        differ = _differences(existing, _comparable(metadata))
        if differ:
            raise ds.DatasetError(f'{partial}: an unfinished dataset with different settings '
                                  f'({", ".join(differ)} differ); re-run with its settings '
                                  f'(see its metadata.json) or delete it')
    else:   # new, or killed before its metadata was written
        (partial / ds.IMAGES_DIR).mkdir(parents=True, exist_ok=True)
        ds.write_metadata(partial / ds.METADATA_FILE, metadata)
    done = _read_done(partial)
    todo = [i for i in range(spec.samples) if i not in done]
    start = time.monotonic()
    with open(partial / PARTIAL_LABELS, 'a', newline='') as labels, \
            tqdm(total=spec.samples, initial=len(done), desc=f'collect {out.name}', unit='img',
                 disable=not progress) as bar:
        writer = csv.writer(labels, lineterminator='\n')
        for index, pose, valid, _ in render_samples(spec, todo, workers, root=partial):
            writer.writerow(ds.format_label_row(index, pose, valid))
            labels.flush()
            done[index] = (pose, valid)
            bar.update()
    ds.write_labels(partial / ds.LABELS_FILE,
                    [ds.format_label_row(i, *done[i]) for i in range(spec.samples)])
    metadata['created'] = time.strftime('%Y-%m-%dT%H:%M:%S%z')
    metadata['collect_seconds'] = round(time.monotonic() - start, 1)
    ds.write_metadata(partial / ds.METADATA_FILE, metadata)
    os.remove(partial / PARTIAL_LABELS)
    os.rename(partial, out)
    return out



def default_workers():
    """min(2, CPU count): rendering is CPU-bound with software GL."""
    return max(1, min(2, os.cpu_count() or 1))


def add_arguments(parser):
    parser.add_argument('--out', required=True, type=Path,
                        help='dataset directory to create (written as DIR.partial until complete)')
    parser.add_argument('--config', type=Path, default=None,
                        help='dataset YAML (default: the package\'s config/dataset.yaml)')
    parser.add_argument('--samples', type=int, help='number of images (config: samples)')
    parser.add_argument('--seed', type=int, help='base seed of the pose draws (config: seed)')
    parser.add_argument('--standoff', type=float, nargs=2, metavar=('LOW', 'HIGH'),
                        help='camera standoff above the part top, m (config: standoff_m)')
    parser.add_argument('--x-offset', type=float,
                        help='max |camera x - part x|, m, base axes (config: x_offset_m)')
    parser.add_argument('--y-offset', type=float,
                        help='max |camera y - part y|, m, base axes (config: y_offset_m)')
    parser.add_argument('--rz-deg', type=float,
                        help='max |camera Rz - part yaw|, deg; 180 = any (config: rz_deg)')
    parser.add_argument('--randomize', action=argparse.BooleanOptionalAction, default=None,
                        help='domain randomisation: lights, colours, surfaces, distractors, sensor effects')
    parser.add_argument('--noise-std', type=float,
                        help='sensor noise std, grey levels, with --randomize (config: noise_std)')
    parser.add_argument('--frame', choices=sorted(FRAMES),
                        help='label frame: part (camera pose relative to the part) or base '
                             '(the paper\'s base_link poses) (config: frame)')
    parser.add_argument('--negatives', type=float,
                        help='fraction of negative images, frame part (config: negatives)')
    parser.add_argument('--variant', choices=SCENE_VARIANTS,
                        help='randomisation set: train, train_wide (more surfaces) or eval; no '
                             'training set shares a surface with eval (config: variant)')
    parser.add_argument('--part-offset', type=float,
                        help='max |part centre - nominal| per axis, m (config: part_offset_m)')
    parser.add_argument('--width', type=int, help='image width in pixels (config: sim.width)')
    parser.add_argument('--height', type=int, help='image height in pixels (config: sim.height)')
    parser.add_argument('--workers', type=int, default=default_workers(),
                        help='render processes (default: %(default)s)')


def spec_from_args(args):
    """The CollectSpec of parsed ``collect`` arguments."""
    sim = {k: v for k, v in (('width', args.width), ('height', args.height)) if v is not None}
    return load_spec(args.config, samples=args.samples, seed=args.seed,
                     standoff_m=args.standoff, x_offset_m=args.x_offset,
                     y_offset_m=args.y_offset, rz_deg=args.rz_deg, randomize=args.randomize,
                     noise_std=args.noise_std, frame=args.frame, negatives=args.negatives,
                     variant=args.variant, part_offset_m=args.part_offset, sim=sim)


def run(args):
    try:
        spec = spec_from_args(args)
        out = collect(args.out, spec, workers=args.workers)
    except (ValueError, FileNotFoundError, ds.DatasetError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    print(f'dataset {out}: {spec.samples} images, seed {spec.seed}'
          f'{", randomized" if spec.randomize else ""}')
    return 0

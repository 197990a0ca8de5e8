"""``cnn_ibvs collect``: render a labelled image dataset from the simulator.

The camera is placed (straight down) at poses drawn uniformly around the block: standoff,
x / y offsets and Rz from ``config/dataset.yaml``, overridable by flags.  Pose ``i`` (and, with
``--randomize``, its appearance and sensor noise) comes from a generator seeded with
``(seed, i)`` only, so a dataset is the same whatever the worker count or interruptions.
The format is described in :mod:`cnn_ibvs_ros.dataset`.  ``render_samples`` is shared with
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

import numpy as np
import yaml

from cnn_ibvs_ros import dataset as ds
from cnn_ibvs_ros.pose import DOF_NAMES, wrap_angle
from cnn_ibvs_ros.sim import MH5Sim, SimConfig

CONFIG_NAME = 'dataset.yaml'
PARTIAL_LABELS = 'labels.partial.csv'
MAX_PLACE_ATTEMPTS = 100


@dataclasses.dataclass(frozen=True)
class CollectSpec:
    """What to render; see config/dataset.yaml for the meaning of each field."""

    samples: int = 5000
    seed: int = 0
    standoff_m: tuple = (0.23, 0.42)
    x_offset_m: float = 0.05
    y_offset_m: float = 0.05
    rz_deg: float = 35.0
    randomize: bool = False
    noise_std: float = 3.0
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
        if not 0.0 < self.rz_deg < 180.0:
            problems.append(f'rz_deg must be in (0, 180), got {self.rz_deg}')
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
        for key in ('x_offset_m', 'y_offset_m', 'rz_deg', 'noise_std'):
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
    source = Path(__file__).resolve().parents[1] / 'config' / CONFIG_NAME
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
    """Absolute sampling ranges {dof: [low, high]} in base_link (m, rad)."""
    bx, by, byaw = block_xy_yaw
    rz = math.radians(spec.rz_deg)
    lo, hi = spec.standoff_m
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


def render_sample(sim, spec, ranges, index):
    """Place the camera at pose ``index`` of ``spec`` and render: (image, measured pose)."""
    rng = np.random.default_rng([spec.seed, index])
    for _ in range(MAX_PLACE_ATTEMPTS):
        try:
            sim.place(sample_pose(ranges, rng))
            break
        except ValueError:
            continue   # unreachable draw: the next draw of the same generator replaces it
    else:
        raise RuntimeError(f'sample {index}: no reachable pose in {MAX_PLACE_ATTEMPTS} draws; '
                           f'are the ranges inside the workspace {sim.workspace}?')
    if spec.randomize:
        sim.randomize_appearance(rng)
    image = sim.render()
    if spec.randomize and spec.noise_std > 0:
        noisy = image.astype(np.float32) + rng.normal(0.0, spec.noise_std, image.shape)
        image = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return image, sim.camera_pose()


class _Renderer:
    """One simulator (its own GL context) rendering samples of one spec."""

    def __init__(self, spec_dict):
        self.spec = CollectSpec.from_dict(spec_dict)
        self.sim = MH5Sim(self.spec.sim_config())
        self.ranges = pose_ranges(self.spec, self.sim.block_xy_yaw, self.sim.block_top_z)

    def __call__(self, task):
        index, root = task
        image, pose = render_sample(self.sim, self.spec, self.ranges, index)
        if root is not None:
            ds.write_image(Path(root) / ds.image_name(index), image)
            image = None
        return index, pose, image


_worker_renderer = None


def _init_worker(spec_dict):
    global _worker_renderer
    _worker_renderer = _Renderer(spec_dict)


def _worker_task(task):
    return _worker_renderer(task)


def render_samples(spec, indices, workers=1, root=None):
    """Yield (index, measured pose, image) for sample ``indices``, in completion order.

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
                   'frame': 'base_link, camera optical centre, measured after placing'},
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
    return {i: pose for i, (name, pose) in rows.items() if (partial / name).is_file()}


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
        for index, pose, _ in render_samples(spec, todo, workers, root=partial):
            writer.writerow(ds.format_label_row(index, pose))
            labels.flush()
            done[index] = pose
            bar.update()
    ds.write_labels(partial / ds.LABELS_FILE,
                    [ds.format_label_row(i, done[i]) for i in range(spec.samples)])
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
                        help='camera standoff above the block top, m (config: standoff_m)')
    parser.add_argument('--x-offset', type=float, help='max |x - block x|, m (config: x_offset_m)')
    parser.add_argument('--y-offset', type=float, help='max |y - block y|, m (config: y_offset_m)')
    parser.add_argument('--rz-deg', type=float, help='max |Rz - block yaw|, deg (config: rz_deg)')
    parser.add_argument('--randomize', action=argparse.BooleanOptionalAction, default=None,
                        help='domain randomisation: random light/colours + sensor noise per image')
    parser.add_argument('--noise-std', type=float,
                        help='sensor noise std, grey levels, with --randomize (config: noise_std)')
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
                     noise_std=args.noise_std, sim=sim)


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

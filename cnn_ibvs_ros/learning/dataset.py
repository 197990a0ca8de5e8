"""On-disk format of a labelled image dataset (written by ``cnn_ibvs collect``).

A dataset is a directory a person can inspect with ordinary tools::

    <dir>/images/000000.png ...  the rendered camera images, RGB PNG (480x360 by default)
    <dir>/labels.csv             one row per image: index,file,x,y,z,rz,valid; '#' lines
                                 document the units (x, y, z in metres, rz in radians) and
                                 the frame (metadata.json ``labels.frame``: the camera pose in
                                 the part's frame, or in base_link for ``frame: base``
                                 datasets); valid is 1 when the whole part is in view, 0 for
                                 negatives (no part, part partly or fully out of view)
    <dir>/metadata.json          everything needed to reproduce the images: sampling ranges,
                                 seed, simulator settings, scene, camera intrinsics, versions
    <dir>/cache/<W>x<H>.npy      optional: all images resized to a network input size, one
                                 (N, H, W, 3) uint8 array; built by training on first use,
                                 safe to delete

A dataset being written lives in ``<dir>.partial/`` and is renamed to ``<dir>`` only when
complete, so a directory without the suffix is always whole.
"""
import csv
import hashlib
import io
import json
import os
import platform
from pathlib import Path

import cv2
import numpy as np

from cnn_ibvs_ros.core.pose import DOF_NAMES

FORMAT_NAME = 'cnn_ibvs_ros.dataset'   # a format marker, not a module path
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)   # version 1: no valid column (every image valid)
PARTIAL_SUFFIX = '.partial'
LABELS_FILE = 'labels.csv'
METADATA_FILE = 'metadata.json'
IMAGES_DIR = 'images'
CACHE_DIR = 'cache'
LABEL_COLUMNS = ('index', 'file') + DOF_NAMES + ('valid',)
LABELS_DOC = (
    '# cnn_ibvs_ros dataset labels, one row per image.',
    '# index: sample number (the pose is derived from (seed, index), see metadata.json)',
    '# file: image path relative to this directory (RGB PNG)',
    '# x, y, z: camera optical centre, metres, in the frame named by metadata.json labels.frame',
    '#   (part: the part frame, z above the part top; base: base_link)',
    '# rz: camera heading about z in that frame, radians in (-pi, pi]',
    '# valid: 1 when the whole part is in view, 0 for a negative image',
)


class DatasetError(Exception):
    """A dataset directory is missing, incomplete or malformed (the message says which)."""


def image_name(index):
    """Relative path of image ``index`` inside a dataset directory."""
    return f'{IMAGES_DIR}/{index:06d}.png'


def partial_dir(directory):
    """The work-in-progress directory ``<dir>.partial`` of a dataset ``<dir>``."""
    directory = Path(directory)
    return directory.with_name(directory.name + PARTIAL_SUFFIX)


def software_versions():
    """Versions of the software that shapes a dataset or a model (plain strings)."""
    import importlib.metadata

    import mujoco
    try:
        package = importlib.metadata.version('cnn_ibvs_ros')
    except importlib.metadata.PackageNotFoundError:
        package = 'unknown'
    return {'cnn_ibvs_ros': package, 'python': platform.python_version(),
            'numpy': str(np.__version__), 'mujoco': str(mujoco.__version__),
            'opencv': str(cv2.__version__)}


def _atomic_write_bytes(path, data):
    path = Path(path)
    tmp = path.with_name(path.name + '.tmp')
    with open(tmp, 'wb') as f:
        f.write(data)
    os.replace(tmp, path)


def write_image(path, rgb):
    """Write an (H, W, 3) uint8 RGB image as PNG, atomically (no half-written file)."""
    ok, png = cv2.imencode('.png', np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise DatasetError(f'{path}: PNG encoding failed')
    _atomic_write_bytes(path, png.tobytes())


def read_image(path):
    """Read a PNG written by :func:`write_image` -> (H, W, 3) uint8 RGB."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DatasetError(f'{path}: missing or unreadable image')
    return bgr[:, :, ::-1].copy()


def format_label_row(index, pose, valid=True):
    """One labels.csv row (floats written exactly, so labels round-trip)."""
    return ([str(int(index)), image_name(index)] + [repr(float(v)) for v in pose]
            + [str(int(bool(valid)))])


def write_labels(path, rows):
    """Write labels.csv atomically from rows made by :func:`format_label_row`."""
    text = io.StringIO()
    text.write('\n'.join(LABELS_DOC) + '\n')
    writer = csv.writer(text, lineterminator='\n')
    writer.writerow(LABEL_COLUMNS)
    writer.writerows(rows)
    _atomic_write_bytes(path, text.getvalue().encode())


def parse_label_lines(lines, source, strict=True):
    """Parse label rows -> {index: (file, pose, valid)}; '#' and header lines are skipped.

    Rows without the valid column (format version 1) read as valid.  With ``strict=False``
    malformed rows (an interrupted append) are dropped instead of raising.
    """
    rows = {}
    for number, row in enumerate(csv.reader(lines), 1):
        if not row or row[0].startswith('#') or row[0] == LABEL_COLUMNS[0]:
            continue
        try:
            if len(row) not in (len(LABEL_COLUMNS) - 1, len(LABEL_COLUMNS)):
                raise ValueError(f'expected {len(LABEL_COLUMNS)} columns {LABEL_COLUMNS}')
            pose = np.array([float(v) for v in row[2:6]])
            if not np.all(np.isfinite(pose)):
                raise ValueError('non-finite pose')
            valid = row[6] if len(row) == len(LABEL_COLUMNS) else '1'
            if valid not in ('0', '1'):
                raise ValueError(f'valid must be 0 or 1, got {valid!r}')
            rows[int(row[0])] = (row[1], pose, valid == '1')
        except ValueError as exc:
            if strict:
                raise DatasetError(f'{source}: line {number}: {exc}: {row}') from None
    return rows


def write_metadata(path, metadata):
    """Write metadata.json atomically (indented, sorted keys)."""
    _atomic_write_bytes(path, (json.dumps(metadata, indent=2, sort_keys=True) + '\n').encode())


def read_metadata(path):
    """Read a metadata.json and check it names this format."""
    path = Path(path)
    try:
        metadata = json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetError(f'{path}: missing (not a cnn_ibvs_ros dataset?)') from None
    except (OSError, ValueError) as exc:
        raise DatasetError(f'{path}: unreadable metadata: {exc}') from None
    if not isinstance(metadata, dict) or metadata.get('format') != FORMAT_NAME:
        raise DatasetError(f'{path}: not a {FORMAT_NAME} metadata file')
    if metadata.get('format_version') not in READABLE_VERSIONS:
        raise DatasetError(f'{path}: dataset format version {metadata.get("format_version")}, '
                           f'this software reads versions {list(READABLE_VERSIONS)}')
    return metadata


def cached_array(path, shape, build):
    """The uint8 array of ``shape`` cached at ``path``, or ``build()`` saved there first.

    An unreadable or mis-shaped cache is rebuilt; the write is atomic, and skipped where the
    folder is read-only (the array is still returned).
    """
    if path.is_file():
        try:
            array = np.load(path)
            if array.shape == tuple(shape) and array.dtype == np.uint8:
                return array
        except (OSError, ValueError):
            pass   # unreadable cache: rebuild it below
    array = build()
    try:
        path.parent.mkdir(exist_ok=True)
        tmp = path.with_name(path.stem + '.tmp.npy')
        np.save(tmp, array)
        os.replace(tmp, path)
    except OSError:
        pass   # read-only dataset: work without a cache
    return array


class Dataset:
    """A complete dataset directory, opened for reading.

    Attributes: ``directory``, ``metadata`` (dict), ``files`` (relative image paths),
    ``poses`` ((N, 4) float64, m / rad), ``valid`` ((N,) bool), ``frame`` ('part' or
    'base_link'), ``fingerprint`` (sha256 of labels and metadata).
    """

    def __init__(self, directory):
        self.directory = Path(directory)
        if self.directory.name.endswith(PARTIAL_SUFFIX):
            raise DatasetError(f'{self.directory}: an unfinished dataset; run `cnn_ibvs collect` '
                               f'again with the same options to complete it')
        if not self.directory.is_dir():
            hint = ' (an unfinished one exists: re-run collect to finish it)' \
                if partial_dir(self.directory).is_dir() else ''
            raise DatasetError(f'{self.directory}: no such dataset directory{hint}')
        self.metadata = read_metadata(self.directory / METADATA_FILE)
        labels_path = self.directory / LABELS_FILE
        try:
            labels_bytes = labels_path.read_bytes()
        except FileNotFoundError:
            raise DatasetError(f'{labels_path}: missing') from None
        rows = parse_label_lines(labels_bytes.decode().splitlines(), labels_path)
        count = self.metadata.get('num_samples')
        if sorted(rows) != list(range(len(rows))) or len(rows) != count:
            raise DatasetError(f'{labels_path}: expected rows for indices 0..{count - 1}, '
                               f'found {len(rows)} rows')
        self.files = [rows[i][0] for i in range(count)]
        self.poses = np.stack([rows[i][1] for i in range(count)]) if count else np.zeros((0, 4))
        self.valid = np.array([rows[i][2] for i in range(count)], dtype=bool)
        self.frame = self.metadata.get('labels', {}).get('frame_id', 'base_link')
        missing = [f for f in self.files if not (self.directory / f).is_file()]
        if missing:
            raise DatasetError(f'{self.directory}: {len(missing)} image(s) missing, '
                               f'e.g. {missing[0]}')
        digest = hashlib.sha256(labels_bytes)
        digest.update((self.directory / METADATA_FILE).read_bytes())
        self.fingerprint = digest.hexdigest()

    def __len__(self):
        return len(self.files)

    @property
    def pose_ranges(self):
        """Absolute sampling ranges {dof: [low, high]} (m, rad) from the metadata."""
        return self.metadata['pose_ranges']

    def image(self, i):
        """Image ``i`` as (H, W, 3) uint8 RGB."""
        return read_image(self.directory / self.files[i])

    def images(self, resize=None, size=None, progress=True):
        """All images as one (N, H, W, 3) uint8 array.

        With ``resize`` (a function images -> resized array, e.g. ``network.resize_images``)
        and ``size`` (W, H), images are resized and the result is cached in
        ``cache/<W>x<H>.npy`` so later runs skip decoding the PNGs.
        """
        from tqdm import tqdm

        def decode():
            out = None
            for i in tqdm(range(len(self)), desc=f'read {self.directory.name}', unit='img',
                          disable=not progress, leave=False):
                image = self.image(i)
                if resize is not None:
                    image = resize(image, size)[0]
                if out is None:
                    out = np.empty((len(self),) + image.shape, np.uint8)
                out[i] = image
            return out

        if size is None:
            return decode()
        return cached_array(self.directory / CACHE_DIR / f'{size[0]}x{size[1]}.npy',
                            (len(self), size[1], size[0], 3), decode)

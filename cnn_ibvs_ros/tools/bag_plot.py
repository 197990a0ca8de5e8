"""Plot a servo run as in the paper's Figs. 8-11: per-DOF error against step and time.

The run comes either from a bag (``cnn_ibvs plot BAG``; ours or one from ``ros2 bag record``,
MCAP or sqlite3) or from in-memory arrays (:class:`ServoSeries`, used by the demo), and both
go through :func:`plot_servo_run`.  One step is one ``servo/error`` message (one control
update).  Time axes use the bag receive time (one clock for every topic), with 0 at the first
error sample.  Figures are drawn with matplotlib's Agg canvas, no display needed.
"""
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from tqdm import tqdm

from cnn_ibvs_ros.nodes.msg_conversions import pose_stamped_to_pose4, twist_stamped_to_twist4
from cnn_ibvs_ros.core.pose import DISPLAY_SCALE, pose_error, wrap_angle

ERROR_TOPIC = 'servo/error'
CMD_TOPIC = 'cmd_twist'
GT_TOPIC = 'ground_truth/camera_pose'
GOAL_TOPIC = 'pose_estimate/goal'
CONVERGED_TOPIC = 'servo/converged'

#: Bags with fewer messages to read are read without a progress bar.
PROGRESS_MIN_MESSAGES = 20_000
#: A pause in cmd_twist longer than this (s) is drawn as a gap (the controller is silent while
#: disabled), not as a line across it.
CMD_GAP_S = 0.25
#: Stamps closer than this are the same camera frame (goal estimate vs ground truth).
STAMP_MATCH_NS = 1_000_000

_DOF_UNITS = (('x', 'mm'), ('y', 'mm'), ('z', 'mm'), ('Rz', 'deg'))
_PAPER_FIGS = (8, 9, 10, 11)


class BagContentError(ValueError):
    """The bag cannot be plotted (missing topic, ambiguous namespace, unreadable)."""


def _empty():
    return np.zeros((0,))


def _empty4():
    return np.zeros((0, 4))


@dataclass
class ServoSeries:
    """A servo run as arrays; times in seconds on one clock, values in m, rad (per second).

    ``error``: (N, 4) e = r_c - r* (x, y, z, Rz) per control step at ``error_t``;
    ``cmd``: (M, 4) commanded vx, vy, vz, wz at ``cmd_t``;
    ``gt_error``: optional (K, 4) ground-truth error at ``gt_t``;
    ``gt_step_error``: optional (N, 4) ground-truth error of the frame each step was computed
    from (NaN where unknown); if None it is interpolated from ``gt_error`` at ``error_t``;
    ``converged_t``: time the controller reported convergence, if it did.
    """

    error_t: np.ndarray
    error: np.ndarray
    cmd_t: np.ndarray = field(default_factory=_empty)
    cmd: np.ndarray = field(default_factory=_empty4)
    gt_t: np.ndarray = field(default_factory=_empty)
    gt_error: np.ndarray = field(default_factory=_empty4)
    gt_step_error: np.ndarray = None
    converged_t: float = None
    title: str = ''

    def __post_init__(self):
        for t_name, v_name in (('error_t', 'error'), ('cmd_t', 'cmd'), ('gt_t', 'gt_error')):
            times = np.asarray(getattr(self, t_name), dtype=float).reshape(-1)
            values = np.asarray(getattr(self, v_name), dtype=float).reshape(-1, 4)
            if len(values) != len(times):
                raise ValueError(f'{v_name}: {len(values)} samples but {len(times)} times')
            setattr(self, t_name, times)
            setattr(self, v_name, values)
        if not len(self.error):
            raise ValueError('no servo error samples to plot')
        if self.gt_step_error is None and len(self.gt_t):
            self.gt_step_error = _interpolate(self.gt_t, self.gt_error, self.error_t)
        if self.gt_step_error is not None:
            self.gt_step_error = np.asarray(self.gt_step_error, dtype=float).reshape(-1, 4)
            if len(self.gt_step_error) != len(self.error):
                raise ValueError(f'gt_step_error: {len(self.gt_step_error)} samples but '
                                 f'{len(self.error)} steps')


def _bag_path(path):
    """The bag directory of a bag dir, or of a .mcap/.db3/metadata.yaml inside one."""
    path = Path(path)
    if path.is_file() and path.parent.joinpath('metadata.yaml').is_file():
        return path.parent
    return path


def default_plot_path(bag):
    """``<bag>_servo.png`` next to the bag directory."""
    bag = _bag_path(bag)
    return bag.with_name(bag.name + '_servo.png')


def _stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _pose4(msg):
    try:
        return pose_stamped_to_pose4(msg)
    except ValueError:              # zero quaternion: not a pose
        return (math.nan,) * 4


def _describe_topics(reader):
    topics = sorted((c.topic, c.msgtype, c.msgcount) for c in reader.connections)
    return ', '.join(f'{t} [{m}] ({n} msgs)' for t, m, n in topics) or 'none'


def _pick_error_topic(reader, namespace):
    """The fully qualified servo/error topic to plot and its namespace prefix."""
    topics = {c.topic for c in reader.connections}
    if namespace is not None:
        ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
        candidates = [t for t in topics if t == f'{ns}/{ERROR_TOPIC}']
    else:
        candidates = sorted(t for t in topics if t.endswith('/' + ERROR_TOPIC))
    if not candidates:
        where = f' in namespace {namespace!r}' if namespace is not None else ''
        raise BagContentError(
            f'bag has no {ERROR_TOPIC} topic{where} (geometry_msgs/msg/TwistStamped); '
            f'its topics: {_describe_topics(reader)}')
    if len(candidates) > 1:
        raise BagContentError(f'bag has several {ERROR_TOPIC} topics ({", ".join(candidates)});'
                              ' choose one with --namespace')
    topic = candidates[0]
    return topic, topic[:-len('/' + ERROR_TOPIC)]


def read_servo_bag(bag, namespace=None):
    """Read a servo run from a rosbag2 bag (MCAP or sqlite3) into a :class:`ServoSeries`.

    The ground-truth error needs the goal's true pose: it is the ground-truth camera pose whose
    header stamp matches the ``pose_estimate/goal`` stamp (goal captured from the live camera);
    without such a match the series has no ground truth.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    bag = _bag_path(bag)
    typestore = get_typestore(getattr(Stores, 'ROS2_JAZZY', None) or Stores.ROS2_HUMBLE)
    try:
        reader = AnyReader([bag], default_typestore=typestore)
        reader.open()
    except (AnyReaderError, FileNotFoundError) as exc:
        raise BagContentError(f'cannot read bag {bag}: {exc}') from None
    try:
        error_topic, ns = _pick_error_topic(reader, namespace)
        names = {error_topic: 'error', ns + '/' + CMD_TOPIC: 'cmd', ns + '/' + GT_TOPIC: 'gt',
                 ns + '/' + GOAL_TOPIC: 'goal', ns + '/' + CONVERGED_TOPIC: 'converged'}
        rows = {kind: [] for kind in names.values()}
        connections = [c for c in reader.connections if c.topic in names]
        total = sum(c.msgcount for c in connections)
        messages = tqdm(reader.messages(connections=connections), total=total, unit='msg',
                        desc=f'reading {bag.name}', disable=total < PROGRESS_MIN_MESSAGES)
        for conn, t_ns, raw in messages:
            kind = names[conn.topic]
            msg = reader.deserialize(raw, conn.msgtype)
            if kind in ('error', 'cmd'):
                rows[kind].append((t_ns, _stamp_ns(msg.header), *twist_stamped_to_twist4(msg)))
            elif kind in ('gt', 'goal'):
                rows[kind].append((t_ns, _stamp_ns(msg.header), *_pose4(msg)))
            else:
                rows[kind].append((t_ns, float(msg.data)))
    except AnyReaderError as exc:
        raise BagContentError(f'cannot read bag {bag}: {exc}') from None
    finally:
        reader.close()
    return _series_from_rows(rows, title=f'{bag.name}{"  " + ns if ns else ""}')


def _series_from_rows(rows, title):
    def array(kind, n_cols):
        return np.array(rows[kind], dtype=float).reshape(-1, n_cols)

    error, cmd, gt, goal, conv = (array('error', 6), array('cmd', 6), array('gt', 6),
                                  array('goal', 6), array('converged', 2))
    if not len(error):
        raise BagContentError(f'the {ERROR_TOPIC} topic has no messages')
    t0 = error[0, 0]

    def seconds(t_ns):
        return (t_ns - t0) * 1e-9

    gt_t, gt_error, gt_step_error = _empty(), _empty4(), None
    goal = goal[np.isfinite(goal[:, 2:]).all(axis=1)]        # an all-NaN goal = "cleared"
    goal_frames = _same_frame(gt[:, 1], goal[:, 1])          # each goal's camera frame
    goal_frames = goal_frames[goal_frames >= 0]
    if len(goal_frames):
        # each ground-truth sample against the goal taken last before it (a run may hold
        # several goals, e.g. one per demo trial); samples before the first goal use the first
        which = np.searchsorted(gt[goal_frames, 0], gt[:, 0], side='right') - 1
        goal_true = gt[goal_frames[np.maximum(which, 0)], 2:]
        gt_t, gt_error = seconds(gt[:, 0]), pose_error(gt[:, 2:], goal_true)
        frames = _same_frame(gt[:, 1], error[:, 1])
        gt_step_error = np.where((frames >= 0)[:, None], gt_error[frames], np.nan)
    after = conv[(conv[:, 1] > 0.5) & (conv[:, 0] >= t0)]
    return ServoSeries(
        error_t=seconds(error[:, 0]), error=error[:, 2:],
        cmd_t=seconds(cmd[:, 0]), cmd=cmd[:, 2:],
        gt_t=gt_t, gt_error=gt_error, gt_step_error=gt_step_error,
        converged_t=seconds(after[0, 0]) if len(after) else None,
        title=title)


def _same_frame(stamps, wanted):
    """Index in ``stamps`` of the stamp within STAMP_MATCH_NS of each wanted one, else -1."""
    if not len(stamps):
        return np.full(len(wanted), -1)
    order = np.argsort(stamps)
    pos = np.searchsorted(stamps[order], wanted)
    lo, hi = order[np.clip(pos - 1, 0, len(order) - 1)], order[np.clip(pos, 0, len(order) - 1)]
    best = np.where(np.abs(stamps[lo] - wanted) <= np.abs(stamps[hi] - wanted), lo, hi)
    return np.where(np.abs(stamps[best] - wanted) <= STAMP_MATCH_NS, best, -1)


def _interpolate(gt_t, gt_error, times):
    """Ground-truth error interpolated at ``times`` (Rz unwrapped first)."""
    values = gt_error.copy()
    values[:, 3] = np.unwrap(values[:, 3])
    out = np.column_stack([np.interp(times, gt_t, values[:, k]) for k in range(4)])
    out[:, 3] = wrap_angle(out[:, 3])
    return out


def _final_summary(series):
    final = series.error[-1] * DISPLAY_SCALE
    text = ', '.join(f'{dof}={v:+.1f} {unit}' for (dof, unit), v in zip(_DOF_UNITS, final))
    steps = len(series.error)
    conv = (f'converged at {series.converged_t:.2f} s' if series.converged_t is not None
            else 'not converged')
    return f'{steps} steps, {conv}; final estimated error: {text}'


def _break_gaps(t, values, gap=CMD_GAP_S):
    """Insert NaN rows where commands pause longer than ``gap`` s, so no line bridges a pause."""
    if len(t) < 2:
        return t, values
    cut = np.nonzero(np.diff(t) > gap)[0] + 1
    return (np.insert(t, cut, np.nan),
            np.insert(values, cut, np.full(values.shape[1], np.nan), axis=0))


def plot_servo_run(series, path, title=None):
    """Draw errors vs step and time (paper Figs. 8-11) and the commands; save a PNG at ``path``.

    Returns the path written.
    """
    path = Path(path)
    steps = np.arange(len(series.error))
    has_gt = series.gt_step_error is not None
    gt_steps = series.gt_step_error * DISPLAY_SCALE if has_gt else None
    span = np.concatenate([series.error_t, series.cmd_t,
                           [] if series.converged_t is None else [series.converged_t]])
    t_lo, t_hi = min(0.0, span.min()), max(span.max(), 1e-3)
    t_lim = (t_lo - 0.02 * (t_hi - t_lo), t_hi + 0.02 * (t_hi - t_lo))

    fig = Figure(figsize=(13, 15), dpi=100, layout='constrained')
    axes = fig.subplots(5, 2)
    fig.suptitle(f'{title or series.title or "servo run"}\n{_final_summary(series)}')
    for k, (dof, unit) in enumerate(_DOF_UNITS):
        ax_step, ax_time = axes[k]
        name, label = f'{dof} error', f'{dof} error [{unit}]'
        values = series.error[:, k] * DISPLAY_SCALE[k]
        ax_step.plot(steps, values, 'o-', ms=3, color='C0', label='estimate (servo/error)')
        ax_time.plot(series.error_t, values, '-', color='C0', label='estimate (servo/error)')
        if has_gt:
            ax_step.plot(steps, gt_steps[:, k], 's--', ms=2, color='C3', label='ground truth')
        if len(series.gt_t):
            ax_time.plot(series.gt_t, series.gt_error[:, k] * DISPLAY_SCALE[k], '--', color='C3',
                         label='ground truth')
        ax_step.set_title(f'{name} vs step (cf. paper Fig. {_PAPER_FIGS[k]})')
        ax_time.set_title(f'{name} vs time')
        ax_step.set_xlabel('step')
        ax_step.set_ylabel(label)
        ax_time.set_ylabel(label)
    ax_lin, ax_ang = axes[4]
    cmd_t, cmd = _break_gaps(series.cmd_t, series.cmd)
    for k, name in enumerate(('vx', 'vy', 'vz')):
        ax_lin.plot(cmd_t, cmd[:, k] * 1e3, '-', color=f'C{k}', label=name)
    ax_ang.plot(cmd_t, np.degrees(cmd[:, 3]), '-', color='C3', label='wz')
    ax_lin.set_title('commanded linear velocity (cmd_twist)')
    ax_ang.set_title('commanded angular velocity (cmd_twist)')
    ax_lin.set_ylabel('velocity [mm/s]')
    ax_ang.set_ylabel('angular velocity [deg/s]')
    if not len(series.cmd_t):
        for ax in (ax_lin, ax_ang):
            ax.text(0.5, 0.5, 'no cmd_twist messages', ha='center', va='center',
                    transform=ax.transAxes)
    time_axes = [*axes[:4, 1], ax_lin, ax_ang]
    for ax in time_axes:
        ax.set_xlabel('time [s]')
        ax.set_xlim(*t_lim)
        if series.converged_t is not None:
            ax.axvline(series.converged_t, color='C2', ls=':', label='converged')
    for ax in axes.flat:
        ax.axhline(0.0, color='0.6', lw=0.8)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc='best', fontsize='small')
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def add_arguments(parser):
    """Arguments of ``cnn_ibvs plot``."""
    parser.add_argument('bag', type=Path,
                        help='rosbag2 bag directory (MCAP or sqlite3) with servo/error')
    parser.add_argument('-o', '--output', type=Path, default=None,
                        help='PNG to write (default: <bag>_servo.png next to the bag)')
    parser.add_argument('-n', '--namespace', default=None,
                        help='namespace of the servo topics (default: the only one in the bag)')
    parser.add_argument('--title', default=None, help='figure title (default: the bag name)')


def run(args):
    """``cnn_ibvs plot``: read the bag, write the PNG, print where it went."""
    try:
        series = read_servo_bag(args.bag, namespace=args.namespace)
    except BagContentError as exc:
        print(f'error: {exc}')
        return 1
    out = plot_servo_run(series, args.output or default_plot_path(args.bag), title=args.title)
    print(f'{len(series.error)} steps plotted to {out}')
    return 0

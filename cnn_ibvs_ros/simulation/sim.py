"""MuJoCo simulation of the MH5 with its eye-in-hand camera (no ROS).

``MH5Sim`` steps the physics, turns Cartesian camera velocity commands (vx, vy, vz, wz in
``base_link``) into joint motion through :class:`~cnn_ibvs_ros.simulation.kinematics.CameraKinematics`,
keeps the camera inside a workspace box, renders the camera and reports the ground-truth
4-DOF camera pose.  Rendering needs a GL context (``MUJOCO_GL=egl`` headless); the context
belongs to the thread that created the sim, so call :meth:`MH5Sim.render` from that thread.
"""
import functools
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

import mujoco
import numpy as np

from cnn_ibvs_ros.core.estimate import BASE_FRAME
from cnn_ibvs_ros.core.gl_preload import preload_before_gl
from cnn_ibvs_ros.core.pose import pose4_from_site, wrap_angle
from cnn_ibvs_ros.simulation.kinematics import CAMERA_SITE, JOINT_NAMES, CameraKinematics

MODEL_PATH = Path(__file__).parent / 'assets' / 'mh5_scene.xml'
CAMERA_NAME = 'eye_in_hand'
PLATFORM_TOP_Z = 0.05
BLOCK_HEIGHT = 0.012
WALL_BRAKE_TIME = 0.05  # s, time constant of the approach to a workspace wall


MSAA_SAMPLES = (0, 2, 4, 8)     # the camera's anti-aliasing choices (SimConfig.msaa_samples)


@dataclass
class SimConfig:
    """Simulator settings; every field has the documented default (config/mh5_sim.yaml)."""

    width: int = 480
    height: int = 360
    fovy_deg: float = 45.0                   # vertical field of view (horizontal 57.8 deg at 4:3)
    block_xy_yaw: tuple = (0.40, 0.0, 0.0)   # block centre x, y (m) and yaw (rad) on the platform
    home_joints_deg: tuple = (0.0, 5.0, -24.0, 0.0, -61.0, 0.0)
    workspace_min: tuple = (0.32, -0.09, 0.28)   # camera optical centre box in base_link (m)
    workspace_max: tuple = (0.48, 0.09, 0.50)
    max_linear_speed: float = 0.25           # m/s, per axis
    max_angular_speed: float = 1.5           # rad/s
    seed: int = 0
    # Multisample anti-aliasing of the camera (samples per pixel; 0 = off).  A real camera
    # integrates light over each pixel, so an edge's sub-pixel place shows in its pixels'
    # shades; without it an edge square to the pixel grid jumps from pixel to pixel.
    msaa_samples: int = 4

    def __post_init__(self):
        if isinstance(self.msaa_samples, bool) or self.msaa_samples not in MSAA_SAMPLES:
            raise ValueError(f'msaa_samples must be one of {list(MSAA_SAMPLES)}, '
                             f'got {self.msaa_samples!r}')
        self.msaa_samples = int(self.msaa_samples)

    @classmethod
    def from_dict(cls, values):
        """Build from a mapping, refusing unknown keys (a typo must not pass silently)."""
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f'unknown simulator setting(s): {sorted(unknown)}; known: {sorted(known)}')
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


@dataclass
class _Appearance:
    light_pos: np.ndarray = field(default=None)
    light_dir: np.ndarray = field(default=None)
    light_diffuse: np.ndarray = field(default=None)
    mat_rgba: np.ndarray = field(default=None)
    mat_texrepeat: np.ndarray = field(default=None)
    geom_matid: np.ndarray = field(default=None)
    geom_rgba: np.ndarray = field(default=None)
    headlight_ambient: np.ndarray = field(default=None)


# The part's footprint (m, in its own frame) and height: its bounding box for visibility checks.
PART_HALF_EXTENT = (0.0275, 0.0165)
PART_CORNERS = np.array([[sx * PART_HALF_EXTENT[0], sy * PART_HALF_EXTENT[1], z]
                         for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, BLOCK_HEIGHT)])
# The part's silhouette looking down (m, its own frame, counter-clockwise; see mh5_scene.xml):
# block_body's footprint, block_chamfer's corner and the corner of block_rib that overhangs
# the +y side.  PART_OUTLINE_HEIGHTS: the height above the platform of the top edge along
# each side (corner i to i + 1): the body's top, PART_OUTLINE_Z, but the rib's, and
# block_step's (BLOCK_HEIGHT) where the step is flush with the body's -x and +y faces.  Seen
# from 40 mm aside, one height for all reads their parallax as ~2 mm of standoff.
_D = 0.006 * math.sqrt(2.0)     # block_chamfer: a 6 mm half-size square turned 45 deg
PART_OUTLINE = np.array([
    [-0.0275, -0.0165], [0.0275, -0.0165], [0.0275, 0.0155 - _D], [0.025 + _D, 0.013],
    [0.025, 0.013 + _D], [0.020566, 0.017051], [0.020244, 0.017933], [0.016318, 0.0165],
    [-0.0005, 0.0165], [-0.0275, 0.0165], [-0.0275, -0.0105]])
PART_OUTLINE_Z = 0.008
PART_OUTLINE_HEIGHTS = np.array([PART_OUTLINE_Z, PART_OUTLINE_Z, 0.0081, 0.0081, 0.0081, 0.010,
                                 0.010, PART_OUTLINE_Z, BLOCK_HEIGHT, BLOCK_HEIGHT,
                                 PART_OUTLINE_Z])
HIDDEN_Z = -1.0   # z of an object taken out of the scene (under the floor)
DISTRACTORS = tuple(f'distractor_{i}' for i in range(5))
# Platform materials drawn by randomize_scene: training and evaluation never share one.
_TRAIN_SURFACES = ('platform', 'platform_speckle', 'platform_checker', 'platform_gradient')
_WIDE_SURFACES = _TRAIN_SURFACES + ('platform_stripes', 'platform_blotches', 'platform_dark',
                                    'platform_bright')
PLATFORM_MATERIALS = {'train': _TRAIN_SURFACES, 'train_wide': _WIDE_SURFACES,
                      'train_hard': _WIDE_SURFACES, 'eval': ('platform_eval',)}
SCENE_VARIANTS = tuple(PLATFORM_MATERIALS)
# 'train_hard' draws train_wide's scenes, then each of the tails the loop's misses came from
# half the time (HARD_TRAITS; randomize_appearance), and its distractors beside the part.
HARD_VARIANT = 'train_hard'
HARD_TRAITS = ('key_light_above', 'dim', 'part_like_platform')
# place_distractors' reach (m from the part's centre per axis) by variant
DISTRACTOR_REACH = {v: 0.07 if v == HARD_VARIANT else 0.12 for v in SCENE_VARIANTS}


def part_relative_pose(camera_pose, part_xy_yaw, part_top_z):
    """Camera 4-DOF pose(s) (x, y, z, Rz in base_link) -> the pose in the part's frame.

    x, y: optical centre in the part frame (origin at its centre, x along its long side);
    z: height above the part's top face; Rz: heading relative to the part's x axis.
    """
    pose = np.asarray(camera_pose, dtype=float)
    px, py, yaw = (float(v) for v in part_xy_yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = pose[..., 0] - px, pose[..., 1] - py
    return np.stack([c * dx + s * dy, -s * dx + c * dy, pose[..., 2] - part_top_z,
                     wrap_angle(pose[..., 3] - yaw)], axis=-1)


def add_camera_noise(image, rng, std):
    """(H, W, 3) uint8 image plus Gaussian sensor noise of ``std`` grey levels (seeded by rng)."""
    import cv2
    noise = np.empty(image.shape, np.int16)
    cv2.setRNGSeed(int(rng.integers(2 ** 31)))
    cv2.randn(noise, (0.0,) * 3, (float(std),) * 3)   # a scalar std would fill channel 0 only
    return cv2.add(image, noise, dtype=cv2.CV_8U)


def pose_from_part_relative(relative_pose, part_xy_yaw, part_top_z):
    """Inverse of :func:`part_relative_pose`: a part-frame camera pose -> base_link."""
    rel = np.asarray(relative_pose, dtype=float)
    px, py, yaw = (float(v) for v in part_xy_yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    return np.stack([px + c * rel[..., 0] - s * rel[..., 1], py + s * rel[..., 0] + c * rel[..., 1],
                     rel[..., 2] + part_top_z, wrap_angle(rel[..., 3] + yaw)], axis=-1)


class MH5Sim:
    """The simulated MH5, its camera and the scene.  Deterministic for a given seed."""

    def __init__(self, config=None, render=True):
        self.config = config or SimConfig()
        c = self.config
        self.model = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
        self.model.vis.global_.offwidth = max(c.width, self.model.vis.global_.offwidth)
        self.model.vis.global_.offheight = max(c.height, self.model.vis.global_.offheight)
        self.model.cam(CAMERA_NAME).fovy[0] = c.fovy_deg
        self.model.vis.quality.offsamples = c.msaa_samples
        self.data = mujoco.MjData(self.model)
        self._part_mocap = int(self.model.body('block').mocapid[0])
        self._distractor_mocap = [int(self.model.body(n).mocapid[0]) for n in DISTRACTORS]
        self._distractor_geoms = [int(self.model.body(n).geomadr[0]) for n in DISTRACTORS]
        self._platform_geom = self.model.geom('platform').id
        self._part_xy_yaw = tuple(float(v) for v in c.block_xy_yaw)
        self._part_present = True
        self.kin = CameraKinematics(self.model)
        self.rng = np.random.default_rng(c.seed)
        self._site = self.model.site(CAMERA_SITE).id
        self._pos_act = np.array([self.model.actuator(f'{n}_pos').id for n in JOINT_NAMES])
        self._vel_act = np.array([self.model.actuator(f'{n}_vel').id for n in JOINT_NAMES])
        self._ws_min = np.array(c.workspace_min, dtype=float)
        self._ws_max = np.array(c.workspace_max, dtype=float)
        self._appearance = self._read_appearance()
        preload_before_gl()   # triton before the first GL context, or a later import crashes
        self._renderer = mujoco.Renderer(self.model, c.height, c.width) if render else None
        self.home_q = np.radians(c.home_joints_deg)
        self._command = np.zeros(4)
        self.reset()

    # -- state ---------------------------------------------------------------------------
    @property
    def timestep(self):
        """Physics step (s)."""
        return float(self.model.opt.timestep)

    @property
    def time(self):
        """Simulated time (s) since construction."""
        return float(self.data.time)

    @property
    def block_xy_yaw(self):
        """The part's nominal centre x, y (m) and yaw (rad): ``config.block_xy_yaw``."""
        return tuple(self.config.block_xy_yaw)

    def part_pose(self):
        """The part's current centre x, y (m) and yaw (rad) on the platform, base_link."""
        return self._part_xy_yaw

    @property
    def part_present(self):
        """False while the part is taken out of the scene (:meth:`remove_part`)."""
        return self._part_present

    def set_part_pose(self, x, y, yaw):
        """Move the part at once to centre (x, y) (m) and ``yaw`` (rad), resting on the platform.

        Raises ValueError for non-finite values or a centre off the platform's top.
        """
        values = np.array([x, y, yaw], dtype=float)
        if not np.all(np.isfinite(values)):
            raise ValueError(f'part pose must be finite, got {values.tolist()}')
        lo, hi = self.platform_bounds()
        if not (lo[0] <= values[0] <= hi[0] and lo[1] <= values[1] <= hi[1]):
            raise ValueError(f'part centre ({values[0]:.3f}, {values[1]:.3f}) is off the '
                             f'platform {lo.tolist()}..{hi.tolist()}')
        self._part_xy_yaw = (float(values[0]), float(values[1]), wrap_angle(values[2]))
        self._part_present = True
        self._apply_part()

    def remove_part(self):
        """Take the part out of the scene (it is parked under the floor)."""
        self._part_present = False
        self._apply_part()

    def _apply_part(self):
        x, y, yaw = self._part_xy_yaw
        z = PLATFORM_TOP_Z if self._part_present else HIDDEN_Z
        self.data.mocap_pos[self._part_mocap] = (x, y, z)
        self.data.mocap_quat[self._part_mocap] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        mujoco.mj_forward(self.model, self.data)

    def platform_bounds(self):
        """(min, max) x, y corners (m) of the platform's top face."""
        geom = self.model.geom('platform')
        centre = self.model.body('platform').pos[:2] + geom.pos[:2]
        half = geom.size[:2]
        return centre - half, centre + half

    def part_relative_camera_pose(self):
        """Ground-truth camera pose in the part's frame (see :func:`part_relative_pose`)."""
        return part_relative_pose(self.camera_pose(), self._part_xy_yaw, self.block_top_z)

    def ground_point(self, u, v):
        """(x, y) in base_link where pixel (u, v) of the camera meets the platform's top."""
        k = self.intrinsics()
        ray = self.data.site_xmat[self._site].reshape(3, 3) @ np.array(
            [(u - k['cx']) / k['fx'], (v - k['cy']) / k['fy'], 1.0])
        origin = self.data.site_xpos[self._site]
        t = (PLATFORM_TOP_Z - origin[2]) / ray[2]
        return (origin + t * ray)[:2]

    def part_visibility(self, margin_px=0.0):
        """Fraction (0..1) of the part's bounding-box corners inside the image (0 if removed)."""
        if not self._part_present:
            return 0.0
        x, y, yaw = self._part_xy_yaw
        c, s = math.cos(yaw), math.sin(yaw)
        corners = PART_CORNERS @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) \
            + np.array([x, y, PLATFORM_TOP_Z])
        rot = self.data.site_xmat[self._site].reshape(3, 3)
        local = (corners - self.data.site_xpos[self._site]) @ rot   # optical frame
        k = self.intrinsics()
        depth = local[:, 2]
        with np.errstate(divide='ignore', invalid='ignore'):
            u = k['fx'] * local[:, 0] / depth + k['cx']
            v = k['fy'] * local[:, 1] / depth + k['cy']
        inside = ((depth > 0) & (u >= margin_px) & (u <= k['width'] - 1 - margin_px)
                  & (v >= margin_px) & (v <= k['height'] - 1 - margin_px))
        return float(np.mean(inside))

    @property
    def block_top_z(self):
        """Height (m) of the block's highest face; standoff = camera z - block_top_z."""
        return PLATFORM_TOP_Z + BLOCK_HEIGHT

    @property
    def workspace(self):
        """(min, max) corners of the camera workspace box (m)."""
        return self._ws_min.copy(), self._ws_max.copy()

    def camera_pose(self):
        """Ground-truth 4-DOF camera pose (x, y, z, Rz) from the physics state."""
        return pose4_from_site(self.data.site_xpos[self._site], self.data.site_xmat[self._site])

    def camera_tilt(self):
        """Angle (rad) between the optical axis and straight down, from the physics state."""
        axis = self.data.site_xmat[self._site].reshape(3, 3)[:, 2]
        return float(np.arccos(np.clip(-axis[2], -1.0, 1.0)))

    def joint_positions(self):
        """Measured joint positions (rad), joint_1..joint_6."""
        return self.data.qpos[self.kin.qadr].copy()

    def joint_velocities(self):
        """Measured joint velocities (rad/s), joint_1..joint_6."""
        return self.data.qvel[self.kin.dadr].copy()

    joint_names = JOINT_NAMES

    def intrinsics(self):
        """Pinhole intrinsics of the rendered image (pixels), consistent with ``render()``."""
        c = self.config
        fy = 0.5 * c.height / math.tan(math.radians(c.fovy_deg) / 2.0)
        return {'fx': fy, 'fy': fy, 'cx': (c.width - 1) / 2.0, 'cy': (c.height - 1) / 2.0,
                'width': c.width, 'height': c.height}

    # -- motion --------------------------------------------------------------------------
    def _hold(self, q):
        self.data.qpos[self.kin.qadr] = q
        self.data.qvel[:] = 0.0
        self.data.ctrl[self._pos_act] = q
        self.data.ctrl[self._vel_act] = 0.0
        self._q_ref = np.array(q, dtype=float)
        self._command = np.zeros(4)
        self._expires_at = None
        mujoco.mj_forward(self.model, self.data)

    def reset(self):
        """Put the arm at the home pose, at rest, with a zero command."""
        self._apply_part()
        self._hold(self.home_q)

    def in_workspace(self, pose, tol=1e-9):
        """Whether the position of ``pose`` lies inside the workspace box."""
        p = np.asarray(pose[:3], dtype=float)
        return bool(np.all(p >= self._ws_min - tol) and np.all(p <= self._ws_max + tol))

    def place(self, pose):
        """Jump the camera to 4-DOF ``pose`` (straight down), at rest.

        Raises ValueError when the pose is outside the workspace box or not reachable.
        """
        pose = np.asarray(pose, dtype=float)
        if pose.shape != (4,) or not np.all(np.isfinite(pose)):
            raise ValueError(f'a pose is 4 finite numbers (x, y, z, rz), got {pose.tolist()}')
        if not self.in_workspace(pose):
            raise ValueError(f'pose {np.round(pose, 4).tolist()} is outside the workspace box '
                             f'{self._ws_min.tolist()}..{self._ws_max.tolist()}')
        self._hold(self.kin.solve_ik(pose, self.home_q))

    def random_pose(self, rz_range=math.radians(30.0)):
        """A uniformly random pose in the workspace box with |Rz| <= rz_range (seeded)."""
        xyz = self.rng.uniform(self._ws_min, self._ws_max)
        return np.append(xyz, self.rng.uniform(-rz_range, rz_range))

    def set_command(self, twist, frame=BASE_FRAME, expires_at=None):
        """Set the Cartesian command (vx, vy, vz, wz) in ``frame``; clamped to the speed limits.

        ``frame`` is ``base_link`` or ``camera_optical_frame``; an optical-frame command is turned
        into base_link with the camera's current rotation (linear velocity R v, yaw rate the
        base-z part of the turn about optical z).  From sim time ``expires_at`` on (checked every
        physics step) the command is zero: a command that is not renewed halts the arm.
        """
        twist = np.asarray(twist, dtype=float)
        if twist.shape != (4,) or not np.all(np.isfinite(twist)):
            raise ValueError(f'a command is 4 finite numbers (vx, vy, vz, wz), got {twist.tolist()}')
        if frame == CAMERA_SITE:
            rot = self.data.site_xmat[self._site].reshape(3, 3)
            twist = np.append(rot @ twist[:3], rot[2, 2] * twist[3])
        elif frame != BASE_FRAME:
            raise ValueError(f"a command frame is '{BASE_FRAME}' or '{CAMERA_SITE}', got {frame!r}")
        lin = self.config.max_linear_speed
        ang = self.config.max_angular_speed
        self._command = np.clip(twist, [-lin, -lin, -lin, -ang], [lin, lin, lin, ang])
        self._expires_at = None if expires_at is None else float(expires_at)

    @property
    def command(self):
        """The command in force (base_link, after clamping; zero once expired)."""
        return self._command.copy()

    def _limit_to_workspace(self, pos, linear):
        """Brake the linear velocity towards a wall: at most distance / WALL_BRAKE_TIME.

        The camera approaches each wall exponentially, so the arm (which lags its reference by
        a fraction of a millimetre at speed) never overshoots it.
        """
        upper = (self._ws_max - pos) / WALL_BRAKE_TIME
        lower = (self._ws_min - pos) / WALL_BRAKE_TIME
        return np.minimum(np.maximum(linear, np.minimum(lower, 0.0)), np.maximum(upper, 0.0))

    def _workspace_fraction(self, pos, nxt):
        """Largest fraction of the step pos -> nxt that stays inside the box (1 if it does).

        Catches what the velocity cut cannot: motion the DLS solve adds when joints sit at
        their limits or the commanded twist is not fully realisable.
        """
        move = nxt - pos
        with np.errstate(divide='ignore', invalid='ignore'):
            room = np.where(move > 0, (self._ws_max - pos) / move,
                            np.where(move < 0, (self._ws_min - pos) / move, np.inf))
        return float(np.clip(np.min(room), 0.0, 1.0))

    def step(self, n=1):
        """Advance the physics ``n`` steps, tracking the current command."""
        dt = self.timestep
        for _ in range(n):
            if self._expires_at is not None and self.data.time >= self._expires_at - 1e-9:
                self._command = np.zeros(4)
                self._expires_at = None
            q = self._q_ref
            frame = self.kin.site_frame(q)
            pos = frame[0]
            linear = self._limit_to_workspace(pos, self._command[:3])
            qdot = self.kin.joint_velocity(q, linear, self._command[3], dt, frame=frame)
            qdot *= self._workspace_fraction(pos, self.kin.site_frame(q + qdot * dt)[0])
            self._q_ref = np.clip(q + qdot * dt, self.kin.limits.lower, self.kin.limits.upper)
            self.data.ctrl[self._pos_act] = self._q_ref
            self.data.ctrl[self._vel_act] = qdot
            mujoco.mj_step(self.model, self.data)

    def advance(self, duration):
        """Advance the physics by ``duration`` seconds (rounded to whole steps)."""
        self.step(max(1, int(round(duration / self.timestep))))

    # -- rendering -----------------------------------------------------------------------
    def render(self, out=None):
        """Render the eye-in-hand camera: (height, width, 3) uint8 RGB."""
        if self._renderer is None:
            raise RuntimeError('this MH5Sim was created with render=False')
        self._renderer.update_scene(self.data, camera=CAMERA_NAME)
        return self._renderer.render(out=out)

    def _read_appearance(self):
        m = self.model
        return _Appearance(m.light_pos.copy(), m.light_dir.copy(), m.light_diffuse.copy(),
                           m.mat_rgba.copy(), m.mat_texrepeat.copy(), m.geom_matid.copy(),
                           m.geom_rgba.copy(), m.vis.headlight.ambient.copy())

    @functools.cached_property
    def _surface_grey(self):
        """{material id: mean grey (0..1) of its RGB texture} for the platform surfaces (read
        once, at the first train_hard draw that needs it)."""
        m, greys = self.model, {}
        for name in set(_WIDE_SURFACES) | set(PLATFORM_MATERIALS['eval']):
            mat = m.material(name).id
            tex = int(m.mat_texid[mat, mujoco.mjtTextureRole.mjTEXROLE_RGB])
            size = int(m.tex_width[tex] * m.tex_height[tex] * m.tex_nchannel[tex])
            texels = m.tex_data[m.tex_adr[tex]:m.tex_adr[tex] + size]
            greys[mat] = float(texels.reshape(-1, m.tex_nchannel[tex])[:, :3].mean()) / 255.0
        return greys

    def reset_appearance(self):
        """Undo :meth:`randomize_appearance`: the nominal lights, colours and surfaces."""
        self._restore_appearance()
        mujoco.mj_forward(self.model, self.data)    # (the lights' world poses: the next frame's)

    def _restore_appearance(self):
        """The nominal appearance in the model, the data not updated (the caller's forward)."""
        m, a = self.model, self._appearance
        m.light_pos[:] = a.light_pos
        m.light_dir[:] = a.light_dir
        m.light_diffuse[:] = a.light_diffuse
        m.mat_rgba[:] = a.mat_rgba
        m.mat_texrepeat[:] = a.mat_texrepeat
        m.geom_matid[:] = a.geom_matid
        m.geom_rgba[:] = a.geom_rgba
        m.vis.headlight.ambient[:] = a.headlight_ambient

    def reset_scene(self):
        """The nominal scene: appearance, no distractors, the part back at ``block_xy_yaw``."""
        self._restore_appearance()
        self._part_xy_yaw = tuple(float(v) for v in self.config.block_xy_yaw)
        self._part_present = True
        for mocap in self._distractor_mocap:
            self.data.mocap_pos[mocap] = (0.0, 0.0, HIDDEN_Z)
        self._apply_part()

    def randomize_appearance(self, rng, variant='train'):
        """Domain randomisation of lights, ambient, part and platform colours and surface.

        ``variant`` 'train' or 'eval' picks disjoint platform surfaces (PLATFORM_MATERIALS);
        'train_hard' then draws each of HARD_TRAITS half the time (see :meth:`_harden`).
        Returns a plain dict of what was drawn.
        """
        if variant not in PLATFORM_MATERIALS:
            raise ValueError(f'unknown scene variant {variant!r}; one of {SCENE_VARIANTS}')
        self._restore_appearance()
        m, a = self.model, self._appearance
        key, fill = m.light('key').id, m.light('fill').id
        m.light_pos[key] = a.light_pos[key] + rng.uniform([-0.3, -0.5, -0.3], [0.3, 0.5, 0.4])
        direction = np.append(rng.uniform(-0.6, 0.6, 2), -1.0)
        m.light_dir[key] = direction / np.linalg.norm(direction)
        tint = rng.uniform(0.94, 1.06, 3)
        m.light_diffuse[key] = a.light_diffuse[key] * rng.uniform(0.4, 1.5) * tint
        m.light_diffuse[fill] = a.light_diffuse[fill] * rng.uniform(0.3, 2.0) * tint
        m.vis.headlight.ambient[:] = a.headlight_ambient * rng.uniform(0.4, 1.8) * tint
        surface = str(rng.choice(PLATFORM_MATERIALS[variant]))
        surface_id = m.material(surface).id
        m.geom_matid[self._platform_geom] = surface_id
        m.mat_texrepeat[surface_id] = a.mat_texrepeat[surface_id] * rng.uniform(0.7, 1.4, 2)
        m.mat_rgba[surface_id, :3] = np.clip(rng.uniform(0.6, 1.3) * rng.uniform(0.95, 1.05, 3), 0, 1)
        metal = m.material('metal').id
        grey = rng.uniform(0.35, 0.85)
        m.mat_rgba[metal, :3] = np.clip(grey * rng.uniform(0.95, 1.05, 3), 0, 1)
        traits = self._harden(rng, surface_id) if variant == HARD_VARIANT else None
        drawn = {'variant': variant, 'platform_surface': surface,
                 'key_light_pos': m.light_pos[key].round(3).tolist(),
                 'key_light_dir': m.light_dir[key].round(3).tolist(),
                 'key_light_diffuse': m.light_diffuse[key].round(3).tolist(),
                 'ambient': m.vis.headlight.ambient.round(3).tolist(),
                 'part_rgb': m.mat_rgba[metal, :3].round(3).tolist(),
                 'platform_rgb': m.mat_rgba[surface_id, :3].round(3).tolist()}
        if traits is not None:
            drawn['hard_traits'] = traits
        mujoco.mj_forward(m, self.data)
        return drawn

    def _harden(self, rng, surface_id):
        """The tails of the light and colour draws, each with probability 0.5: the key light
        above the part (the camera's and arm's shadow falls on it), the low end of every
        intensity, the part's grey within 15 % of the platform's.  Returns the traits drawn."""
        m, a = self.model, self._appearance
        key, fill, metal = m.light('key').id, m.light('fill').id, m.material('metal').id
        chosen = [t for t, on in zip(HARD_TRAITS, rng.uniform(size=len(HARD_TRAITS)) < 0.5) if on]
        if 'key_light_above' in chosen:
            px, py, _ = self._part_xy_yaw
            m.light_pos[key] = (px + rng.uniform(-0.15, 0.15), py + rng.uniform(-0.15, 0.15),
                                rng.uniform(0.8, 1.3))
            direction = np.append(rng.uniform(-0.15, 0.15, 2), -1.0)
            m.light_dir[key] = direction / np.linalg.norm(direction)
        if 'dim' in chosen:
            # the colour cast already drawn, as it was when data/hard10k was rendered
            tint = m.light_diffuse[key] / np.maximum(a.light_diffuse[key], 1e-9)
            tint /= tint.mean()
            m.light_diffuse[key] = a.light_diffuse[key] * rng.uniform(0.4, 0.7) * tint
            m.light_diffuse[fill] = a.light_diffuse[fill] * rng.uniform(0.3, 0.8) * tint
            m.vis.headlight.ambient[:] = a.headlight_ambient * rng.uniform(0.4, 0.8) * tint
        if 'part_like_platform' in chosen:
            platform = self._surface_grey[surface_id] * float(m.mat_rgba[surface_id, :3].mean())
            m.mat_rgba[metal, :3] = np.clip(platform * rng.uniform(0.85, 1.15)
                                            * rng.uniform(0.97, 1.03, 3), 0, 1)
        return chosen

    def place_distractors(self, rng, count, keep_out=0.045, reach=DISTRACTOR_REACH['train']):
        """Put ``count`` distractor objects at random on the platform, >= ``keep_out`` m from
        the part's centre and <= ``reach`` m from it per axis, random yaw and grey-brown colour;
        the others are parked.

        Returns [(name, x, y, yaw)] of those placed.
        """
        count = int(np.clip(count, 0, len(DISTRACTORS)))
        lo, hi = self.platform_bounds()
        part = np.array(self._part_xy_yaw[:2])
        chosen = set(rng.choice(len(DISTRACTORS), count, replace=False).tolist())
        placed = []
        for i, (mocap, geom) in enumerate(zip(self._distractor_mocap, self._distractor_geoms)):
            if i not in chosen:
                self.data.mocap_pos[mocap] = (0.0, 0.0, HIDDEN_Z)
                continue
            centre = part + rng.uniform(-reach, reach, 2)
            for _ in range(20):
                if np.linalg.norm(centre - part) >= keep_out:
                    break
                centre = part + rng.uniform(-reach, reach, 2)
            centre = np.clip(centre, lo + 0.01, hi - 0.01)
            yaw = rng.uniform(-math.pi, math.pi)
            self.data.mocap_pos[mocap] = (centre[0], centre[1], PLATFORM_TOP_Z)
            self.data.mocap_quat[mocap] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
            self.model.geom_rgba[geom, :3] = rng.uniform(0.2, 0.8) * rng.uniform(0.9, 1.1, 3)
            placed.append((DISTRACTORS[i], round(float(centre[0]), 4),
                           round(float(centre[1]), 4), round(float(yaw), 3)))
        mujoco.mj_forward(self.model, self.data)
        return placed

    def change_scene(self, rng, randomize_lights, distractors, variant='eval'):
        """The change of a scenario trial (the simulator node's ``~/randomize_scene``): from
        ``rng``, the number of distractors in ``distractors`` (low, high), then a new
        appearance (``randomize_lights``; else the nominal one), then the distractors; a dict
        of the draw."""
        count = int(rng.integers(distractors[0], distractors[1] + 1))
        if randomize_lights:
            drawn = self.randomize_appearance(rng, variant)
        else:
            self.reset_appearance()
            drawn = {}
        drawn['distractors'] = self.place_distractors(rng, count, reach=DISTRACTOR_REACH[variant])
        return drawn

    def randomize_scene(self, rng, variant='train', max_distractors=len(DISTRACTORS)):
        """:meth:`randomize_appearance` plus 0..``max_distractors`` distractors; a dict of the draw."""
        drawn = self.randomize_appearance(rng, variant)
        drawn['distractors'] = self.place_distractors(
            rng, int(rng.integers(0, max_distractors + 1)), reach=DISTRACTOR_REACH[variant])
        return drawn

    def close(self):
        """Release the renderer (and its GL context)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

"""Simulator core: kinematics against the facts file, Cartesian control, limits, rendering."""
import math

import cv2
import mujoco
import numpy as np
import pytest

from cnn_ibvs_ros.simulation.kinematics import CameraKinematics, tilt_of
from cnn_ibvs_ros.simulation.sim import MH5Sim, SimConfig


@pytest.fixture(scope='module')
def sim():
    s = MH5Sim(SimConfig(width=160, height=120))
    yield s
    s.close()


@pytest.fixture(autouse=True)
def _home(sim):
    sim.reset()


def _flange(sim, q):
    kin = sim.kin
    kin.site_frame(q)
    return kin.data.site('flange').xpos.copy(), kin.data.site('flange').xmat.reshape(3, 3).copy()


def test_forward_kinematics_matches_the_facts_file(sim):
    pos, rot = _flange(sim, np.zeros(6))
    np.testing.assert_allclose(pos, [0.473, 0.0, 0.680], atol=1e-9)
    np.testing.assert_allclose(rot[:, 0], [1, 0, 0], atol=1e-9)        # facing +x
    pos, rot = _flange(sim, np.radians([0, 5, -24, 0, -61, 0]))
    np.testing.assert_allclose(pos, [0.401, 0.0, 0.446], atol=1e-3)
    np.testing.assert_allclose(rot[:, 0], [0, 0, -1], atol=1e-9)       # facing down


def test_home_pose_looks_down_at_the_block_from_about_0_3_m(sim):
    pose = sim.camera_pose()
    assert sim.camera_tilt() < 1e-6
    assert 0.30 < pose[2] - sim.block_top_z < 0.35
    np.testing.assert_allclose(pose[[0, 1, 3]], [0.401, 0.0, 0.0], atol=2e-3)


def test_joint_limits_and_speeds_are_those_of_the_mh5(sim):
    m = sim.model
    ranges = np.degrees([m.joint(f'joint_{i}').range for i in range(1, 7)])
    np.testing.assert_allclose(ranges, [[-170, 170], [-65, 150], [-70, 190], [-190, 190],
                                        [-135, 135], [-360, 360]], atol=0.01)
    np.testing.assert_allclose(np.degrees(sim.kin.limits.velocity), [376, 350, 400, 450, 450, 720], atol=0.1)


def test_pure_vx_moves_along_x_without_drift_or_tilt(sim):
    start = sim.camera_pose()
    sim.set_command([0.05, 0.0, 0.0, 0.0])
    sim.advance(0.4)
    sim.set_command(np.zeros(4))
    sim.advance(0.2)
    moved = sim.camera_pose() - start
    assert moved[0] == pytest.approx(0.02, rel=0.03)
    assert np.abs(moved[1:3]).max() < 2e-4
    assert abs(moved[3]) < 1e-3
    assert sim.camera_tilt() < math.radians(0.05)


def test_yaw_command_turns_about_base_z_only(sim):
    start = sim.camera_pose()
    sim.set_command([0.0, 0.0, 0.0, 0.5])
    sim.advance(0.4)
    sim.set_command(np.zeros(4))
    sim.advance(0.2)
    moved = sim.camera_pose() - start
    assert moved[3] == pytest.approx(0.2, rel=0.03)
    assert np.abs(moved[:3]).max() < 5e-4


def test_arm_holds_still_under_gravity(sim):
    start = sim.camera_pose()
    sim.advance(1.0)
    np.testing.assert_allclose(sim.camera_pose(), start, atol=1e-5)


@pytest.mark.parametrize('command', [
    [0.25, 0.25, 0.25, 1.5], [-0.25, -0.25, -0.25, -1.5], [0.25, -0.25, -0.25, 1.5],
    [1e3, -1e3, 1e3, -1e3]])
def test_workspace_box_and_joint_limits_hold_under_adversarial_commands(sim, command):
    lo, hi = sim.workspace
    kin = sim.kin
    sim.set_command(command)
    for _ in range(150):          # 3 s at full speed: every wall is hit
        sim.step(10)
        pose = sim.camera_pose()
        assert np.all(pose[:3] >= lo - 2e-4) and np.all(pose[:3] <= hi + 2e-4), pose
        q, qd = sim.joint_positions(), sim.joint_velocities()
        assert np.all(q >= kin.limits.lower - 1e-3) and np.all(q <= kin.limits.upper + 1e-3)
        assert np.all(np.abs(qd) <= kin.limits.velocity * 1.05)
        assert sim.camera_tilt() < math.radians(0.5)


def test_commands_are_clamped_and_bad_ones_refused(sim):
    sim.set_command([9.0, -9.0, 0.0, 99.0])
    np.testing.assert_allclose(sim.command, [0.25, -0.25, 0.0, 1.5])
    for bad in ([np.nan, 0, 0, 0], [0, np.inf, 0, 0], [0, 0, 0]):
        with pytest.raises(ValueError):
            sim.set_command(bad)
    np.testing.assert_allclose(sim.command, [0.25, -0.25, 0.0, 1.5])


def test_place_reaches_poses_across_the_workspace(sim):
    for _ in range(10):
        pose = sim.random_pose(math.radians(35))
        sim.place(pose)
        np.testing.assert_allclose(sim.camera_pose(), pose, atol=1e-4)
        assert sim.camera_tilt() < 1e-4
    with pytest.raises(ValueError, match='outside the workspace'):
        sim.place([0.40, 0.0, 0.90, 0.0])
    with pytest.raises(ValueError):
        sim.place([0.40, 0.0, np.nan, 0.0])


def test_render_and_determinism():
    images = []
    for _ in range(2):
        s = MH5Sim(SimConfig(width=160, height=120, seed=5))
        s.place(s.random_pose())
        s.set_command([0.02, -0.01, 0.01, 0.1])
        s.advance(0.2)
        images.append((s.render().copy(), s.camera_pose()))
        s.close()
    (a, pa), (b, pb) = images
    assert a.shape == (120, 160, 3) and a.dtype == np.uint8
    assert a.std() > 2.0                       # the block and its shading are visible
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(pa, pb)


def test_intrinsics_match_the_field_of_view(sim):
    k = sim.intrinsics()
    assert k['fy'] == pytest.approx(60.0 / math.tan(math.radians(22.5)))
    assert (k['width'], k['height']) == (160, 120)


def test_appearance_randomisation_changes_the_image_and_resets(sim):
    plain = sim.render().copy()
    sim.randomize_appearance(np.random.default_rng(1))
    assert np.abs(sim.render().astype(int) - plain).mean() > 0.5
    sim.reset_appearance()
    np.testing.assert_array_equal(sim.render(), plain)


def _fine_detail(image):
    """Mean |grey - its Gaussian blur (sigma 2 px)|: texture, edges and stripes, grey levels."""
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    return float(np.abs(grey - cv2.GaussianBlur(grey, (0, 0), 2.0)).mean())


def test_the_key_lights_shadow_has_no_acne(sim):
    # An eval light draw (the light_changed suite's, seed 30) that striped the platform and
    # the part with shadow acne while the near plane (which MuJoCo's shadow frustum shares)
    # was 0.005 x extent: the shadow then added 4.7 grey levels of fine detail; now < 1.
    key = sim.model.light('key').id
    sim.randomize_appearance(np.random.default_rng([1288817353, 1]), 'eval')
    try:
        shadowed = _fine_detail(sim.render())
        sim.model.light_castshadow[key] = 0
        unshadowed = _fine_detail(sim.render())
    finally:
        sim.model.light_castshadow[key] = 1
        sim.reset_appearance()
    assert shadowed - unshadowed < 2.0


def test_ik_refuses_unreachable_poses(sim):
    kin = CameraKinematics(sim.model)
    with pytest.raises(ValueError, match='not reachable'):
        kin.solve_ik([1.5, 0.0, 0.3, 0.0], sim.home_q)
    q = kin.solve_ik([0.42, 0.03, 0.33, 0.4], sim.home_q)
    assert tilt_of(kin.site_frame(q)[1]) < 1e-6


def test_config_rejects_unknown_keys():
    with pytest.raises(ValueError, match='unknown simulator setting'):
        SimConfig.from_dict({'widht': 3})


def test_the_camera_is_anti_aliased_as_configured():
    with pytest.raises(ValueError, match='msaa_samples must be one of'):
        SimConfig(msaa_samples=3)
    sim = MH5Sim(SimConfig(width=160, height=120, msaa_samples=0))
    try:
        assert sim.model.vis.quality.offsamples == 0
        aliased = sim.render().copy()
    finally:
        sim.close()
    sim = MH5Sim(SimConfig(width=160, height=120))
    try:
        assert sim.model.vis.quality.offsamples == SimConfig().msaa_samples == 4
        smooth = sim.render().copy()
    finally:
        sim.close()
    # the same scene; only the edges' pixels differ (their shades between the two sides)
    changed = np.any(aliased != smooth, axis=2)
    assert 0 < changed.mean() < 0.2


def test_the_part_moves_at_run_time_and_poses_are_measured_relative_to_it(sim):
    from cnn_ibvs_ros.simulation.sim import part_relative_pose, pose_from_part_relative
    sim.reset_scene()
    plain = sim.render().copy()
    assert sim.part_pose() == sim.block_xy_yaw and sim.part_visibility() == 1.0
    sim.set_part_pose(0.41, 0.015, 2.5)
    assert sim.part_pose() == pytest.approx((0.41, 0.015, 2.5))
    assert np.abs(sim.render().astype(int) - plain).mean() > 0.5   # the image shows it
    rel = sim.part_relative_camera_pose()
    np.testing.assert_allclose(pose_from_part_relative(rel, sim.part_pose(), sim.block_top_z),
                               sim.camera_pose(), atol=1e-12)
    # camera straight above the part's centre: x = y = 0, z = standoff, heading relative to it
    sim.place([0.41, 0.015, 0.38, 2.0])
    np.testing.assert_allclose(sim.part_relative_camera_pose(),
                               [0, 0, 0.38 - sim.block_top_z, -0.5], atol=1e-6)
    np.testing.assert_allclose(part_relative_pose([0.41, 0.025, 0.3, 2.5], (0.41, 0.015, 2.5),
                                                  0.0), [0.01 * math.sin(2.5), 0.01 * math.cos(2.5), 0.3, 0], atol=1e-12)
    with pytest.raises(ValueError, match='off the platform'):
        sim.set_part_pose(1.5, 0.0, 0.0)
    sim.reset_scene()
    sim.reset()
    np.testing.assert_array_equal(sim.render(), plain)


def test_part_visibility_and_removal(sim):
    sim.reset_scene()
    assert sim.part_visibility() == 1.0
    x, y = sim.ground_point(0.0, 60.0)                 # on the left image border
    sim.set_part_pose(x, y, 0.3)
    assert 0.0 < sim.part_visibility() < 1.0           # partly out of view
    sim.set_part_pose(0.65, 0.2, 0.0)
    assert sim.part_visibility() == 0.0
    sim.remove_part()
    assert not sim.part_present and sim.part_visibility() == 0.0
    sim.reset_scene()
    assert sim.part_present and sim.part_pose() == sim.block_xy_yaw


def test_scene_randomisation_is_seeded_and_reports_what_it_drew(sim):
    sim.reset_scene()
    first = sim.randomize_scene(np.random.default_rng(4), 'eval')
    image = sim.render().copy()
    again = sim.randomize_scene(np.random.default_rng(4), 'eval')
    assert first == again and first['platform_surface'] == 'platform_eval'
    np.testing.assert_array_equal(sim.render(), image)
    assert sim.randomize_appearance(np.random.default_rng(5))['platform_surface'] != 'platform_eval'
    with pytest.raises(ValueError, match='variant'):
        sim.randomize_scene(np.random.default_rng(4), 'test')
    sim.reset_scene()


def test_a_trials_scene_change_is_seeded_and_keeps_the_light_where_asked(sim):
    """change_scene (the sim node's ~/randomize_scene, the demo's trials): the distractor
    count from (low, high), a new light only with randomize_lights, the same for the same seed."""
    sim.reset_scene()
    nominal = sim.render().copy()
    first = sim.change_scene(np.random.default_rng(7), True, (3, 5))
    image = sim.render().copy()
    assert first == sim.change_scene(np.random.default_rng(7), True, (3, 5))
    np.testing.assert_array_equal(sim.render(), image)
    assert 3 <= len(first['distractors']) <= 5 and first['platform_surface'] == 'platform_eval'
    sim.reset_scene()
    drawn = sim.change_scene(np.random.default_rng(7), False, (0, 0))
    assert drawn == {'distractors': []}
    np.testing.assert_array_equal(sim.render(), nominal)     # the nominal scene, untouched


def test_a_light_draw_is_in_the_very_next_frame(sim):
    # The lights' world poses follow the draw at once, not only after the next physics step.
    sim.reset_scene()
    sim.randomize_appearance(np.random.default_rng(4), 'eval')
    drawn = sim.render().copy()
    mujoco.mj_forward(sim.model, sim.data)
    np.testing.assert_array_equal(sim.render(), drawn)
    sim.reset_appearance()
    plain = sim.render().copy()
    mujoco.mj_forward(sim.model, sim.data)
    np.testing.assert_array_equal(sim.render(), plain)


def test_the_training_variants_never_draw_the_evaluation_surface(sim):
    """``train_wide`` is ``train`` and four more surfaces; neither shares one with ``eval``, and
    every surface exists in the scene and is drawn."""
    from cnn_ibvs_ros.simulation.sim import PLATFORM_MATERIALS
    train, wide, held_out = (set(PLATFORM_MATERIALS[v]) for v in ('train', 'train_wide', 'eval'))
    assert train < wide and len(wide - train) == 4 and not (wide & held_out)
    assert set(PLATFORM_MATERIALS['train_hard']) == wide
    rng = np.random.default_rng(6)
    drawn = {sim.randomize_appearance(rng, 'train_wide')['platform_surface'] for _ in range(60)}
    assert drawn == wide
    sim.reset_scene()


def test_the_hard_variant_draws_the_tails_the_misses_came_from(sim):
    """``train_hard`` is ``train_wide``'s draw, then each trait half the time: the key light
    above the part, every intensity at the low end, the part's grey within 15 % of the
    platform's; its distractors lie within 0.07 m of the part."""
    from cnn_ibvs_ros.simulation.sim import DISTRACTOR_REACH, HARD_TRAITS
    seen = {t: 0 for t in HARD_TRAITS}
    px, py, _ = sim.part_pose()
    for seed in range(40):
        wide = sim.randomize_appearance(np.random.default_rng(seed), 'train_wide')
        hard = sim.randomize_appearance(np.random.default_rng(seed), 'train_hard')
        assert 'hard_traits' not in wide and wide['platform_surface'] == hard['platform_surface']
        for trait in hard['hard_traits']:
            seen[trait] += 1
        lx, ly, lz = hard['key_light_pos']
        above = abs(lx - px) <= 0.15 and abs(ly - py) <= 0.15 and hard['key_light_dir'][2] < -0.97
        assert above or 'key_light_above' not in hard['hard_traits']
        dimmer = np.mean(hard['ambient']) < 0.8 * 0.22 * 1.06 + 1e-6
        assert dimmer or 'dim' not in hard['hard_traits']
        if 'part_like_platform' in hard['hard_traits']:
            platform = sim._surface_grey[sim.model.material(hard['platform_surface']).id]
            ratio = np.mean(hard['part_rgb']) / (platform * np.mean(hard['platform_rgb']))
            assert 0.8 < ratio < 1.2
    assert all(10 <= n <= 30 for n in seen.values()), seen
    assert sim.randomize_appearance(np.random.default_rng(3), 'train_hard') == \
        sim.randomize_appearance(np.random.default_rng(3), 'train_hard')
    placed = sim.place_distractors(np.random.default_rng(1), 5, reach=DISTRACTOR_REACH['train_hard'])
    offsets = np.array([(x - px, y - py) for _, x, y, _ in placed])
    assert len(placed) == 5 and np.all(np.abs(offsets) <= 0.07 + 1e-9)
    assert np.all(np.hypot(*offsets.T) >= 0.045 - 1e-9)
    sim.reset_scene()


def test_camera_noise_reaches_every_channel():
    from cnn_ibvs_ros.simulation.sim import add_camera_noise
    image = np.full((60, 80, 3), 128, np.uint8)
    noisy = add_camera_noise(image, np.random.default_rng(0), 8.0).astype(float)
    assert noisy.reshape(-1, 3).std(axis=0) == pytest.approx([8.0] * 3, rel=0.1)


def _block_top(sim, xy):
    """Height above the platform (m) of the block's highest geom over each point ``xy``
    (P, 2, the block's frame), from the MJCF's boxes and cylinders; -inf off the block."""
    import mujoco
    m, body = sim.model, sim.model.body('block').id
    base = m.geom('block_body')
    body_z = base.pos[2] - base.size[2]          # block_body stands on the platform
    top = np.full(len(xy), -np.inf)
    for g in (g for g in range(m.ngeom) if m.geom_bodyid[g] == body):
        w, _, _, z = m.geom_quat[g]
        yaw = 2.0 * math.atan2(z, w)                    # the block's geoms turn about z only
        c, s = math.cos(yaw), math.sin(yaw)
        d = xy - m.geom_pos[g][:2]
        local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
        size = m.geom_size[g]
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            inside, half_z = np.all(np.abs(local) <= size[:2], axis=1), size[2]
        else:
            inside, half_z = np.hypot(*local.T) <= size[0], size[1]
        top = np.where(inside, np.maximum(top, m.geom_pos[g][2] + half_z - body_z), top)
    return top


def test_the_part_outline_is_the_block_top_edge_at_its_true_heights(sim):
    """Just inside PART_OUTLINE lies the block; just outside, nothing of it; and
    PART_OUTLINE_HEIGHTS is the height of the block there (4 mm more where block_step is
    flush with the body's sides: an outline at one height reads that parallax as scale)."""
    from cnn_ibvs_ros.simulation.sim import BLOCK_HEIGHT, PART_OUTLINE, PART_OUTLINE_HEIGHTS
    corners = PART_OUTLINE
    edges = np.roll(corners, -1, axis=0) - corners
    t = np.linspace(0.1, 0.9, 17)
    points = (corners[:, None] + t[None, :, None] * edges[:, None]).reshape(-1, 2)
    normals = np.repeat(np.stack([edges[:, 1], -edges[:, 0]], 1)
                        / np.linalg.norm(edges, axis=1)[:, None], len(t), axis=0)
    assert np.all(np.isinf(_block_top(sim, points + 5e-5 * normals)))     # outside: no block
    top = _block_top(sim, points - 5e-5 * normals)
    np.testing.assert_allclose(np.repeat(PART_OUTLINE_HEIGHTS, len(t)), top, atol=2e-5)
    assert top.max() == pytest.approx(BLOCK_HEIGHT)

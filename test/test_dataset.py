"""Dataset format (write / read), determinism, the .partial directory and the config file."""
import json
import math

import numpy as np
import pytest

from cnn_ibvs_ros.learning import dataset as ds
from cnn_ibvs_ros.learning import dataset_collect
from cnn_ibvs_ros.learning.dataset_collect import CollectSpec, collect, load_spec
from cnn_ibvs_ros.learning.network import resize_images

SMALL_SIM = {'width': 64, 'height': 48}


def spec(**changes):
    """A small base-frame (the paper's labels) spec."""
    return CollectSpec(samples=6, seed=3, sim=SMALL_SIM, frame='base',
                       rz_deg=35.0).replace(**changes)


@pytest.fixture(scope='module')
def small(tmp_path_factory):
    """A finished 6-image dataset rendered by one worker."""
    return collect(tmp_path_factory.mktemp('ds') / 'one', spec(), workers=1, progress=False)


def files_of(directory):
    return {p.relative_to(directory).as_posix(): p.read_bytes()
            for p in sorted(directory.rglob('*')) if p.is_file() and p.name != ds.METADATA_FILE}


def test_written_dataset_reads_back_with_documented_layout(small):
    data = ds.Dataset(small)
    assert len(data) == 6 and data.poses.shape == (6, 4)
    assert data.files == [f'images/{i:06d}.png' for i in range(6)]
    assert data.image(0).shape == (48, 64, 3) and data.image(0).dtype == np.uint8
    text = (small / 'labels.csv').read_text().splitlines()
    comments = [line for line in text if line.startswith('#')]
    assert text[0] == comments[0] and any('metres' in line for line in comments)
    assert 'index,file,x,y,z,rz,valid' in text and data.valid.all()
    meta = json.loads((small / 'metadata.json').read_text())
    assert meta['spec']['seed'] == 3 and meta['spec']['randomize'] is False
    assert meta['intrinsics']['width'] == 64 and meta['intrinsics']['fx'] > 0
    assert set(meta['versions']) >= {'mujoco', 'numpy', 'python', 'opencv', 'cnn_ibvs_ros'}
    assert meta['scene']['sim_config']['width'] == 64 and 'created' in meta
    ranges = meta['pose_ranges']
    top = meta['scene']['block_top_z']
    assert ranges['z'] == pytest.approx([top + 0.23, top + 0.42])
    assert ranges['rz'] == pytest.approx([-math.radians(35), math.radians(35)])
    lows = np.array([ranges[n][0] for n in ('x', 'y', 'z', 'rz')])
    highs = np.array([ranges[n][1] for n in ('x', 'y', 'z', 'rz')])
    assert np.all(data.poses >= lows - 1e-6) and np.all(data.poses <= highs + 1e-6)
    assert len(set(data.poses[:, 0])) == 6
    assert not ds.partial_dir(small).exists()


def test_labels_are_the_poses_the_images_were_rendered_at(small):
    data = ds.Dataset(small)
    from cnn_ibvs_ros.simulation.sim import MH5Sim, SimConfig
    sim = MH5Sim(SimConfig(**SMALL_SIM))
    try:
        sim.place(data.poses[2])
        np.testing.assert_array_equal(sim.render(), data.image(2))
        np.testing.assert_allclose(sim.camera_pose(), data.poses[2], atol=1e-9)
    finally:
        sim.close()


def test_same_seed_gives_same_dataset_whatever_the_worker_count(small, tmp_path):
    two = collect(tmp_path / 'two', spec(), workers=2, progress=False)
    assert files_of(two) == files_of(small)
    other = collect(tmp_path / 'other', spec(seed=4, samples=2), workers=1, progress=False)
    assert not np.allclose(ds.Dataset(other).poses, ds.Dataset(small).poses[:2])


def test_randomized_dataset_is_recorded_and_deterministic(small, tmp_path):
    first = collect(tmp_path / 'r1', spec(randomize=True, samples=2), workers=1, progress=False)
    again = collect(tmp_path / 'r2', spec(randomize=True, samples=2), workers=1, progress=False)
    assert files_of(first) == files_of(again)
    assert ds.Dataset(first).metadata['spec']['randomize'] is True
    plain = ds.Dataset(small)
    np.testing.assert_allclose(ds.Dataset(first).poses, plain.poses[:2])   # same poses ...
    assert not np.array_equal(ds.Dataset(first).image(0), plain.image(0))  # ... other looks


def interrupt_after(monkeypatch, count):
    original = dataset_collect.render_samples
    rendered = []

    def render_samples(*args, **kwargs):
        for item in original(*args, **kwargs):
            if len(rendered) == count:
                raise KeyboardInterrupt
            rendered.append(item[0])
            yield item
    monkeypatch.setattr(dataset_collect, 'render_samples', render_samples)
    return rendered


def test_interrupted_collect_leaves_only_a_partial_dir_and_resumes(small, tmp_path, monkeypatch):
    out = tmp_path / 'resumed'
    rendered = interrupt_after(monkeypatch, 4)
    with pytest.raises(KeyboardInterrupt):
        collect(out, spec(), workers=1, progress=False)
    partial = ds.partial_dir(out)
    assert not out.exists() and partial.is_dir()
    with pytest.raises(ds.DatasetError, match='re-run collect'):
        ds.Dataset(out)
    with pytest.raises(ds.DatasetError, match='unfinished'):
        ds.Dataset(partial)
    # A torn last line (killed mid-write) is ignored on resume.
    with open(partial / dataset_collect.PARTIAL_LABELS, 'a') as f:
        f.write('4,images/000004.png,0.4')
    monkeypatch.undo()
    rendered_again = interrupt_after(monkeypatch, 100)
    collect(out, spec(), workers=1, progress=False)
    assert rendered == [0, 1, 2, 3] and rendered_again == [4, 5]
    assert files_of(out) == files_of(small)
    assert not partial.exists()


def test_resume_with_other_settings_is_refused(tmp_path, monkeypatch):
    out = tmp_path / 'mixed'
    interrupt_after(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        collect(out, spec(), workers=1, progress=False)
    monkeypatch.undo()
    with pytest.raises(ds.DatasetError, match='different settings.*spec'):
        collect(out, spec(seed=9), workers=1, progress=False)
    assert ds.partial_dir(out).is_dir()


def test_complete_dataset_is_kept_or_refused(small):
    before = files_of(small)
    assert collect(small, spec(), workers=1, progress=False) == small
    assert files_of(small) == before
    with pytest.raises(ds.DatasetError, match='already exists'):
        collect(small, spec(seed=8), workers=1, progress=False)


def test_broken_datasets_raise_dataset_error(small, tmp_path):
    import shutil
    broken = tmp_path / 'broken'
    shutil.copytree(small, broken)
    (broken / 'images' / '000003.png').unlink()
    with pytest.raises(ds.DatasetError, match='1 image.*missing'):
        ds.Dataset(broken)
    lines = (small / 'labels.csv').read_text().splitlines()
    (broken / 'labels.csv').write_text('\n'.join(lines[:-1]) + '\n')
    with pytest.raises(ds.DatasetError, match='labels.csv: expected rows'):
        ds.Dataset(broken)
    (broken / 'labels.csv').write_text('\n'.join(lines[:-1] + ['5,images/000005.png,a,b,c,d']))
    with pytest.raises(ds.DatasetError, match='line'):
        ds.Dataset(broken)
    (broken / 'metadata.json').write_text('{"format": "something else"}')
    with pytest.raises(ds.DatasetError, match='not a cnn_ibvs_ros.dataset'):
        ds.Dataset(broken)
    with pytest.raises(ds.DatasetError, match='no such dataset'):
        ds.Dataset(tmp_path / 'absent')


def test_resized_cache_is_written_once_and_reused(small):
    data = ds.Dataset(small)
    first = data.images(resize_images, (32, 24), progress=False)
    cache = small / 'cache' / '32x24.npy'
    assert first.shape == (6, 24, 32, 3) and cache.is_file()
    np.save(cache, np.full_like(first, 7))           # prove the second read uses the cache
    assert np.all(data.images(resize_images, (32, 24), progress=False) == 7)
    np.testing.assert_array_equal(data.images(progress=False)[1], data.image(1))
    cache.unlink()


def test_config_file_defaults_match_the_issue_and_flags_override():
    default = load_spec()
    assert default.standoff_m == (0.23, 0.42) and default.frame == 'part'
    assert default.x_offset_m == default.y_offset_m == 0.05 and default.rz_deg == 180.0
    assert default.part_yaw_deg == 180.0 and 0 < default.negatives < 0.5
    assert default.randomize is True and default.variant == 'train'
    assert default.sim_config().width == 480
    changed = load_spec(seed=5, standoff_m=[0.25, 0.3], sim={'width': 100})
    assert changed.seed == 5 and changed.standoff_m == (0.25, 0.3)
    assert changed.sim_config().width == 100 and changed.sim_config().height == 360


def test_bad_settings_are_refused(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('samples: 10\nstandof_m: [0.2, 0.3]\n')
    with pytest.raises(ValueError, match='unknown dataset setting'):
        load_spec(bad)
    with pytest.raises(ValueError, match='standoff_m'):
        CollectSpec(standoff_m=(0.4, 0.3))
    with pytest.raises(ValueError, match='unknown simulator setting'):
        CollectSpec(sim={'colour': 'red'})


def test_collect_cli_reports_errors_without_a_traceback(tmp_path, capsys):
    from cnn_ibvs_ros.tools import cli
    assert cli.main(['collect', '--out', str(tmp_path / 'x'), '--samples', '0']) == 1
    assert 'samples must be a positive integer' in capsys.readouterr().err


@pytest.fixture(scope='module')
def part_set(tmp_path_factory):
    """Part-frame labels, randomised, half of them negatives."""
    part = CollectSpec(samples=12, seed=5, sim=SMALL_SIM, negatives=0.5, randomize=True)
    return collect(tmp_path_factory.mktemp('ds') / 'part', part, workers=1, progress=False)


def test_part_frame_labels_are_relative_to_the_part_and_flag_negatives(part_set):
    data = ds.Dataset(part_set)
    assert data.frame == 'part' and data.metadata['labels']['frame_id'] == 'part'
    ranges = data.pose_ranges
    assert ranges['rz'] == pytest.approx([-math.pi, math.pi])    # any relative heading
    assert ranges['z'] == pytest.approx([0.23, 0.42])             # standoff above the part top
    positives = data.poses[data.valid]
    assert 0 < len(positives) < len(data)                         # both kinds present
    reach = math.hypot(0.05, 0.05)
    assert np.all(np.abs(positives[:, :2]) <= reach + 1e-9)
    assert np.all((positives[:, 2] >= 0.23 - 1e-3) & (positives[:, 2] <= 0.42 + 1e-3))
    assert len(set(np.round(positives[:, 3], 3))) == len(positives)


def test_part_frame_label_matches_the_rendered_scene():
    from cnn_ibvs_ros.simulation.sim import MH5Sim, SimConfig
    part = CollectSpec(samples=3, seed=5, sim=SMALL_SIM, negatives=0.0)
    sim = MH5Sim(SimConfig(**SMALL_SIM))
    try:
        ranges = dataset_collect.pose_ranges(part, sim.block_xy_yaw, sim.block_top_z)
        image, label, valid = dataset_collect.render_sample(sim, part, ranges, 1)
        assert valid and sim.part_visibility() == 1.0
        np.testing.assert_allclose(label, sim.part_relative_camera_pose())
        # the same label from the base poses of camera and part
        from cnn_ibvs_ros.simulation.sim import part_relative_pose
        np.testing.assert_allclose(
            part_relative_pose(sim.camera_pose(), sim.part_pose(), sim.block_top_z), label)
        assert sim.part_pose()[:2] != sim.block_xy_yaw[:2]      # the part was moved
    finally:
        sim.close()


def test_the_hard_variant_puts_its_distractors_beside_the_part():
    """collect's train_hard samples: distractors within DISTRACTOR_REACH (0.07 m per axis) of
    the part wherever it was moved; train_wide's reach further."""
    from cnn_ibvs_ros.simulation.sim import HIDDEN_Z, MH5Sim, SimConfig
    sim = MH5Sim(SimConfig(**SMALL_SIM))
    try:
        farthest = {}
        for variant in ('train_hard', 'train_wide'):
            spec = CollectSpec(samples=8, seed=5, sim=SMALL_SIM, negatives=0.0, randomize=True,
                               variant=variant)
            ranges = dataset_collect.pose_ranges(spec, sim.block_xy_yaw, sim.block_top_z)
            offsets = []
            for index in range(8):
                dataset_collect.render_sample(sim, spec, ranges, index)
                part = np.array(sim.part_pose()[:2])
                offsets += [np.abs(sim.data.mocap_pos[m][:2] - part).max()
                            for m in sim._distractor_mocap if sim.data.mocap_pos[m][2] > HIDDEN_Z]
            farthest[variant] = max(offsets)
        assert farthest['train_hard'] <= 0.07 + 1e-9 < farthest['train_wide']
    finally:
        sim.close()


def test_version_1_labels_without_the_valid_column_read_as_valid(small, tmp_path):
    import shutil
    old = tmp_path / 'v1'
    shutil.copytree(small, old)
    lines = (old / 'labels.csv').read_text().splitlines()
    (old / 'labels.csv').write_text('\n'.join(
        line if line.startswith('#') else line.rsplit(',', 1)[0] for line in lines) + '\n')
    meta = json.loads((old / 'metadata.json').read_text())
    meta['format_version'] = 1
    (old / 'metadata.json').write_text(json.dumps(meta))
    data = ds.Dataset(old)
    assert data.valid.all() and len(data) == 6
    np.testing.assert_allclose(data.poses, ds.Dataset(small).poses)

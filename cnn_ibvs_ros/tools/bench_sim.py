"""``cnn_ibvs bench-sim``: simulator figures on this machine.

Physics real-time factor (physics plus the Cartesian controller, no rendering), camera
frames/s at the configured resolution, the node's per-frame cycle (one camera period of
physics plus one frame), and where a frame's time goes (shadow pass, anti-aliasing).
"""
import json
import os
import time

import mujoco

from cnn_ibvs_ros.simulation.sim import CAMERA_NAME, MH5Sim, SimConfig
from cnn_ibvs_ros.core.timing import time_calls


def _median_ms(fn, repeats):
    return time_calls(fn, repeats)['p50_ms']


def _render_with_quality(sim, frames, samples, shadow_size):
    """Frame time with ``samples`` of MSAA and a ``shadow_size`` shadow map (MuJoCo's
    default offscreen quality: 4, 4096)."""
    quality = sim.model.vis.quality
    saved = quality.offsamples, quality.shadowsize
    quality.offsamples, quality.shadowsize = samples, shadow_size
    renderer = mujoco.Renderer(sim.model, sim.config.height, sim.config.width)
    try:
        def frame():
            renderer.update_scene(sim.data, camera=CAMERA_NAME)
            renderer.render()
        return _median_ms(frame, frames)
    finally:
        renderer.close()
        quality.offsamples, quality.shadowsize = saved


def measure(width=480, height=360, frames=100, physics_seconds=5.0, camera_rate=30.0):
    """Return a dict of simulator figures (see the module docstring)."""
    sim = MH5Sim(SimConfig(width=width, height=height))
    try:
        sim.set_command([0.02, -0.01, 0.01, 0.1])
        steps = int(physics_seconds / sim.timestep)
        start = time.perf_counter()
        sim.step(steps)
        physics_wall = time.perf_counter() - start
        sim.reset()
        render_ms = _median_ms(sim.render, frames)

        def cycle():
            sim.advance(1.0 / camera_rate)
            sim.render()
        cycle_ms = _median_ms(cycle, frames)
        model = sim.model
        castshadow = model.light_castshadow.copy()
        model.light_castshadow[:] = 0
        no_shadow_ms = _median_ms(sim.render, frames)
        model.light_castshadow[:] = castshadow
        no_msaa_ms = _render_with_quality(sim, frames, 0, model.vis.quality.shadowsize)
        defaults_ms = _render_with_quality(sim, frames, 4, 4096)
    finally:
        sim.close()
    return {
        'resolution': f'{width}x{height}',
        'physics_real_time_factor': physics_seconds / physics_wall,
        'physics_step_us': 1e6 * physics_wall / steps,
        'render_ms': render_ms,
        'render_fps': 1000.0 / render_ms,
        'render_without_shadows_ms': no_shadow_ms,
        'render_without_msaa_ms': no_msaa_ms,
        'msaa_samples': sim.config.msaa_samples,
        'render_mujoco_default_quality_ms': defaults_ms,
        'node_cycle_ms': cycle_ms,
        'node_cycle_fps': 1000.0 / cycle_ms,
        'camera_rate_hz': camera_rate,
        'mesa_threads': os.environ.get('LP_NUM_THREADS', f'default ({os.cpu_count()} cores)'),
    }


def add_arguments(parser):
    """Options of ``cnn_ibvs bench-sim``."""
    parser.add_argument('--width', type=int, default=480, help='image width (px, default 480)')
    parser.add_argument('--height', type=int, default=360, help='image height (px, default 360)')
    parser.add_argument('--frames', type=int, default=100, help='frames per measurement (default 100)')
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')


def run(args):
    """Print the simulator figures."""
    figures = measure(args.width, args.height, args.frames)
    if args.json:
        print(json.dumps(figures, indent=2))
        return 0
    print(f"simulator at {figures['resolution']} (Mesa llvmpipe threads: {figures['mesa_threads']}):")
    print(f"  physics + Cartesian control : {figures['physics_real_time_factor']:6.1f} x real time "
          f"({figures['physics_step_us']:.0f} us per 2 ms step)")
    print(f"  camera frame                : {figures['render_ms']:6.2f} ms  "
          f"({figures['render_fps']:.0f} frames/s)")
    print(f"    of which the shadow pass  : {figures['render_ms'] - figures['render_without_shadows_ms']:6.2f} ms")
    print(f"    and the anti-aliasing     : {figures['render_ms'] - figures['render_without_msaa_ms']:6.2f} ms"
          f"  ({figures['msaa_samples']}x MSAA; msaa_samples 0: "
          f"{figures['render_without_msaa_ms']:.2f} ms a frame)")
    print(f"    MuJoCo default quality    : {figures['render_mujoco_default_quality_ms']:6.2f} ms  "
          '(4x MSAA, 4096 shadow map: our MJCF turns the shadow map down)')
    print(f"  node cycle (1/{figures['camera_rate_hz']:g} s physics + frame): "
          f"{figures['node_cycle_ms']:6.2f} ms  ({figures['node_cycle_fps']:.0f} cycles/s)")
    return 0

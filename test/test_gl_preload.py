"""triton is loaded before the simulator's first GL context (a later import crashes on Mesa)."""
import importlib.util
import os
import subprocess
import sys
import textwrap

import pytest

from cnn_ibvs_ros.core import gl_preload
from cnn_ibvs_ros.simulation import sim as sim_module


def test_sim_imports_triton_before_it_makes_its_renderer(tmp_path, monkeypatch):
    # the real triton (where installed) first: this process renders below, and later tests
    # import it through torch._dynamo
    monkeypatch.setattr(gl_preload, '_done', False)
    gl_preload.preload_before_gl()
    fake = tmp_path / 'triton'
    fake.mkdir()
    (fake / '__init__.py').write_text('LOADED = True\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, 'triton', raising=False)
    monkeypatch.setattr(gl_preload, '_done', False)
    seen = []
    real_renderer = sim_module.mujoco.Renderer

    def renderer(*args, **kwargs):
        seen.append('triton' in sys.modules)
        return real_renderer(*args, **kwargs)
    monkeypatch.setattr(sim_module.mujoco, 'Renderer', renderer)
    s = sim_module.MH5Sim(sim_module.SimConfig(width=32, height=24))
    try:
        assert seen == [True]
        assert sys.modules['triton'].__file__.startswith(str(tmp_path))
    finally:
        s.close()
        sys.modules.pop('triton', None)


def test_without_triton_nothing_is_imported(monkeypatch):
    monkeypatch.setattr(gl_preload, '_done', False)
    monkeypatch.setattr(importlib.util, 'find_spec', lambda name: None)
    monkeypatch.delitem(sys.modules, 'triton', raising=False)
    gl_preload.preload_before_gl()
    assert 'triton' not in sys.modules and gl_preload._done


@pytest.mark.skipif(importlib.util.find_spec('triton') is None,
                    reason='triton not installed (torch CPU build): nothing can crash')
def test_render_then_torch_dynamo_does_not_crash():
    """The issue's crash: render through EGL, then let torch import triton (via dynamo)."""
    code = textwrap.dedent('''
        from cnn_ibvs_ros.simulation.sim import MH5Sim, SimConfig
        sim = MH5Sim(SimConfig(width=64, height=48))
        assert sim.render().shape == (48, 64, 3)
        import triton
        try:
            import torch, torch._dynamo
            p = torch.nn.Parameter(torch.zeros(3))
            opt = torch.optim.Adam([p])
            p.sum().backward(); opt.step()
        except ImportError:
            pass
        sim.render(); sim.close()
        print('survived')
    ''')
    env = dict(os.environ, MUJOCO_GL=os.environ.get('MUJOCO_GL', 'egl'))
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            env=env, timeout=300)
    assert result.returncode == 0 and 'survived' in result.stdout, \
        f'exit {result.returncode}\n{result.stdout}\n{result.stderr[-3000:]}'

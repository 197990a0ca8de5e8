"""Load triton before MuJoCo's first OpenGL context: the other order crashes the process.

Headless rendering (``MUJOCO_GL=egl`` or ``osmesa`` on Mesa's llvmpipe) loads Mesa's libLLVM
when the first GL context is made.  Loading triton's native library (``libtriton``, which
carries its own LLVM) after that dies with SIGSEGV; loaded before, both work.  torch imports
triton lazily (``torch._dynamo``, e.g. from an optimiser step or ``torch.compile``), so a
process that renders and then trains crashed wherever torch ships with triton (the CUDA builds,
the default on PyPI for Python 3.12).  Reproduced with mujoco 4.0.1 + triton 3.8.0 and without
torch: render, then ``import triton`` -> exit -11; ``import triton``, then render -> fine.

:func:`preload_before_gl` is called by :class:`cnn_ibvs_ros.simulation.sim.MH5Sim` before it makes its
renderer, so every command and node that renders is covered.  Where triton is not installed
(torch's CPU build) it costs one ``find_spec``.
"""
import importlib.util
import sys

_done = False


def preload_before_gl():
    """Import triton now if it is installed and not loaded yet (once per process)."""
    global _done
    if _done:
        return
    _done = True
    if 'triton' in sys.modules or importlib.util.find_spec('triton') is None:
        return
    try:
        import triton  # noqa: F401  (loads libtriton before Mesa's LLVM)
    except Exception as exc:  # a broken triton is torch's business; rendering must go on
        print(f'cnn_ibvs_ros: warning: importing triton before rendering failed: {exc!r}',
              file=sys.stderr)

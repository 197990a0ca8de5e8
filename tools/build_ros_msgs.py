#!/usr/bin/env python3
"""Build the ROS message packages that have no PyPI wheel (tf2_msgs) into a pip-route venv.

Run with the venv's interpreter (the Makefile's venv target does):
``.venv/bin/python tools/build_ros_msgs.py``.  It

1. does nothing if ``tf2_msgs`` already imports (a ROS install, or an earlier run);
2. installs the build tools the ROS wheels do not declare (``tools/ros_msgs/requirements-build.txt``);
3. rewrites the Python/numpy include folders that the wheels' CMake configs carry from the
   machine they were built on (``/opt/python/cp311-cp311/...``) to this venv's;
4. configures, builds and installs ``tools/ros_msgs/tf2_msgs`` with CMake into the venv prefix,
   where the ROS wheels' libraries, headers and Python modules already are;
5. checks that ``tf2_msgs.msg.TFMessage`` imports.

Needs cmake (installed from PyPI if missing) and a C/C++ compiler.  Never run it inside an
environment that sources /opt/ros: there the real tf2_msgs is already present (step 1).
"""
import argparse
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
PACKAGES = ('tf2_msgs',)
# include folders of the manylinux interpreter the wheels were built with
_PY_INCLUDE = re.compile(r'/opt/python/cp\d+-cp\d+/include/python3\.\d+t?')
_NP_INCLUDE = re.compile(r'/opt/python/cp\d+-cp\d+/lib/python3\.\d+/site-packages/numpy/(?:_core|core)/include')


def _imports(module):
    return subprocess.run([sys.executable, '-c', f'import {module}'], capture_output=True).returncode == 0


def _run(cmd, **kwargs):
    print('+', ' '.join(map(str, cmd)), flush=True)
    subprocess.run(cmd, check=True, **kwargs)


def rewrite_include_dirs(prefix, python_include, numpy_include):
    """Point the wheels' CMake configs at this machine's Python and numpy headers; count files."""
    changed = 0
    for path in (prefix / 'share').glob('*/cmake/*.cmake'):
        text = path.read_text()
        new = _NP_INCLUDE.sub(numpy_include, _PY_INCLUDE.sub(python_include, text))
        if new != text:
            path.write_text(new)
            changed += 1
    return changed


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--force', action='store_true', help='build even if tf2_msgs imports')
    parser.add_argument('--jobs', type=int, default=os.cpu_count() or 2)
    args = parser.parse_args(argv)
    if not args.force and all(_imports(f'{p}.msg') for p in PACKAGES):
        print(f'build_ros_msgs: {", ".join(PACKAGES)} already importable, nothing to do')
        return 0
    if sys.prefix == sys.base_prefix:
        sys.exit('build_ros_msgs: run this with the interpreter of a virtual environment')
    prefix = Path(sys.prefix)
    _run([sys.executable, '-m', 'pip', 'install', '--quiet',
          '-r', str(HERE / 'ros_msgs' / 'requirements-build.txt')])
    if shutil.which('cmake') is None and not (prefix / 'bin' / 'cmake').exists():
        _run([sys.executable, '-m', 'pip', 'install', '--quiet', 'cmake'])
    import numpy  # installed with the ROS wheels' requirements above
    changed = rewrite_include_dirs(prefix, sysconfig.get_paths()['include'], numpy.get_include())
    print(f'build_ros_msgs: include folders rewritten in {changed} CMake file(s)')
    env = dict(os.environ, PATH=f'{prefix / "bin"}{os.pathsep}{os.environ.get("PATH", "")}',
               AMENT_PREFIX_PATH=str(prefix), CMAKE_PREFIX_PATH=str(prefix))
    for package in PACKAGES:
        with tempfile.TemporaryDirectory(prefix=f'build-{package}-') as build:
            _run(['cmake', '-S', str(HERE / 'ros_msgs' / package), '-B', build,
                  f'-DCMAKE_INSTALL_PREFIX={prefix}', f'-DPython3_EXECUTABLE={sys.executable}',
                  '-DCMAKE_BUILD_TYPE=Release', '-DBUILD_TESTING=OFF'], env=env,
                 stdout=subprocess.DEVNULL)
            _run(['cmake', '--build', build, '--parallel', str(args.jobs)], env=env,
                 stdout=subprocess.DEVNULL)
            _run(['cmake', '--install', build], env=env, stdout=subprocess.DEVNULL)
    _run([sys.executable, '-c', 'from tf2_msgs.msg import TFMessage; print("build_ros_msgs: "'
          ' + TFMessage.__module__ + " installed")'], env=env)
    return 0


if __name__ == '__main__':
    sys.exit(main())

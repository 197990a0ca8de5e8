"""Start the package's nodes as separate processes (for the demo, benchmarks and e2e tests).

The ROS-free counterpart of ``launch/servo.launch.py`` for machines without ``ros2 launch``:
each node runs in its own Python process with ``--ros-args``, its ``config/<node>.yaml`` and
any overrides, so the processes talk over DDS exactly as under launch.  Like the launch file,
it gives every node the package's Fast DDS profile (:func:`dds_environment`) unless the
environment already names one.
"""
import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

PACKAGE = 'cnn_ibvs_ros'
PROFILE_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'
PROFILE_FILE = 'fastdds_profile.xml'
NODE_MODULES = {
    'mh5_sim': 'cnn_ibvs_ros.nodes.sim_node',
    'pose_estimator': 'cnn_ibvs_ros.nodes.pose_estimator_node',
    'servo_controller': 'cnn_ibvs_ros.nodes.servo_controller_node',
}


def config_dir():
    """The package's config/ folder: the source tree's (pip -e) or the installed share/ (colcon)."""
    source = Path(__file__).resolve().parents[2] / 'config'
    if (source / 'mh5_sim.yaml').is_file():
        return source
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    try:
        return Path(get_package_share_directory(PACKAGE)) / 'config'
    except (PackageNotFoundError, OSError) as exc:
        raise FileNotFoundError(f'cannot find the {PACKAGE} config/ folder: no source tree next '
                                f'to {Path(__file__).parent} and not installed ({exc})') from None


def dds_environment(env=None):
    """``env`` (default os.environ) with FASTRTPS_DEFAULT_PROFILES_FILE set to the package's
    ``config/fastdds_profile.xml`` (64 MB shared-memory segment, UDP kept) unless already set."""
    env = dict(os.environ if env is None else env)
    env.setdefault(PROFILE_VARIABLE, str(config_dir() / PROFILE_FILE))
    return env


def _ros_value(value):
    """A Python value as the YAML text of a ``-p name:=value`` argument."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(_ros_value(v) for v in value) + ']'
    if isinstance(value, str):
        return json.dumps(value)        # quoted: '' stays a string, '1.0' stays text
    return repr(value)


class NodeProcess:
    """One node in a child process; its output goes to a log file (``log_path``, appended)."""

    def __init__(self, name, parameters=None, log_dir=None, remaps=None):
        if name not in NODE_MODULES:
            raise ValueError(f'unknown node {name!r}; one of {sorted(NODE_MODULES)}')
        self.name = name
        args = ['--ros-args', '--params-file', str(config_dir() / f'{name}.yaml')]
        for key, value in (parameters or {}).items():
            args += ['-p', f'{key}:={_ros_value(value)}']
        for src, dst in (remaps or {}).items():
            args += ['-r', f'{src}:={dst}']
        code = f'import sys; from {NODE_MODULES[name]} import main; sys.exit(main(sys.argv))'
        self.command = [sys.executable, '-c', code] + args
        log_dir = Path(log_dir or tempfile.mkdtemp(prefix='cnn_ibvs_'))
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f'{name}.log'
        self._log = open(self.log_path, 'ab')
        env = dict(dds_environment(), PYTHONUNBUFFERED='1')
        self.process = subprocess.Popen(self.command, stdout=self._log, stderr=subprocess.STDOUT,
                                        env=env, start_new_session=True)

    def running(self):
        """Whether the process is still alive."""
        return self.process.poll() is None

    def log_tail(self, lines=20):
        """The last lines of the node's output (for error messages)."""
        self._log.flush()
        text = self.log_path.read_text(errors='replace').splitlines()
        return '\n'.join(text[-lines:])

    def stop(self, timeout=10.0):
        """Ctrl-C the node (clean shutdown), then terminate/kill it if it hangs."""
        if self.running():
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._log.close()
        return self.process.returncode


class NodeGroup:
    """The three nodes (or a subset) as processes; a context manager that stops them all."""

    def __init__(self, parameters=None, nodes=tuple(NODE_MODULES), log_dir=None):
        self.parameters = parameters or {}
        self.log_dir = Path(log_dir or tempfile.mkdtemp(prefix='cnn_ibvs_'))
        self.processes = {}
        self.killed = set()         # nodes stopped on purpose (fault injection)
        try:
            for name in nodes:
                self.processes[name] = NodeProcess(name, self.parameters.get(name), self.log_dir)
        except Exception:
            self.stop()
            raise

    def kill(self, name, sig=signal.SIGKILL):
        """Send ``sig`` to one node (fault injection); for SIGKILL, wait until it is gone."""
        proc = self.processes[name]
        self.killed.add(name)
        proc.process.send_signal(sig)
        if sig == signal.SIGKILL:
            proc.process.wait()
            proc.stop()

    def restart(self, name):
        """Start a node again with its parameters (the old one must have exited; log appended)."""
        old = self.processes[name]
        if old.running():
            raise RuntimeError(f'node {name} is still running')
        old.stop()
        self.processes[name] = NodeProcess(name, self.parameters.get(name), self.log_dir)
        self.killed.discard(name)

    def check_alive(self):
        """Raise RuntimeError with the log tail of any node that has exited unasked."""
        for name, proc in self.processes.items():
            if name not in self.killed and not proc.running():
                raise RuntimeError(f'node {proc.name} exited with code {proc.process.returncode}; '
                                   f'its log ({proc.log_path}) ends with:\n{proc.log_tail()}')

    def stop(self):
        """Stop every node (in reverse start order)."""
        for proc in reversed(list(self.processes.values())):
            proc.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()

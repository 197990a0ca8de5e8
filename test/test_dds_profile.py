"""The Fast DDS profile shipped with the package: content, who uses it, and what it changes."""
import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from cnn_ibvs_ros.tools.processes import PROFILE_FILE, PROFILE_VARIABLE, config_dir, dds_environment

ROOT = Path(__file__).resolve().parents[1]
NS = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def test_profile_has_a_64_mb_shared_memory_segment_and_keeps_udp():
    root = ET.parse(ROOT / 'config' / PROFILE_FILE).getroot()
    transports = {t.find('f:transport_id', NS).text: t
                  for t in root.iterfind('.//f:transport_descriptor', NS)}
    types = {tid: t.find('f:type', NS).text for tid, t in transports.items()}
    assert sorted(types.values()) == ['SHM', 'UDPv4']
    shm = next(t for t in transports.values() if t.find('f:type', NS).text == 'SHM')
    assert int(shm.find('f:segment_size', NS).text) >= 64 * 2**20
    participant = root.find('.//f:participant', NS)
    assert participant.get('is_default_profile') == 'true'
    used = [e.text for e in participant.iterfind('.//f:userTransports/f:transport_id', NS)]
    assert sorted(used) == sorted(transports)
    assert participant.find('.//f:useBuiltinTransports', NS).text == 'false'


def test_the_makefile_the_launch_file_and_the_process_starter_use_it():
    assert f'{PROFILE_VARIABLE}=' in (ROOT / 'Makefile').read_text()
    assert "glob('config/*.xml')" in (ROOT / 'setup.py').read_text()
    launch = (ROOT / 'launch' / 'servo.launch.py').read_text()
    assert 'SetEnvironmentVariable(PROFILE_VARIABLE' in launch and PROFILE_FILE in launch
    assert dds_environment({})[PROFILE_VARIABLE] == str(config_dir() / PROFILE_FILE)
    assert dds_environment({PROFILE_VARIABLE: '/mine.xml'})[PROFILE_VARIABLE] == '/mine.xml'


def test_a_1280x720_stream_at_30_hz_arrives_with_the_profile():
    """>= 95 % of 60 frames reach a subscriber with the estimator's image QoS in another process."""
    cmd = [sys.executable, '-m', 'cnn_ibvs_ros.tools.cli', 'stream-check', '--sizes', '1280x720',
           '--frames', '60', '--rate', '30']
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                            env=dds_environment())
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    figures = json.loads(result.stdout.splitlines()[-1])
    assert figures['received'] >= 57, figures


def test_a_dead_participant_is_dropped_within_seconds():
    """A SIGKILLed node's peers forget it after the lease (4 s here, Fast DDS's default 20 s:
    measured 3.9 s and 19.8 s with this test's second half)."""
    import signal
    import time

    import rclpy
    from rclpy.context import Context

    root = ET.parse(ROOT / 'config' / PROFILE_FILE).getroot()
    discovery = root.find('.//f:participant/f:rtps/f:builtin/f:discovery_config', NS)
    lease = int(discovery.find('f:leaseDuration/f:sec', NS).text)
    announce = int(discovery.find('f:leaseAnnouncement/f:sec', NS).text)
    assert 0 < announce < lease <= 5

    env = dds_environment()
    code = ('import time, rclpy; rclpy.init(); n = rclpy.create_node("cnn_ibvs_lease_victim"); '
            'time.sleep(120)')
    context = Context()
    rclpy.init(context=context)          # this process: the profile comes from the Makefile's env
    node = rclpy.create_node('cnn_ibvs_lease_watcher', context=context)
    child = subprocess.Popen([sys.executable, '-c', code], env=env)
    try:
        def seen():
            return 'cnn_ibvs_lease_victim' in node.get_node_names()
        deadline = time.monotonic() + 30.0
        while not seen() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert seen(), 'the victim node never appeared'
        child.send_signal(signal.SIGKILL)
        child.wait()
        killed = time.monotonic()
        while seen() and time.monotonic() - killed < 15.0:
            time.sleep(0.05)
        gone_after = time.monotonic() - killed
        assert gone_after < lease + 3.0, f'still known {gone_after:.1f} s after SIGKILL'
    finally:
        if child.poll() is None:
            child.kill()
        node.destroy_node()
        rclpy.try_shutdown(context=context)

"""SCHED_FIFO for a node's threads (core.realtime) and how the nodes take and refuse it."""
import json
import os
import shutil
import subprocess
import sys
import textwrap

import pytest

from cnn_ibvs_ros.core.realtime import (MAX_PRIORITY, check_priority, set_background_policy,
                                        set_process_priority)
from cnn_ibvs_ros.nodes import node_main

linux_only = pytest.mark.skipif(not hasattr(os, 'SCHED_FIFO'), reason='SCHED_FIFO is Linux only')

# A second thread is started first: the priority must reach threads that already exist.
CHILD = textwrap.dedent('''
    import json, threading, sys
    from cnn_ibvs_ros.core.realtime import set_process_priority, thread_policies
    stop = threading.Event()
    threading.Thread(target=stop.wait, daemon=True).start()
    problem = set_process_priority(int(sys.argv[1]))
    print(json.dumps({'problem': problem,
                      'policies': sorted(set(thread_policies().values()))}))
''')


def _child(priority, drop_privileges=False):
    command = [sys.executable, '-c', CHILD, str(priority)]
    if drop_privileges and os.geteuid() == 0:   # root: without CAP_SYS_NICE, as a user
        if not shutil.which('setpriv'):
            pytest.skip('running as root and no setpriv to drop CAP_SYS_NICE')
        command = ['setpriv', '--bounding-set=-sys_nice'] + command

    def no_rtprio():   # no rtprio allowance (an unprivileged user's default)
        import resource
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    out = subprocess.run(command, capture_output=True, text=True, timeout=60, check=True,
                         preexec_fn=no_rtprio if drop_privileges else None)
    return json.loads(out.stdout)


def test_priorities_out_of_range_are_refused():
    assert check_priority(0) is None and check_priority(MAX_PRIORITY) is None
    for bad in (-1, MAX_PRIORITY + 1, 99):
        assert 'SCHED_FIFO priority 1..98' in check_priority(bad)
        assert set_process_priority(bad) == check_priority(bad)


def test_zero_leaves_the_scheduling_alone():
    before = os.sched_getscheduler(0) if hasattr(os, 'sched_getscheduler') else None
    assert set_process_priority(0) is None
    if before is not None:
        assert os.sched_getscheduler(0) == before


@linux_only
def test_every_thread_gets_the_priority_when_permitted():
    import resource
    if os.geteuid() != 0 and resource.getrlimit(resource.RLIMIT_RTPRIO)[0] < 10:
        pytest.skip('no permission for SCHED_FIFO here (not root, rtprio limit < 10)')
    result = _child(10)
    if result['problem'] and 'no permission' in result['problem']:
        pytest.skip('SCHED_FIFO refused here (e.g. root in a container without CAP_SYS_NICE)')
    assert result['problem'] is None
    assert result['policies'] == [['SCHED_FIFO', 10]]     # both threads, none left behind


@linux_only
def test_a_background_thread_leaves_the_real_time_policy_it_inherited():
    """The fine stage's wide search (hundreds of ms of CPU) runs at normal priority even in a
    SCHED_FIFO node: its thread, started by a real-time one, drops the inherited policy."""
    import threading
    seen = {}

    def worker():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))   # as inherited
        except PermissionError:
            seen['skip'] = True
            return
        seen['before'] = os.sched_getscheduler(0)
        set_background_policy()
        seen['after'] = os.sched_getscheduler(0)
    thread = threading.Thread(target=worker)
    thread.start()
    thread.join()
    if seen.get('skip'):
        pytest.skip('no permission for SCHED_FIFO here')
    assert seen == {'before': os.SCHED_FIFO, 'after': os.SCHED_OTHER}
    set_background_policy()                        # already normal: nothing to do
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


@linux_only
def test_without_permission_it_says_how_to_grant_and_changes_nothing():
    result = _child(10, drop_privileges=True)
    assert 'refused (no permission)' in result['problem'] and 'rtprio' in result['problem']
    assert result['policies'] == [['SCHED_OTHER', 0]]


def test_a_refusal_is_one_warning_not_a_failure(monkeypatch):
    logged = []

    class Logger:
        def warn(self, text):
            logged.append(('warn', text))

        def info(self, text):
            logged.append(('info', text))

    class FakeNode:
        def get_logger(self):
            return Logger()

    monkeypatch.setattr(node_main, 'set_process_priority', lambda p: 'refused (no permission)')
    node_main.apply_thread_priority(FakeNode(), 50)
    assert logged == [('warn', 'thread_priority 50: refused (no permission); running with '
                               'normal scheduling')]
    monkeypatch.setattr(node_main, 'set_process_priority', lambda p: None)
    logged.clear()
    node_main.apply_thread_priority(FakeNode(), 0)
    assert logged == []

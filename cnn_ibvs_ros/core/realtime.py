"""Real-time (SCHED_FIFO) priority for a node's threads, as ``chrt -f`` or ros2_control do.

On a loaded machine a ``SCHED_OTHER`` thread waits behind every other runnable thread; a
``SCHED_FIFO`` one runs as soon as its frame arrives.  Granting it needs root,
``CAP_SYS_NICE`` or an ``rtprio`` limit (``/etc/security/limits.conf``: ``@realtime - rtprio
98`` and the user in group ``realtime``); without one, the threads keep their policy.
"""
import os

MAX_PRIORITY = 98        # 99 is the kernel's own (watchdogs, migration threads)
DEFAULT_PRIORITY = 50    # ros2_control's controller_manager default
# OpenCV's pool threads take the policy of the thread that starts them and then run any
# thread's parallel calls: one thread keeps every OpenCV call on its caller's thread.
DEFAULT_OPENCV_THREADS = 1

HOW_TO_GRANT = ('grant it with an rtprio limit (/etc/security/limits.conf: '
                '"@realtime - rtprio 98", the user in group realtime) or CAP_SYS_NICE; '
                'see docs/safety.md')


def check_priority(priority):
    """The reason ``priority`` is not a valid thread priority, or None."""
    if not 0 <= priority <= MAX_PRIORITY:
        return f'must be 0 (normal scheduling) or a SCHED_FIFO priority 1..{MAX_PRIORITY}'
    return None


def process_threads():
    """Thread ids of this process (Linux: /proc/self/task); [0] (the caller) elsewhere."""
    try:
        return sorted(int(t) for t in os.listdir('/proc/self/task'))
    except OSError:
        return [0]


def set_process_priority(priority):
    """Make every thread of this process SCHED_FIFO at ``priority`` (0: leave them).

    Threads started afterwards inherit the policy of the thread that starts them.  Returns
    None when done (or nothing to do), else why not; the threads then keep their policy.
    """
    problem = check_priority(priority)
    if problem or priority == 0:
        return problem
    if not hasattr(os, 'SCHED_FIFO'):
        return 'SCHED_FIFO is not available on this platform'
    param = os.sched_param(priority)
    for tid in process_threads():   # sched_setscheduler(2) acts on one thread
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except ProcessLookupError:   # the thread ended meanwhile
            continue
        except PermissionError:
            return f'SCHED_FIFO priority {priority} refused (no permission); ' + HOW_TO_GRANT
        except OSError as exc:
            return f'SCHED_FIFO priority {priority} failed: {exc}'
    return None


def set_background_policy():
    """Make the calling thread SCHED_OTHER again (a thread inherits the SCHED_FIFO of the one
    that starts it): for long background work that must not hold a core at real-time
    priority.  Lowering the policy needs no permission; nothing to do off Linux."""
    if hasattr(os, 'sched_setscheduler') and os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def thread_policies():
    """{thread id: (policy name, priority)} of this process's threads."""
    names = {getattr(os, n): n for n in ('SCHED_OTHER', 'SCHED_FIFO', 'SCHED_RR', 'SCHED_BATCH',
                                          'SCHED_IDLE') if hasattr(os, n)}
    policies = {}
    for tid in process_threads():
        try:
            policies[tid] = (names.get(os.sched_getscheduler(tid), '?'),
                             os.sched_getparam(tid).sched_priority)
        except ProcessLookupError:
            continue
    return policies

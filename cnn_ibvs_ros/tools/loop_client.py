"""A node that drives the servo loop from outside, as a task stack would.

Shared by ``cnn_ibvs demo`` and ``cnn_ibvs bench-loop``: its own executor, blocking waits
with a deadline, service calls, and the two calls a stack makes on the loop
(``/pose_estimator/capture_goal`` and ``/servo_controller/enable``).

Calls are re-sent while no reply comes: with Fast DDS a server whose response writer has not
yet matched the client's response reader (100 ms after the request) drops the reply, which
on a loaded machine happens after start-up or a restart (ros2/rmw_fastrtps#842). The
parameter services, ``capture_goal``, the simulator's and ``enable`` with ``false`` are safe
to repeat (a repeated ``mh5_sim/randomize_scene`` draws again, the same scene where
``scene_seed`` is set, and its reply says what is in effect). ``enable`` with ``true`` also
clears a latched fault, so it is sent again only while the controller's ``/diagnostics`` say
it is still disabled: a fault latched after the first request took effect must never be
cleared by its copy.
"""
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import SetBool, Trigger

# A deadlock guard, not a performance limit (every service here answers in milliseconds).
SERVICE_TIMEOUT_S = 30.0
# first wait for a reply before the request is sent again; it doubles with every resend
RESEND_AFTER_S = 2.0
# a controller status received this long after an enable request was sent reflects it (the
# controller publishes on every change and at 1 Hz)
STATUS_AFTER_S = 1.0
# how the servo_controller's /diagnostics status name ends (the node's name, any namespace)
CONTROLLER_STATUS = 'servo_controller: servo'


class LoopClient(Node):
    """Spin-until waits and service calls; ``check()`` runs while waiting (e.g. node liveness)."""

    def __init__(self, name, check=None, **kwargs):
        super().__init__(name, **kwargs)
        self._check = check
        self.capture_client = self.create_client(Trigger, 'pose_estimator/capture_goal')
        self.enable_client = self.create_client(SetBool, 'servo_controller/enable')
        self._controller_status = None    # (wall time, {key: value}) of its latest diagnostics
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)
        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name.endswith(CONTROLLER_STATUS):
                self._controller_status = (time.monotonic(),
                                           {kv.key: kv.value for kv in status.values})
            self.on_diagnostic_status(status)

    def on_diagnostic_status(self, status):
        """Called with every status on /diagnostics (this node's one subscription to it)."""

    def spin_until(self, condition, timeout, what):
        """Spin until ``condition()``; TimeoutError naming ``what`` otherwise."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise TimeoutError(f'timed out after {timeout:g} s waiting for {what}')
            if self._check:
                self._check()
            self.executor_.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds):
        """Keep spinning (callbacks run) for ``seconds``."""
        end = time.monotonic() + seconds
        self.spin_until(lambda: time.monotonic() > end, seconds + 5, f'{seconds:g} s of spinning')

    def call(self, client, request, timeout=SERVICE_TIMEOUT_S, resend_after=RESEND_AFTER_S,
             on_no_reply=None):
        """Call a service and return its response, re-sending while none comes (see above).

        ``on_no_reply(sent_at)`` (default: always True) decides each time a reply is overdue:
        True sends the request again, False waits on for this one's reply, and anything else is
        returned as the call's response (the request took effect, its reply was lost).
        TimeoutError if the service is not there or no reply comes within ``timeout``.
        """
        deadline = time.monotonic() + timeout
        self.spin_until(client.service_is_ready, timeout, f'service {client.srv_name}')
        future, sent_at = client.call_async(request), time.monotonic()
        while True:
            until = min(time.monotonic() + resend_after, deadline)
            self.spin_until(lambda: future.done() or time.monotonic() >= until, timeout + 5,
                            f'a reply from {client.srv_name}')
            if future.done():
                return future.result()
            if time.monotonic() >= deadline:
                client.remove_pending_request(future)
                raise TimeoutError(f'timed out after {timeout:g} s waiting for a reply from '
                                   f'{client.srv_name}')
            verdict = True if on_no_reply is None else on_no_reply(sent_at)
            if verdict is False:
                continue
            client.remove_pending_request(future)
            if verdict is not True:
                return verdict
            self.get_logger().warning(f'no reply from {client.srv_name} in {resend_after:g} s: '
                                      'sending the request again')
            future, sent_at = client.call_async(request), time.monotonic()
            resend_after *= 2

    def set_enabled(self, on, timeout=SERVICE_TIMEOUT_S):
        """Enable or disable the controller; RuntimeError if it refuses."""
        response = self.call(self.enable_client, SetBool.Request(data=on), timeout,
                             on_no_reply=self._enable_taken if on else None)
        if not response.success:
            raise RuntimeError(f'servo_controller refused enable={on}: {response.message}')

    def _enable_taken(self, sent_at):
        """An overdue enable=true: send it again only while the controller still reports
        itself disabled; where it reports enabled and no fault, the request took effect."""
        received, values = self._controller_status or (0.0, {})
        if received < sent_at + STATUS_AFTER_S:
            return False                      # nothing that reflects the request yet: wait
        if values.get('enabled') == 'False':
            return True
        if values.get('state') != 'fault':
            return SetBool.Response(success=True, message=(
                f"reply lost; /diagnostics: enabled, {values.get('state')}"))
        return False                          # a fault since: never cleared by a copy

    def request_goal_capture(self, timeout=20.0, retry_every=0.05):
        """Make the estimator's latest frame the goal, retrying while it has no frame yet."""
        deadline = time.monotonic() + timeout
        while True:
            response = self.call(self.capture_client, Trigger.Request(), timeout)
            if response.success:
                return response
            if time.monotonic() > deadline:
                raise RuntimeError(f'capture_goal failed: {response.message}')
            self.spin_for(retry_every)

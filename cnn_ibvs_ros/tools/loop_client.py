"""A node that drives the servo loop from outside, as a task stack would.

Shared by ``cnn_ibvs demo`` and ``cnn_ibvs bench-loop``: its own executor, blocking waits
with a deadline, service calls, and the two calls a stack makes on the loop
(``/pose_estimator/capture_goal`` and ``/servo_controller/enable``).

Calls are re-sent while no reply comes: with Fast DDS a server whose response writer has not
yet matched the client's response reader (100 ms after the request) drops the reply, which
on a loaded machine happens after start-up or a restart (ros2/rmw_fastrtps#842). Every
service called here is safe to repeat; a repeated ``mh5_sim/randomize_scene`` draws again,
and its reply says what is in effect.
"""
import time

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import SetBool, Trigger

# A deadlock guard, not a performance limit: a loaded 2-core VM running three nodes and the
# simulator once took more than 10 s to answer a parameter call.
SERVICE_TIMEOUT_S = 30.0
# first wait for a reply before the request is sent again; it doubles with every resend
RESEND_AFTER_S = 2.0


class LoopClient(Node):
    """Spin-until waits and service calls; ``check()`` runs while waiting (e.g. node liveness)."""

    def __init__(self, name, check=None, **kwargs):
        super().__init__(name, **kwargs)
        self._check = check
        self.capture_client = self.create_client(Trigger, 'pose_estimator/capture_goal')
        self.enable_client = self.create_client(SetBool, 'servo_controller/enable')
        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)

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

    def call(self, client, request, timeout=SERVICE_TIMEOUT_S, resend_after=RESEND_AFTER_S):
        """Call a service and return its response, re-sending while none comes (see above).

        TimeoutError if the service is not there or no reply comes within ``timeout``.
        """
        deadline = time.monotonic() + timeout
        self.spin_until(client.service_is_ready, timeout, f'service {client.srv_name}')
        while True:
            future = client.call_async(request)
            wait = min(resend_after, deadline - time.monotonic())
            try:
                self.spin_until(future.done, max(wait, 0.0), f'a reply from {client.srv_name}')
                return future.result()
            except TimeoutError:
                client.remove_pending_request(future)
                if time.monotonic() >= deadline:
                    raise TimeoutError(f'timed out after {timeout:g} s waiting for a reply '
                                       f'from {client.srv_name}') from None
            self.get_logger().warning(f'no reply from {client.srv_name} in {resend_after:g} s: '
                                      'sending the request again')
            resend_after *= 2

    def set_enabled(self, on):
        """Enable or disable the controller; RuntimeError if it refuses."""
        response = self.call(self.enable_client, SetBool.Request(data=on))
        if not response.success:
            raise RuntimeError(f'servo_controller refused enable={on}: {response.message}')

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

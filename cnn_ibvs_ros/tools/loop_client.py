"""A node that drives the servo loop from outside, as a task stack would.

Shared by ``cnn_ibvs demo`` and ``cnn_ibvs bench-loop``: its own executor, blocking waits
with a deadline, service calls, and the two calls a stack makes on the loop
(``/pose_estimator/capture_goal`` and ``/servo_controller/enable``).
"""
import time

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import SetBool, Trigger

# A deadlock guard, not a performance limit: a loaded 2-core VM running three nodes and the
# simulator once took more than 10 s to answer a parameter call.
SERVICE_TIMEOUT_S = 30.0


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

    def call(self, client, request, timeout=SERVICE_TIMEOUT_S):
        """Call a service and return its response (TimeoutError if none comes)."""
        self.spin_until(client.service_is_ready, timeout, f'service {client.srv_name}')
        future = client.call_async(request)
        self.spin_until(future.done, timeout, f'a reply from {client.srv_name}')
        return future.result()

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

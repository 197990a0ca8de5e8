"""LoopClient's service calls: a reply the middleware drops is asked for again."""
import threading
import time

import pytest
import rclpy
from std_srvs.srv import Trigger

from cnn_ibvs_ros.tools.loop_client import LoopClient


class DroppingServer:
    """A Trigger server, served by hand on its own thread, that drops its first ``drop`` requests
    (as Fast DDS drops a reply whose reader it has not matched yet)."""

    def __init__(self, context, drop):
        self.node = rclpy.create_node('dropping_server', context=context)
        self.service = self.node.create_service(Trigger, 'pose_estimator/capture_goal',
                                                lambda request, response: response)
        self.drop, self.requests = drop, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self):
        while not self._stop.is_set():
            with self.service.handle:
                taken = self.service.handle.service_take_request(Trigger.Request)
            if taken is None or taken[1] is None:
                time.sleep(0.005)
                continue
            self.requests += 1
            if self.requests > self.drop:
                self.service.send_response(
                    Trigger.Response(success=True, message=f'request {self.requests}'), taken[1])

    def close(self):
        self._stop.set()
        self._thread.join()
        self.node.destroy_node()


@pytest.fixture
def client(ros_context):
    node = LoopClient('probe', context=ros_context)
    yield node
    node.destroy_node()


@pytest.mark.parametrize('drop', [1, 2])
def test_a_dropped_reply_is_requested_again(ros_context, client, drop):
    server = DroppingServer(ros_context, drop)
    try:
        reply = client.call(client.capture_client, Trigger.Request(), timeout=10.0,
                            resend_after=0.2)
    finally:
        server.close()
    assert reply.success and server.requests == drop + 1
    assert reply.message == f'request {drop + 1}'


def test_a_server_that_never_replies_times_out_at_the_deadline(ros_context, client):
    server = DroppingServer(ros_context, drop=1000)
    start = time.monotonic()
    try:
        with pytest.raises(TimeoutError, match='a reply from /?pose_estimator/capture_goal'):
            client.call(client.capture_client, Trigger.Request(), timeout=1.5, resend_after=0.2)
    finally:
        server.close()
    assert time.monotonic() - start >= 1.5
    assert server.requests >= 2           # re-sent at 0.2 s (and 0.6, 1.4 s), then given up

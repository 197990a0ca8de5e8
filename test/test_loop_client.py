"""LoopClient's service calls: a reply the middleware drops is asked for again, except where the
copy could clear a fault (enable=true)."""
import threading
import time

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_srvs.srv import SetBool, Trigger

from cnn_ibvs_ros.tools.loop_client import LoopClient


class DroppingServer:
    """A server, served by hand on its own thread, that drops the replies to its first ``drop``
    requests (as Fast DDS drops a reply whose reader it has not matched yet); with ``status``,
    it also publishes those controller diagnostics every 0.1 s."""

    def __init__(self, context, drop, srv_type=Trigger, name='pose_estimator/capture_goal',
                 status=None):
        self.node = rclpy.create_node('servo_controller', context=context)
        self.srv_type = srv_type
        self.service = self.node.create_service(srv_type, name, lambda request, reply: reply)
        self.diagnostics = self.node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.drop, self.status, self.requests = drop, status, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _publish_status(self):
        values = [KeyValue(key=k, value=v) for k, v in self.status.items()]
        self.diagnostics.publish(DiagnosticArray(status=[DiagnosticStatus(
            name='/servo_controller: servo', values=values)]))

    def _serve(self):
        last_status = 0.0
        while not self._stop.is_set():
            if self.status is not None and time.monotonic() - last_status > 0.1:
                self._publish_status()
                last_status = time.monotonic()
            with self.service.handle:
                taken = self.service.handle.service_take_request(self.srv_type.Request)
            if taken is None or taken[1] is None:
                time.sleep(0.005)
                continue
            self.requests += 1
            if self.requests > self.drop:
                self.service.send_response(
                    self.srv_type.Response(success=True, message=f'request {self.requests}'),
                    taken[1])

    def close(self):
        self._stop.set()
        self._thread.join()
        self.node.destroy_node()


def _loop_client(context):
    return LoopClient('probe', context=context)


def _latency_probe(context):
    from cnn_ibvs_ros.tools.bench_loop import LatencyProbe
    return LatencyProbe(context=context)


def _fault_driver(context):
    from cnn_ibvs_ros.tools.faults import FaultDriver
    return FaultDriver(context=context)


# the tools' own clients too: each reads /diagnostics through LoopClient's one subscription
@pytest.fixture(params=[_loop_client, _latency_probe, _fault_driver])
def client(ros_context, request):
    node = request.param(ros_context)
    yield node
    node.destroy_node()


@pytest.fixture
def serve(ros_context):
    servers = []

    def start(*args, **kwargs):
        servers.append(DroppingServer(ros_context, *args, **kwargs))
        return servers[-1]
    yield start
    for server in servers:
        server.close()


@pytest.mark.parametrize('drop', [1, 2])
def test_a_dropped_reply_is_requested_again(client, serve, drop):
    server = serve(drop)
    reply = client.call(client.capture_client, Trigger.Request(), timeout=10.0,
                        resend_after=0.2)
    assert reply.success and server.requests == drop + 1
    assert reply.message == f'request {drop + 1}'


def test_a_server_that_never_replies_times_out_at_the_deadline(client, serve):
    server = serve(drop=1000)
    start = time.monotonic()
    with pytest.raises(TimeoutError, match='a reply from /?pose_estimator/capture_goal'):
        client.call(client.capture_client, Trigger.Request(), timeout=1.5, resend_after=0.2)
    assert time.monotonic() - start >= 1.5
    assert server.requests >= 2           # re-sent at 0.2 s (and 0.6, 1.4 s), then given up


def _enable_server(serve, status, drop=1):
    return serve(drop, SetBool, 'servo_controller/enable', status)


def test_enable_is_sent_again_while_the_controller_still_reports_itself_disabled(client, serve):
    server = _enable_server(serve, {'enabled': 'False', 'state': 'disabled'})
    client.set_enabled(True)
    assert server.requests == 2


def test_an_enable_that_took_effect_is_not_sent_again(client, serve):
    server = _enable_server(serve, {'enabled': 'True', 'state': 'servoing'})
    client.set_enabled(True)
    assert server.requests == 1


def test_an_enable_is_never_sent_again_once_the_controller_reports_a_fault(client, serve):
    """Its first copy may have cleared an old fault and a new one latched since: a second copy
    would clear that one too. The call times out instead."""
    server = _enable_server(serve, {'enabled': 'True', 'state': 'fault'})
    with pytest.raises(TimeoutError, match='servo_controller/enable'):
        client.set_enabled(True, timeout=4.5)
    assert server.requests == 1


def test_disable_is_always_sent_again(client, serve):
    server = _enable_server(serve, {'enabled': 'True', 'state': 'fault'})
    client.set_enabled(False)
    assert server.requests == 2

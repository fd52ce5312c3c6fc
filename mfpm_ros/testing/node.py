"""mfpm_node as a separate process under test, and this process's endpoints to it."""
from __future__ import annotations

import contextlib
import signal
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mfpm_ros.ros.processes import node_command
from mfpm_ros.testing.ros import RosEndpoint, RosProcess, wait_until

# Model import + load on 2 busy cores takes a while; discovery a few seconds more. Bounds a
# broken start only.
NODE_START_TIMEOUT_S = 180.0
# One fit is tens of ms; this only bounds a broken node's test, it is not a performance limit.
OUTPUT_TIMEOUT_S = 60.0
OUTPUTS = ("joints", "smpl", "markers")


def stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def diagnostic_values(msg) -> dict[str, str]:
    return {kv.key: kv.value for status in msg.status for kv in status.values}


class NodeHandle:
    """One mfpm_node process on the endpoint's domain.

    Collects the node's /diagnostics here, and with `collect_outputs` also ~/joints, ~/smpl and
    ~/markers (raw: a mesh MarkerArray takes ~0.1 s to decode in Python, which would make this
    process, not the node, the bottleneck; `markers` decodes on demand). With `input_type`
    a publisher on the node's `keypoints` topic too (`publish`).
    """

    def __init__(self, endpoint: RosEndpoint, parameters: dict[str, Any], *, namespace: str = "",
                 ros_args: Sequence[str] = (), input_type: str | None = None,
                 collect_outputs: bool = False, cwd: Path | None = None) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self.endpoint, self.namespace = endpoint, namespace
        self.parameters = dict(parameters)
        self.fqn = f"{namespace}/mfpm"
        self.input_topic = f"{namespace}/keypoints"
        self.diagnostics_topic = f"{namespace}/diagnostics"
        self.started_at = time.time()
        self.process = RosProcess(node_command(parameters, namespace=namespace, ros_args=ros_args),
                                  endpoint.domain_id, cwd=cwd, name=f"mfpm_node{namespace.replace('/', '_')}")
        node = endpoint.node
        self._entities: list = []
        self.diagnostics: list = []
        self._entities.append(node.create_subscription(DiagnosticArray, self.diagnostics_topic,
                                                       self.diagnostics.append, 100))
        self.joints: list = []
        self.smpl: list = []
        self.markers_raw: list = []
        self._decoded: list = []
        if collect_outputs:
            from geometry_msgs.msg import PoseArray
            from std_msgs.msg import Float32MultiArray
            from visualization_msgs.msg import MarkerArray

            for name, msg_type, received, raw in (("joints", PoseArray, self.joints, False),
                                                  ("smpl", Float32MultiArray, self.smpl, False),
                                                  ("markers", MarkerArray, self.markers_raw, True)):
                self._entities.append(node.create_subscription(
                    msg_type, f"{self.fqn}/{name}", received.append, 1000, raw=raw))
        self.publisher = None
        if input_type is not None:
            from msg_adapters.inputs import message_class

            # Deep enough that a fast burst is never overwritten before DDS delivers it.
            self.publisher = node.create_publisher(message_class(input_type), self.input_topic, 20000)
            self._entities.append(self.publisher)
        self.input_type = input_type
        self._collect_outputs = collect_outputs
        # Counters at the last check_frames: what a later play is compared with.
        self.baseline = {"frames_in": 0, "dropped": 0, "rejected": 0}

    # -- start, stop ---------------------------------------------------------------------------

    def wait_ready(self, probe=None, timeout_s: float = NODE_START_TIMEOUT_S) -> None:
        """Until the node has loaded its model and subscribes to its input, and its /diagnostics
        reach this process. With `probe` (a keypoint message) also until that frame comes back
        on every collected output: the graph can list an endpoint before DDS has matched it, and
        a reliable sample sent before the match is lost for a volatile reader."""
        deadline = time.monotonic() + timeout_s
        node = self.endpoint.node

        def remaining() -> float:
            return max(1.0, deadline - time.monotonic())

        def started() -> bool:
            self.process.check()
            return node.count_publishers(f"{self.fqn}/joints") > 0 and self._node_subscribes()
        self._wait(started, remaining(), f"{self.fqn} to load its model and subscribe to "
                                         f"{self.input_topic}")
        if self.publisher is not None:
            self.endpoint.wait_for_subscribers(self.publisher, timeout_s=remaining())
        wait_until(lambda: self._entities[0].get_publisher_count() > 0, remaining(),
                   f"{self.diagnostics_topic} to connect")
        if probe is not None:
            def probe_answered() -> bool:
                self.clear()
                self.publish(probe)
                try:
                    self._wait(lambda: self.joints and self.smpl and self.markers_raw, 3.0, "probe")
                except TimeoutError:
                    return False
                return True
            self._wait(probe_answered, remaining(), f"a probe frame through {self.fqn}", poll_s=0.0)
        self._wait(lambda: self.diagnostics, remaining(), f"a report on {self.diagnostics_topic}")
        self.clear()

    def _node_subscribes(self) -> bool:
        """The node's own subscription to its input is in the graph."""
        infos = self.endpoint.node.get_subscriptions_info_by_topic(self.input_topic)
        return any(info.node_name == "mfpm" and info.node_namespace == (self.namespace or "/")
                   for info in infos)

    def _wait(self, predicate, timeout_s: float, what: str, poll_s: float = 0.02):
        """wait_until, failing at once (with the node's log) when the node has died."""
        def check():
            self.process.check()
            return predicate()
        return wait_until(check, timeout_s, what, poll_s=poll_s)

    def stop(self, sig: int = signal.SIGINT) -> int:
        """Stops the node (SIGINT: its clean shutdown) and removes this process's endpoints."""
        code = self.process.stop(sig)
        self.stopped_at = time.time()
        self.close_endpoints()
        return code

    def close_endpoints(self) -> None:
        node = self.endpoint.node
        for entity in self._entities:
            with contextlib.suppress(Exception):
                (node.destroy_publisher if entity is self.publisher else node.destroy_subscription)(entity)
        self._entities.clear()

    def log(self, tail: int = 6000) -> str:
        return self.process.output()[-tail:]

    def stacks(self) -> str:
        """The node's log tail after asking it for every thread's stack (SIGUSR1)."""
        if self.process.running():
            self.process.process.send_signal(signal.SIGUSR1)
            time.sleep(1.0)
        return self.log()

    # -- inputs and outputs --------------------------------------------------------------------

    def publish(self, msg) -> None:
        self.publisher.publish(msg)

    def clear(self) -> None:
        for received in (self.joints, self.markers_raw, self.smpl, self.diagnostics, self._decoded):
            received.clear()

    @property
    def markers(self) -> list:
        """The MarkerArrays received so far (decoded once each)."""
        from rclpy.serialization import deserialize_message
        from visualization_msgs.msg import MarkerArray

        while len(self._decoded) < len(self.markers_raw):
            self._decoded.append(deserialize_message(self.markers_raw[len(self._decoded)], MarkerArray))
        return list(self._decoded)

    def last_markers(self, count: int) -> list:
        """The newest `count` MarkerArrays, decoding only those."""
        from rclpy.serialization import deserialize_message
        from visualization_msgs.msg import MarkerArray

        return [deserialize_message(raw, MarkerArray) for raw in self.markers_raw[-count:]]

    def wait_outputs(self, count: int, timeout_s: float = OUTPUT_TIMEOUT_S, *,
                     markers: bool = True) -> None:
        """`count` frames came back on each output topic (joints, smpl and, unless markers is
        False, markers: their history is short on purpose, see node.MARKER_DEPTH, so a long
        burst of mesh markers may lose some to a slow subscriber)."""
        def done() -> bool:
            return min(len(self.joints), len(self.smpl),
                       len(self.markers_raw) if markers else count) >= count
        try:
            self._wait(done, timeout_s, f"{count} outputs from {self.fqn}")
        except TimeoutError as error:
            raise TimeoutError(f"{error} (joints {len(self.joints)}, smpl {len(self.smpl)}, "
                               f"markers {len(self.markers_raw)}); the node's threads:\n"
                               f"{self.stacks()}") from None

    # -- diagnostics ---------------------------------------------------------------------------

    def latest_diagnostics(self, after_ns: int = 0) -> dict[str, str]:
        """KeyValues of the newest /diagnostics message stamped after `after_ns`."""
        for msg in reversed(self.diagnostics):
            if stamp_ns(msg.header) > after_ns:
                return diagnostic_values(msg)
        return {}

    def wait_diagnostics(self, predicate=lambda values: True, timeout_s: float = 30.0,
                         what: str = "diagnostics") -> dict[str, str]:
        """Waits for a /diagnostics report that satisfies predicate(values)."""
        def check():
            values = self.latest_diagnostics()
            return values if values and predicate(values) else None
        return self._wait(check, timeout_s, what, poll_s=0.1)

    def counts(self) -> dict[str, int]:
        """The node's frame counters in its newest report, since the last `check_frames`."""
        values = self.latest_diagnostics()
        return {key: int(values.get(key, 0)) - base for key, base in self.baseline.items()}

    # -- parameter services (rcl_interfaces/srv/*Parameters*, as `ros2 param` uses them) -------

    def _call(self, service_type, service: str, request, timeout_s: float = 30.0):
        node = self.endpoint.node
        client = node.create_client(service_type, f"{self.fqn}/{service}")
        try:
            self._wait(client.service_is_ready, timeout_s, f"service {self.fqn}/{service}")
            future = client.call_async(request)
            self._wait(future.done, timeout_s, f"reply from {self.fqn}/{service}")
            return future.result()
        finally:
            node.destroy_client(client)

    @staticmethod
    def _parameter_msgs(values: dict) -> list:
        from rclpy.parameter import Parameter

        return [Parameter(name, value=value).to_parameter_msg() for name, value in values.items()]

    def set_parameters(self, **values) -> list:
        """One SetParametersResult per value, in order (each applied on its own)."""
        from rcl_interfaces.srv import SetParameters

        request = SetParameters.Request(parameters=self._parameter_msgs(values))
        return list(self._call(SetParameters, "set_parameters", request).results)

    def set_parameters_atomically(self, **values):
        """One SetParametersResult for all values: taken together or not at all."""
        from rcl_interfaces.srv import SetParametersAtomically

        request = SetParametersAtomically.Request(parameters=self._parameter_msgs(values))
        return self._call(SetParametersAtomically, "set_parameters_atomically", request).result

    def get_parameters(self, *names: str) -> dict:
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        reply = self._call(GetParameters, "get_parameters", GetParameters.Request(names=list(names)))
        return {name: parameter_value_to_python(value) for name, value in zip(names, reply.values)}


@contextlib.contextmanager
def started_nodes(endpoint: RosEndpoint, specs: dict, probes: dict | None = None):
    """Starts several mfpm_node processes together (their model loads overlap), waits until each
    is ready (with `probes[key]`, a keypoint message, sent through it), and stops them all at the
    end, printing the log of any that failed. specs: key -> NodeHandle keyword arguments."""
    started: dict[str, NodeHandle] = {}
    try:
        for key, spec in specs.items():
            started[key] = NodeHandle(endpoint, **spec)
        for key, node in started.items():
            node.wait_ready(probe=(probes or {}).get(key))
        yield started
    finally:
        for node in started.values():
            code = node.stop()
            output = node.process.output()
            if code != 0 or "Traceback" in output:
                print(f"--- {node.fqn} exited {code}:\n{output[-4000:]}")

"""Helpers for the node's topic-level tests (test_node.py, test_node_abuse.py): starting
mfpm_node as a separate process, building keypoint messages from a synthetic sequence, talking
to the node's parameter services and reading its outputs. Real rclpy and DDS throughout."""
from __future__ import annotations

import contextlib
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ros_harness import PYTHON, RosProcess, TestNode, wait_until

# Model import + load on 2 busy cores takes a while; discovery a few seconds more.
NODE_START_TIMEOUT_S = 180.0
# One fit is tens of ms; this only bounds a broken node's test, it is not a performance limit.
OUTPUT_TIMEOUT_S = 60.0

# The synthetic camera (mfpm_ros.bench.synth.SceneConfig): 1280x720, f = 900 px, principal point at
# the centre, so the node's own parameters describe it exactly (no CameraInfo needed).
CAMERA_PARAMETERS = {"focal_length_px": 900.0, "image_width": 1280, "image_height": 720}


def node_command(namespace: str, parameters: dict, extra: Sequence[str] = ()) -> list[str]:
    """mfpm_node in `namespace`, its /diagnostics remapped into the namespace so several test
    nodes on one domain never mix their counters."""
    command = [PYTHON, "-m", "mfpm_ros.ros.node", *extra, "--ros-args"]
    if namespace:   # "" = the root namespace (/mfpm, /diagnostics)
        command += ["-r", f"__ns:={namespace}", "-r", f"/diagnostics:={namespace}/diagnostics"]
    for name, value in parameters.items():
        command += ["-p", f"{name}:={_cli_value(value)}"]
    return command


def _cli_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value if value else "''"
    return repr(value)


@dataclass
class NodeUnderTest:
    """One mfpm_node process and this test process's endpoints to it."""

    process: RosProcess
    ros: TestNode
    namespace: str
    message_type: type

    def __post_init__(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from std_msgs.msg import Float32MultiArray
        from visualization_msgs.msg import MarkerArray

        ns = self.namespace
        self.fqn = f"{ns}/mfpm"
        self.joints = self.ros.collect(f"{self.fqn}/joints", PoseArray, qos=1000)
        # Raw: a mesh MarkerArray takes ~0.1 s to decode in Python, which would make this
        # process, not the node, the bottleneck; `markers` decodes on demand.
        self.markers_raw = self.ros.collect(f"{self.fqn}/markers", MarkerArray, qos=1000, raw=True)
        self._decoded: list = []
        self.smpl = self.ros.collect(f"{self.fqn}/smpl", Float32MultiArray, qos=1000)
        self.diagnostics_topic = f"{ns}/diagnostics"
        self.diagnostics = self.ros.collect(self.diagnostics_topic, DiagnosticArray, qos=100)
        # Deep enough that a fast burst is never overwritten before DDS delivers it.
        self.publisher = self.ros.publisher(f"{ns}/keypoints", self.message_type, qos=20000)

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

    def wait_ready(self) -> None:
        """The node has loaded its model (its publishers exist) and each side hears the other."""
        deadline = time.monotonic() + NODE_START_TIMEOUT_S

        def remaining() -> float:
            return max(1.0, deadline - time.monotonic())

        def started() -> bool:
            self.process.assert_running()
            return self.ros.node.count_publishers(f"{self.fqn}/joints") > 0
        wait_until(started, remaining(), f"{self.fqn} to start")
        self.ros.wait_for_subscribers(self.publisher, timeout_s=remaining())
        topics = [f"{self.fqn}/{name}" for name in ("joints", "markers", "smpl")]
        for topic in topics + [self.diagnostics_topic]:
            wait_until(lambda: self.ros.node.count_subscribers(topic) > 0
                       and self.ros.node.count_publishers(topic) > 0,
                       remaining(), f"{topic} to connect")
        # The graph can list an endpoint before DDS has matched it (and a reliable sample sent
        # before the match is lost for a volatile reader), so prove every path end to end: a
        # probe frame must come back on all three outputs, and a diagnostics report arrive.
        def probe_answered() -> bool:
            self.clear()
            self.publish(self.probe_message())
            try:
                wait_until(lambda: self.joints and self.smpl and self.markers_raw, 3.0, "probe")
            except TimeoutError:
                self.process.assert_running()
                return False
            return True
        wait_until(probe_answered, remaining(), f"a probe frame through {self.fqn}", poll_s=0.0)
        wait_until(lambda: self.diagnostics, remaining(), f"a report on {self.diagnostics_topic}")
        self.clear()

    def probe_message(self):
        """One fittable frame (pose_array: stamped 1 ns, long before any test's stamps)."""
        keypoints = sequence().frames[0].keypoints
        if self.message_type.__name__ == "PoseArray":
            return pose_array_message(keypoints, 1, "probe")
        return float32_message(keypoints)

    def publish(self, msg) -> None:
        self.publisher.publish(msg)

    def wait_outputs(self, count: int, timeout_s: float = OUTPUT_TIMEOUT_S, *,
                     markers: bool = True) -> None:
        """`count` frames came back on each output topic (joints, smpl and, unless markers is
        False, markers: their history is short on purpose, see node.MARKER_DEPTH, so a long
        burst of mesh markers may lose some to a slow subscriber)."""
        def done() -> bool:
            self.process.assert_running()
            return min(len(self.joints), len(self.smpl),
                       len(self.markers_raw) if markers else count) >= count
        try:
            wait_until(done, timeout_s, f"{count} outputs from {self.fqn}")
        except TimeoutError as error:
            raise TimeoutError(f"{error} (joints {len(self.joints)}, smpl {len(self.smpl)}, "
                               f"markers {len(self.markers_raw)}); the node's threads:\n"
                               f"{self.stacks()}") from None

    def stacks(self) -> str:
        """The node's log tail after asking it for every thread's stack (SIGUSR1)."""
        import signal

        if self.process.running():
            self.process.process.send_signal(signal.SIGUSR1)
            time.sleep(1.0)
        return self.process.output()[-6000:]

    def clear(self) -> None:
        for received in (self.joints, self.markers_raw, self.smpl, self.diagnostics, self._decoded):
            received.clear()

    def latest_diagnostics(self, after_ns: int = 0) -> dict[str, str]:
        """KeyValues of the newest /diagnostics message stamped after `after_ns`."""
        for msg in reversed(self.diagnostics):
            if stamp_ns(msg.header) > after_ns:
                return {kv.key: kv.value for status in msg.status for kv in status.values}
        return {}

    def wait_diagnostics(self, predicate, timeout_s: float = 30.0, what: str = "diagnostics"
                         ) -> dict[str, str]:
        """Waits for a /diagnostics report that satisfies predicate(values)."""
        def check():
            self.process.assert_running()
            values = self.latest_diagnostics()
            return values if values and predicate(values) else None
        return wait_until(check, timeout_s, what, poll_s=0.1)

    def set_parameters(self, **values) -> list:
        return set_parameters(self.ros, self.fqn, values)

    def get_parameters(self, *names: str) -> dict:
        return get_parameters(self.ros, self.fqn, names)


# ----------------------------------------------------------------------------------------------
# Parameter services (rcl_interfaces/srv/SetParameters, GetParameters), as `ros2 param` uses them.

def _call(ros: TestNode, service_type, name: str, request, timeout_s: float = 30.0):
    client = ros.node.create_client(service_type, name)
    try:
        wait_until(client.service_is_ready, timeout_s, f"service {name}")
        future = client.call_async(request)
        wait_until(future.done, timeout_s, f"reply from {name}")
        return future.result()
    finally:
        ros.node.destroy_client(client)


def set_parameters(ros: TestNode, node_fqn: str, values: dict) -> list:
    """One SetParametersResult per value, in order."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    request = SetParameters.Request(
        parameters=[Parameter(name, value=value).to_parameter_msg() for name, value in values.items()])
    return list(_call(ros, SetParameters, f"{node_fqn}/set_parameters", request).results)


def get_parameters(ros: TestNode, node_fqn: str, names: Sequence[str]) -> dict:
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python

    reply = _call(ros, GetParameters, f"{node_fqn}/get_parameters",
                  GetParameters.Request(names=list(names)))
    return {name: parameter_value_to_python(value) for name, value in zip(names, reply.values)}


# ----------------------------------------------------------------------------------------------
# Inputs

@lru_cache(maxsize=None)
def sequence(people: int = 1, seconds: float = 2.0, rate_hz: float = 30.0, layout: str = "body25",
             name: str = "Chatting", view_deg: float = 20.0, start_ns: int = 1_000_000_000_000):
    """A synthetic sequence from the real (shipped open) model with exact keypoints: the fitter
    is told the true camera, so its 3D joints can be compared with the generating truth."""
    from mfpm_ros.bench.synth import CorruptionConfig, SynthConfig, make_sequence

    config = SynthConfig(corruption=CorruptionConfig(enabled=False))
    return make_sequence(name, people=people, seconds=seconds, rate_hz=rate_hz, layout=layout,
                         seed=3, setting="same-model", view_deg=view_deg, start_ns=start_ns,
                         config=config)


def float32_message(keypoints: np.ndarray, labels=("person", "keypoint", "channel")):
    """std_msgs/Float32MultiArray from (P, K, 3) keypoints (msg_adapters.encoders), with the
    dims relabelled when a test wants wrong labels."""
    from msg_adapters.encoders import keypoint_message

    msg = keypoint_message("float32_multiarray", keypoints, 0)
    for dim, label in zip(msg.layout.dim, labels):
        dim.label = label
    return msg


def pose_array_message(keypoints: np.ndarray, stamp: int, frame_id: str):
    """geometry_msgs/PoseArray: P*K poses person-major, position = (x px, y px, confidence)."""
    from msg_adapters.encoders import keypoint_message

    return keypoint_message("pose_array", keypoints, stamp, frame_id=frame_id)


def malformed_float32_messages() -> dict[str, object]:
    """One Float32MultiArray per way a detector's message can be broken."""
    from std_msgs.msg import Float32MultiArray, MultiArrayDimension

    good = sequence().frames[0].keypoints
    two_dims = float32_message(good)
    two_dims.layout.dim = two_dims.layout.dim[:2]
    wrong_k = float32_message(np.zeros((1, 20, 3)) + 100.0)       # 20 keypoints: no layout
    short = float32_message(good)
    short.data = short.data[:-7]                                   # fewer values than layout.dim
    transposed = float32_message(np.transpose(good, (1, 0, 2)), labels=("keypoint", "person", "channel"))
    zero_dims = Float32MultiArray()
    zero_dims.layout.dim = [MultiArrayDimension(label="", size=0, stride=0) for _ in range(2)]
    return {
        "wrong layout.dim (2 dims)": two_dims,
        "empty": Float32MultiArray(),
        "wrong K (20)": wrong_k,
        "data shorter than layout": short,
        "transposed labels": transposed,
        "4 channels": float32_message(np.ones((1, 25, 4))),
        "zero dims": zero_dims,
    }


def nan_float32_message():
    """Readable but all NaN: the adapter sanitises NaN to missing points, so this is a frame
    with nobody fittable (it is not rejected; the fit reports the person not fitted)."""
    return float32_message(np.full((1, 25, 3), np.nan))


# ----------------------------------------------------------------------------------------------
# Outputs

def stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def joints_array(msg) -> np.ndarray:
    """PoseArray -> (P, 25, 3) metres."""
    points = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses])
    return points.reshape(-1, 25, 3)


def marker_namespaces(msg) -> set[str]:
    return {m.ns for m in msg.markers}


def marker_ids(msg, ns: str = "joints") -> list[int]:
    return sorted(m.id for m in msg.markers if m.ns == ns)


def all_finite(msg) -> bool:
    """No NaN/inf anywhere in a PoseArray, MarkerArray or Float32MultiArray."""
    if hasattr(msg, "poses"):
        values = [v for p in msg.poses for v in (p.position.x, p.position.y, p.position.z,
                                                  p.orientation.x, p.orientation.y,
                                                  p.orientation.z, p.orientation.w)]
    elif hasattr(msg, "markers"):
        values = [v for m in msg.markers for p in m.points for v in (p.x, p.y, p.z)]
    else:
        values = list(msg.data)
    return bool(np.isfinite(np.asarray(values, dtype=np.float64)).all())


def process_rss_mb(pid: int) -> float:
    import psutil

    return psutil.Process(pid).memory_info().rss / 2**20


@contextlib.contextmanager
def started_nodes(ros: TestNode, domain_id: int, specs: dict):
    """Starts mfpm_node processes together (their model loads overlap) and waits until each is
    reachable; stops them all at the end and shows the log of any that failed.
    specs: key -> (namespace, input msg type, parameters, extra --ros-args)."""
    started = {}
    try:
        for key, (namespace, msg_type, parameters, ros_args) in specs.items():
            command = node_command(namespace, {**CAMERA_PARAMETERS, **parameters})
            # --params-file must follow --ros-args; -p values given after it win.
            at = command.index("--ros-args") + 1
            command[at:at] = ros_args
            started[key] = NodeUnderTest(RosProcess(command, domain_id), ros, namespace, msg_type)
        for node in started.values():
            node.wait_ready()
        yield started
    finally:
        for node in started.values():
            code = node.process.stop()
            output = node.process.output()
            if code != 0 or "Traceback" in output:
                print(f"--- {node.fqn} exited {code}:\n{output[-4000:]}")

"""mfpm_node: 2D keypoints in, 3D joints, SMPL parameters and body markers out.

A thin ROS 2 shell around `mfpm_ros.pipeline.Pipeline` (shared with the replay tool, so the two
can never disagree). Threads:
- the executor (main thread) runs the subscription, parameter and timer callbacks; they only
  hand things over and never wait for a fit;
- one worker thread owns the Pipeline: it alone converts, fits, applies parameter changes and
  camera intrinsics (always between two frames, never during a fit) and publishes.

Topics (relative, so namespaces and remapping work): subscribes `keypoints` (type from
`input_type`) and `camera_info`; publishes `~/markers`, `~/joints`, `~/smpl` and `/diagnostics`.
Exit status: 0 after SIGINT/SIGTERM, 1 when the body model cannot be loaded, 2 for an invalid
parameter value (an input_type whose message package is not installed included) or unusable
--ros-args; each failure is one error line. `kill -USR1 <pid>` prints every thread's stack.
With Fast DDS (the default RMW) and no DDS configuration of the user's, the node's participant
gets a larger shared-memory segment so mesh markers do not delay ~/joints (_FASTDDS_PROFILE).
"""
from __future__ import annotations

import dataclasses
import faulthandler
import functools
import math
import os
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import rclpy
import rclpy.logging
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Float32MultiArray
from visualization_msgs.msg import MarkerArray

from msg_adapters.inputs import INPUT_TYPES, AdapterError, message_class
from mfpm_ros.safe_pickle import ModelFileError
# mfpm_ros.pipeline (torch, the model code: ~3 s to import) is imported only once main() has
# installed its signal handlers, so even a Ctrl-C right after start exits cleanly.

RCLError = _rclpy.RCLError       # what rcl raises for unusable --ros-args
NODE_NAME = "mfpm"
QOS_CHOICES = ("reliable", "best_effort")
DROP_POLICIES = ("latest", "none")

# Depth of a best-effort keypoint subscription's DDS history. The callback only enqueues, so
# the history empties as fast as the executor runs; the depth only has to absorb a burst while
# the executor is busy. (A reliable subscription keeps all, see MfpmNode.__init__.)
INPUT_DEPTH = 1000
# Outputs: enough history that a burst (a replay at full speed) reaches a reliable subscriber
# whole; markers carry a mesh (~1 MB) and only the newest matters to a viewer, so fewer.
OUTPUT_DEPTH = 100
MARKER_DEPTH = 10
# With drop_policy none every frame waits for its fit; this bound only keeps a runaway producer
# from exhausting memory (about 100 MB of keypoint messages), beyond it the oldest are dropped
# and counted like any other drop.
NONE_POLICY_LIMIT = 100_000
DRAIN_MAX = 1000            # most extra messages one subscription callback takes at once
WARN_EVERY_S = 2.0          # rate limit of the per-message warnings
DIAGNOSTICS_PERIOD_S = 1.0
WORKER_POLL_S = 0.05        # the worker's longest sleep: bounds how late a shutdown is noticed


# ----------------------------------------------------------------------------------------------
# Parameters, declared up front. Processing parameters take their defaults from PipelineSettings
# so the node, the replay tool and config/mfpm.yaml cannot drift apart.

def _float_range(low: float, high: float) -> dict:
    return {"floating_point_range": [FloatingPointRange(from_value=low, to_value=high, step=0.0)]}


def _int_range(low: int, high: int) -> dict:
    return {"integer_range": [IntegerRange(from_value=low, to_value=high, step=1)]}


@dataclass(frozen=True)
class ParameterSpec:
    name: str
    default: Any
    description: str
    read_only: bool = False
    constraints: str = ""
    extra: dict = dataclasses.field(default_factory=dict)

    def descriptor(self) -> ParameterDescriptor:
        return ParameterDescriptor(name=self.name, description=self.description,
                                   read_only=self.read_only,
                                   additional_constraints=self.constraints, **self.extra)


@functools.cache
def parameter_specs() -> tuple[ParameterSpec, ...]:
    """Every parameter of the node, in declaration (and config/mfpm.yaml) order."""
    from mfpm_ros.pipeline import DEVICE_CHOICES, LAYOUT_CHOICES, PipelineSettings

    defaults = PipelineSettings()
    return (
        # The subscription's type and QoS are fixed when it is created: read-only.
        ParameterSpec("input_type", defaults.input_type,
                      "message type on `keypoints`", read_only=True,
                      constraints="one of " + ", ".join(INPUT_TYPES)),
        ParameterSpec("keypoint_layout", defaults.keypoint_layout,
                      "keypoint order of float32_multiarray/pose_array inputs; auto = from the "
                      "count",
                      constraints="one of " + ", ".join(LAYOUT_CHOICES)),
        ParameterSpec("model_path", defaults.model_path,
                      "body model file (.npz/.pkl SMPL); empty = the shipped open model",
                      constraints="empty or an existing readable file"),
        ParameterSpec("gmm_path", defaults.gmm_path,
                      "SMPLify pose prior (gmm_08.pkl); empty = the built-in prior",
                      constraints="empty or an existing readable file"),
        ParameterSpec("focal_length_px", defaults.focal_length_px,
                      "focal length in pixels, used until a CameraInfo arrives",
                      extra=_float_range(1.0, 1.0e6)),
        ParameterSpec("image_width", defaults.image_width,
                      "image width in pixels until a CameraInfo arrives (principal point at the "
                      "centre)",
                      extra=_int_range(1, 100_000)),
        ParameterSpec("image_height", defaults.image_height,
                      "image height in pixels until a CameraInfo arrives",
                      extra=_int_range(1, 100_000)),
        ParameterSpec("camera_frame", defaults.camera_frame,
                      "frame id of the outputs for inputs without a header (float32_multiarray)"),
        ParameterSpec("use_head_term", defaults.use_head_term,
                      "MFPM head term (nose, eyes, ears)"),
        ParameterSpec("use_orientation_term", defaults.use_orientation_term,
                      "MFPM orientation term and front/back flip test"),
        ParameterSpec("publish_mesh", defaults.publish_mesh,
                      "publish the fitted mesh in the `mesh` marker namespace"),
        ParameterSpec("mesh_rate_hz", defaults.mesh_rate_hz,
                      "highest mesh rate (input stamp time); 0 = no mesh",
                      extra=_float_range(0.0, 1000.0)),
        ParameterSpec("marker_lifetime_s", defaults.marker_lifetime_s,
                      "marker lifetime so stale bodies disappear; 0 = forever",
                      extra=_float_range(0.0, 3600.0)),
        ParameterSpec("max_people", defaults.max_people,
                      "most people fitted per frame (the most confident are kept)",
                      extra=_int_range(1, 100)),
        ParameterSpec("input_qos", "reliable",
                      "reliability of the keypoint subscription", read_only=True,
                      constraints="one of " + ", ".join(QOS_CHOICES)),
        ParameterSpec("drop_policy", "latest",
                      "latest: fit the newest frame and count the skipped ones; none: fit every "
                      "frame in order (replay, tests)",
                      constraints="one of " + ", ".join(DROP_POLICIES)),
        ParameterSpec("device", defaults.device,
                      "torch device of the optimiser",
                      constraints="one of " + ", ".join(DEVICE_CHOICES)),
    )


def _spec(name: str) -> ParameterSpec | None:
    return next((spec for spec in parameter_specs() if spec.name == name), None)


def _settings_fields() -> tuple[str, ...]:
    """The parameters that are processing settings (PipelineSettings' fields)."""
    from mfpm_ros.pipeline import PipelineSettings

    return tuple(f.name for f in dataclasses.fields(PipelineSettings))


def check_value(name: str, value: Any) -> str:
    """Why `value` is not acceptable for parameter `name` ('' when it is). Covers what the
    descriptors' ranges cannot say; PipelineSettings.validate() covers the rest."""
    from mfpm_ros.body_model import OPEN_MODEL
    from mfpm_ros.pipeline import DEVICE_CHOICES, LAYOUT_CHOICES

    if name == "input_type":
        if value not in INPUT_TYPES:
            return f"input_type '{value}' is not one of {', '.join(INPUT_TYPES)}"
        try:
            message_class(value)   # imports the third-party package only when it is selected
        except AdapterError as error:
            return str(error)
    elif name == "keypoint_layout" and value not in LAYOUT_CHOICES:
        return f"keypoint_layout '{value}' is not one of {', '.join(LAYOUT_CHOICES)}"
    elif name == "input_qos" and value not in QOS_CHOICES:
        return f"input_qos '{value}' is not one of {', '.join(QOS_CHOICES)}"
    elif name == "drop_policy" and value not in DROP_POLICIES:
        return f"drop_policy '{value}' is not one of {', '.join(DROP_POLICIES)}"
    elif name == "device":
        if value not in DEVICE_CHOICES:
            return f"device '{value}' is not one of {', '.join(DEVICE_CHOICES)}"
        if value == "cuda":
            import torch  # already loaded by the pipeline; imported here only for the check

            if not torch.cuda.is_available():
                return "device 'cuda' is not available here (torch.cuda.is_available() is False)"
    elif name in ("model_path", "gmm_path") and value and not (
            name == "model_path" and value == OPEN_MODEL):
        # Only cheap checks here (this runs in the executor); a file that exists but does not
        # load is caught when the worker applies it, and the previous model stays in use.
        path = os.path.expanduser(value)     # as the loaders do
        if not os.path.isfile(path):
            return f"{name} '{value}' is not an existing file"
        if not os.access(path, os.R_OK):
            return f"{name} '{value}' is not readable"
    elif isinstance(value, float) and not math.isfinite(value):
        return f"{name} must be finite (got {value})"
    return ""


# ----------------------------------------------------------------------------------------------

class FrameQueue:
    """Hands frames from the subscription callback to the worker.

    latest: one slot; a new frame replaces a waiting one (counted as dropped), so the worker
    always fits the newest frame. none: first in, first out, every frame kept (up to
    NONE_POLICY_LIMIT). The worker is also woken here for non-frame work (parameters, camera
    intrinsics, diagnostics) so it never sleeps on something that is due.
    """

    def __init__(self, policy: str) -> None:
        self.policy = policy
        self._items: deque = deque()
        self._dropped = 0
        self._closed = False
        self._condition = threading.Condition()

    def put(self, item) -> None:
        with self._condition:
            if self.policy == "latest":
                self._dropped += len(self._items)
                self._items.clear()
            elif len(self._items) >= NONE_POLICY_LIMIT:
                self._items.popleft()
                self._dropped += 1
            self._items.append(item)
            self._condition.notify()

    def set_policy(self, policy: str) -> None:
        with self._condition:
            self.policy = policy
            if policy == "latest":
                while len(self._items) > 1:   # switching to latest: only the newest still counts
                    self._items.popleft()
                    self._dropped += 1

    def wake(self) -> None:
        with self._condition:
            self._condition.notify()

    def get(self, timeout_s: float):
        """The next frame, or None after timeout_s / a wake-up / close."""
        with self._condition:
            if not self._items and not self._closed:
                self._condition.wait(timeout_s)
            return self._items.popleft() if self._items else None

    def take_dropped(self) -> int:
        with self._condition:
            dropped, self._dropped = self._dropped, 0
            return dropped

    def close(self) -> None:
        with self._condition:
            self._closed = True
            self._condition.notify_all()


class MfpmNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        # Validation is registered before the declarations, so a bad value given at start
        # (-p or --params-file) is refused by the same code as a later set_parameters.
        self.add_pre_set_parameters_callback(self._coerce_numbers)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.declare_parameters("", [(s.name, s.default, s.descriptor()) for s in parameter_specs()])

        self._lock = threading.Lock()          # guards the hand-over slots below
        self._pending_settings: PipelineSettings | None = None
        self._pending_camera_info = None
        self._diagnostics_due = False
        self._stopping = threading.Event()
        self._next_warning = 0.0               # monotonic time of the next allowed warning

        from mfpm_ros.pipeline import Pipeline

        settings = self._settings()
        self.pipeline = Pipeline(settings)     # loads the model: ModelFileError propagates
        self.get_logger().info(
            f"model '{self.pipeline.model_name}' loaded; input {settings.input_type} on "
            f"{self.resolve_topic_name('keypoints')}, drop_policy "
            f"{self.get_parameter('drop_policy').value}, device {settings.device}")

        self._queue = FrameQueue(self.get_parameter("drop_policy").value)
        self.add_post_set_parameters_callback(self._parameters_changed)

        self._markers_pub = self.create_publisher(MarkerArray, "~/markers", MARKER_DEPTH)
        self._joints_pub = self.create_publisher(PoseArray, "~/joints", OUTPUT_DEPTH)
        self._smpl_pub = self.create_publisher(Float32MultiArray, "~/smpl", OUTPUT_DEPTH)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", OUTPUT_DEPTH)

        if self.get_parameter("input_qos").value == "reliable":
            # KEEP_ALL: DDS itself never discards a frame we have not taken yet (a reliable
            # writer gets back-pressure instead), so drop_policy none loses nothing even when a
            # burst outruns the executor; which frames to skip is FrameQueue's decision alone.
            # History is not a QoS compatibility term, so any publisher still matches.
            input_qos = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                                   reliability=ReliabilityPolicy.RELIABLE)
        else:
            input_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=INPUT_DEPTH,
                                   reliability=ReliabilityPolicy.BEST_EFFORT)
        self._keypoints_subscription = self.create_subscription(
            message_class(settings.input_type), "keypoints", self._on_keypoints, input_qos)
        # Best effort matches both reliable and best-effort CameraInfo publishers; intrinsics
        # repeat with every image, so a lost one costs nothing.
        self.create_subscription(CameraInfo, "camera_info", self._on_camera_info,
                                 qos_profile_sensor_data)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._on_diagnostics_timer)

        self._worker = threading.Thread(target=self._work, name="mfpm_worker", daemon=True)
        self._worker.start()

    # -- parameters (executor thread) ----------------------------------------------------------

    def _settings(self, changes: dict | None = None) -> PipelineSettings:
        """PipelineSettings from the current parameter values, with `changes` on top."""
        from mfpm_ros.pipeline import PipelineSettings

        values = {}
        for name in _settings_fields():
            if changes and name in changes:
                values[name] = changes[name]
            elif self.has_parameter(name):
                values[name] = self.get_parameter(name).value
            # else: still being declared, PipelineSettings' default
        return PipelineSettings(**values)

    def _coerce_numbers(self, parameters: list[Parameter]) -> list[Parameter]:
        """`focal_length_px:=800` arrives as an integer; a float parameter accepts it rather
        than refusing it for its type."""
        coerced = []
        for parameter in parameters:
            spec = _spec(parameter.name)
            if (spec is not None and isinstance(spec.default, float)
                    and parameter.type_ == Parameter.Type.INTEGER):
                parameter = Parameter(parameter.name, Parameter.Type.DOUBLE, float(parameter.value))
            coerced.append(parameter)
        return coerced

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in parameters}
        for name, value in changes.items():
            reason = check_value(name, value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        try:
            self._settings(changes).validate()
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _parameters_changed(self, parameters: list[Parameter]) -> None:
        """Accepted changes wait for the worker, which applies them between two frames."""
        names = {p.name for p in parameters}
        if "drop_policy" in names:
            self._queue.set_policy(self.get_parameter("drop_policy").value)
        if names & set(_settings_fields()):
            with self._lock:
                self._pending_settings = self._settings()
            self._queue.wake()

    # -- callbacks (executor thread): hand over, never wait ------------------------------------

    def _on_keypoints(self, msg) -> None:
        # Inputs without a header are stamped on receipt, with the node's clock (sim time too).
        self._queue.put((msg, self.get_clock().now().nanoseconds))
        # Take whatever else is already waiting in the subscription, now. The executor spends
        # a whole wait-set round per message, and while the worker fits it waits for the GIL at
        # every turn, so one message per round can fall behind a fast publisher and leave the
        # frames old; a burst taken at once costs one round, and drop_policy latest then really
        # keeps the newest.
        subscription = self._keypoints_subscription
        for _ in range(DRAIN_MAX):
            with subscription.handle:
                taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
            if taken is None:
                break
            self._queue.put((taken[0], self.get_clock().now().nanoseconds))

    def _on_camera_info(self, msg: CameraInfo) -> None:
        with self._lock:
            self._pending_camera_info = msg

    def _on_diagnostics_timer(self) -> None:
        with self._lock:
            self._diagnostics_due = True
        self._queue.wake()

    # -- worker thread: the only user of self.pipeline -----------------------------------------

    def _work(self) -> None:
        while not self._stopping.is_set():
            item = self._queue.get(WORKER_POLL_S)
            try:
                self._between_frames()
                if item is not None:
                    self._process(*item)
            except Exception as error:  # noqa: BLE001 - the worker must outlive any one frame
                if self._stopping.is_set() or not self.context.ok():
                    return                # shutting down: publishers are going away
                self.get_logger().error(f"unexpected error, frame skipped: "
                                        f"{type(error).__name__}: {error}",
                                        throttle_duration_sec=WARN_EVERY_S)

    def _between_frames(self) -> None:
        """Parameter changes, intrinsics, drop counts and diagnostics: never during a fit."""
        with self._lock:
            settings, self._pending_settings = self._pending_settings, None
            camera_info, self._pending_camera_info = self._pending_camera_info, None
            diagnostics_due, self._diagnostics_due = self._diagnostics_due, False
        if settings is not None:
            self._apply_settings(settings)
        if camera_info is not None:
            try:
                self.pipeline.set_camera_info(camera_info)
            except AdapterError as error:
                self.get_logger().warning(f"camera_info ignored: {error}",
                                          throttle_duration_sec=WARN_EVERY_S)
        dropped = self._queue.take_dropped()
        if dropped:
            self.pipeline.count_dropped(dropped)
        if diagnostics_due:
            self._diagnostics_pub.publish(
                self.pipeline.diagnostics(self.get_clock().now().nanoseconds))

    def _apply_settings(self, settings: PipelineSettings) -> None:
        previous = self.pipeline.settings
        try:
            self.pipeline.update_settings(settings)
        except Exception as error:  # noqa: BLE001 - ModelFileError, or torch failing on a device
            # The file passed the cheap checks but does not load (or the device failed): the
            # pipeline kept its previous state. Keep the model in use, take the other changes of
            # the same request, and put the model parameters back so they say what is in use.
            self.get_logger().error(f"parameter change refused, keeping the previous model: {error}")
            model_fields = {name: getattr(previous, name)
                            for name in ("model_path", "gmm_path", "device")}
            settings = dataclasses.replace(settings, **model_fields)
            self.pipeline.update_settings(settings)    # same model: no reload, cannot fail on it
            self.set_parameters([Parameter(name, value=value)
                                 for name, value in model_fields.items()
                                 if self.get_parameter(name).value != value])
        changed = [name for name in _settings_fields()
                   if getattr(previous, name) != getattr(settings, name)]
        if changed:
            self.get_logger().info("applied between frames: " + ", ".join(
                f"{name}={getattr(settings, name)!r}" for name in changed))

    def _process(self, msg, receipt_ns: int) -> None:
        try:
            output = self.pipeline.process(msg, receipt_ns)
        except AdapterError as error:
            # rclpy's throttle inspects the caller's source on every call (~1 ms, even when it
            # stays silent), which would make a flood of bad messages cost more than the fits;
            # a clock check in front keeps a rejected message at microseconds.
            now = time.monotonic()
            if now >= self._next_warning:
                self._next_warning = now + WARN_EVERY_S
                self.get_logger().warning(
                    f"malformed keypoint message rejected ({self.pipeline.stats.rejected} so far, "
                    f"next warning in {WARN_EVERY_S:g} s at the earliest): {error}",
                    throttle_duration_sec=WARN_EVERY_S)
            return
        # Joints first: they are what planners wait for; the markers (maybe a mesh) are bigger.
        self._joints_pub.publish(output.joints)
        self._smpl_pub.publish(output.smpl)
        self._markers_pub.publish(output.markers)

    # -- shutdown ------------------------------------------------------------------------------

    def close(self, timeout_s: float = 10.0) -> None:
        """Stops the worker (a fit in progress is finished, not interrupted), then the node."""
        self._stopping.set()
        self._queue.close()
        self._worker.join(timeout_s)
        self.destroy_node()


# Fast DDS's shared-memory segment is 512 KB by default, less than one mesh MarkerArray
# (~1.4 MB), so the mesh goes out as UDP fragments instead; a process subscribed to both
# ~/markers and ~/joints (RViz showing both, the benchmark) then got ~/joints samples seconds
# late (lost packets waiting for DDS's reliable repair): measured here 12 of 60 frames 1.5-2.8 s
# late with the default, none with an 8 MB segment (room for a few people's meshes). Only the
# node's own participant is configured, and only when the user has not configured Fast DDS;
# MFPM_DEFAULT_DDS=1 keeps Fast DDS's defaults.
_FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>mfpm_shm</transport_id>
      <type>SHM</type>
      <segment_size>8388608</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>mfpm_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="mfpm_node" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>mfpm_shm</transport_id>
        <transport_id>mfpm_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""
_DDS_SETTINGS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE",
                 "FASTDDS_BUILTIN_TRANSPORTS", "MFPM_DEFAULT_DDS")


def _configure_fast_dds() -> str | None:
    """Points Fast DDS at _FASTDDS_PROFILE (a private temporary file, removed by the caller);
    None when another RMW is used or Fast DDS is configured already."""
    if os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") not in (
            "rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp"):
        return None
    if any(os.environ.get(name) for name in _DDS_SETTINGS):
        return None
    import tempfile

    handle, path = tempfile.mkstemp(prefix="mfpm_fastdds_", suffix=".xml")
    with os.fdopen(handle, "w") as stream:
        stream.write(_FASTDDS_PROFILE)
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = path
    return path


def _startup_error(error: BaseException) -> str:
    """One line for a parameter refused at start (rclpy's own text buries the reason)."""
    # rclpy formats "<message>: <parameter name>"; the value error's message ends in "Reason: ..."
    text, _, name = str(error).rpartition(": ")
    if isinstance(error, InvalidParameterValueException):
        reason = str(text).split("Reason: ", 1)[-1]
        return f"invalid parameter {name}: {reason}"
    if isinstance(error, InvalidParameterTypeException):
        return f"invalid parameter {name}: {text} (write floats with a decimal point, e.g. 800.0)"
    return str(error)


def main(args: list[str] | None = None) -> int:
    # Our own handlers instead of rclpy's: a signal only sets a flag, so the spin loop below ends
    # normally, the worker finishes its frame and the process exits 0 without a traceback (rclpy's
    # handler shuts the context down under the executor's feet).
    stop = threading.Event()

    def request_stop(_signum, _frame) -> None:
        if node is None:           # still starting (loading the model): leave at once, cleanly
            raise SystemExit(0)
        stop.set()

    node: MfpmNode | None = None
    # `kill -USR1 <pid>` prints every thread's stack: the way to see what a busy node is doing.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    previous_handlers = {sig: signal.signal(sig, request_stop)
                         for sig in (signal.SIGINT, signal.SIGTERM)}
    logger = rclpy.logging.get_logger(NODE_NAME)
    dds_profile = _configure_fast_dds()
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as error:       # a malformed --ros-args (remap rule, params file, ...)
        logger.error(f"cannot start: {error}")
        if dds_profile:
            os.unlink(dds_profile)
        return 2
    try:
        try:
            node = MfpmNode()
        except (InvalidParameterValueException, InvalidParameterTypeException,
                ParameterException) as error:
            logger.error(f"cannot start: {_startup_error(error)}")
            return 2
        except (ModelFileError, AdapterError, OSError) as error:
            logger.error(f"cannot start: {error}")
            return 1
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        node.get_logger().info("shutting down")
        return 0
    except SystemExit as exit_request:
        return int(exit_request.code or 0)
    finally:
        if node is not None:
            node.close()
        rclpy.try_shutdown()
        for sig, handler in previous_handlers.items():
            signal.signal(sig, handler)
        if dds_profile:
            os.unlink(dds_profile)


if __name__ == "__main__":
    sys.exit(main())

"""mfpm_node: 2D keypoints in, 3D joints, SMPL parameters and body markers out.

A thin ROS 2 shell around `mfpm_ros.ros.pipeline.Pipeline` (shared with the replay tool, so the two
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
gets a larger shared-memory segment so mesh markers do not delay ~/joints (see fast_dds.py).
"""
from __future__ import annotations

import dataclasses
import faulthandler
import os
import signal
import sys
import threading
import time
from typing import TYPE_CHECKING

import rclpy
import rclpy.logging
from rcl_interfaces.msg import SetParametersResult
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

from msg_adapters.cdr import serialize_message
from msg_adapters.inputs import AdapterError, message_class
from mfpm_ros.model.safe_pickle import ModelFileError
from mfpm_ros.ros.fast_dds import configure_fast_dds
from mfpm_ros.ros.frame_queue import FrameQueue
from mfpm_ros.ros.parameters import check_value, parameter_specs, settings_fields, spec_for
# mfpm_ros.ros.pipeline (torch, the model code: ~3 s to import) is imported only once main() has
# installed its signal handlers, so even a Ctrl-C right after start exits cleanly.
if TYPE_CHECKING:  # pragma: no cover
    from mfpm_ros.ros.pipeline import PipelineSettings

RCLError = _rclpy.RCLError       # what rcl raises for unusable --ros-args
NODE_NAME = "mfpm"

# Depth of a best-effort keypoint subscription's DDS history. The callback only enqueues, so
# the history empties as fast as the executor runs; the depth only has to absorb a burst while
# the executor is busy. (A reliable subscription keeps all, see MfpmNode.__init__.)
INPUT_DEPTH = 1000
# Outputs (reliable, KEEP_LAST): a sample the writer drops from its history before a reader has
# it is lost to that reader, and repairing a sample lost in transport waits for DDS's heartbeat
# (seconds). 1000 is 33 s of frames at 30 Hz for joints and parameters (1.4 KB and 0.3 KB per
# person: at most about 1.7 MB per person in view) [measured: with 100 a probe missed 2 of 300
# joints and 3 of 300 parameter messages in a clean-clone `make test` at load average 3.5 on 2
# cores, 2026-12-17]; markers carry a mesh (~1 MB) and only the newest matters to a viewer.
OUTPUT_DEPTH = 1000
DIAGNOSTICS_DEPTH = 100     # 1 Hz
MARKER_DEPTH = 10
DRAIN_MAX = 1000            # most extra messages one subscription callback takes at once
WARN_EVERY_S = 2.0          # rate limit of the per-message warnings
DIAGNOSTICS_PERIOD_S = 1.0
WORKER_POLL_S = 0.05        # the worker's longest sleep: bounds how late a shutdown is noticed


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

        from mfpm_ros.ros.pipeline import Pipeline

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
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_DEPTH)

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
        if self.get_parameter("publish_camera_tf").value:
            self._publish_camera_tf(settings.camera_frame)

        self._worker = threading.Thread(target=self._work, name="mfpm_worker", daemon=True)
        self._worker.start()

    def _publish_camera_tf(self, optical_frame: str) -> None:
        """The bags' static transforms, for the headerless input's frame: latched, so a viewer
        started later still gets them (tf2_ros's static broadcaster QoS)."""
        import math

        from rclpy.qos import DurabilityPolicy
        from tf2_msgs.msg import TFMessage   # importable: checked when the parameter was set

        from msg_adapters.frames import TF_STATIC_TOPIC, camera_transforms, tf_message_cdr

        height = self.get_parameter("camera_height_m").value
        transforms = camera_transforms(
            optical_frame, self.get_clock().now().nanoseconds, height_m=height if height > 0 else None,
            pitch_rad=math.radians(self.get_parameter("camera_pitch_deg").value))
        qos = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         reliability=ReliabilityPolicy.RELIABLE)
        self._tf_static_pub = self.create_publisher(TFMessage, TF_STATIC_TOPIC, qos)
        self._tf_static_pub.publish(tf_message_cdr(transforms))
        self.get_logger().info("published /tf_static: " + ", ".join(
            f"{t.header.frame_id} -> {t.child_frame_id}" for t in transforms))

    # -- parameters (executor thread) ----------------------------------------------------------

    def _settings(self, changes: dict | None = None) -> PipelineSettings:
        """PipelineSettings from the current parameter values, with `changes` on top."""
        from mfpm_ros.ros.pipeline import PipelineSettings

        values = {}
        for name in settings_fields():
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
            spec = spec_for(parameter.name)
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
        if names & set(settings_fields()):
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
            self._diagnostics_pub.publish(serialize_message(
                self.pipeline.diagnostics(self.get_clock().now().nanoseconds)))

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
        changed = [name for name in settings_fields()
                   if getattr(previous, name) != getattr(settings, name)]
        if changed:
            self.get_logger().info("applied between frames: " + ", ".join(
                f"{name}={getattr(settings, name)!r}" for name in changed))

    def _process(self, msg, receipt_ns: int) -> None:
        try:
            fitted = self.pipeline.fit(msg, receipt_ns)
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
        # Joints first, before the rest is even built: they are what planners wait for; the
        # markers (maybe a mesh, skinned only now) are bigger. Published as CDR bytes with zeroed
        # padding (rclpy would leave it uninitialised), so a recording of the node is as
        # reproducible as mfpm_replay's output.
        self._joints_pub.publish(fitted.joints)
        output = self.pipeline.finish(fitted)
        self._smpl_pub.publish(serialize_message(output.smpl))
        self._markers_pub.publish(output.markers)

    # -- shutdown ------------------------------------------------------------------------------

    def close(self, timeout_s: float = 10.0) -> None:
        """Stops the worker (a fit in progress is finished, not interrupted), then the node."""
        self._stopping.set()
        self._queue.close()
        self._worker.join(timeout_s)
        self.destroy_node()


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
    dds_profile = configure_fast_dds()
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

"""The one processing pipeline behind the node and the replay tool.

    keypoint message -> msg_adapters.to_frame -> Tracker (warm/cold MFPM fits) -> FitResults
    -> msg_adapters.outputs builders -> FrameOutput (messages ready to publish or record)

in two steps, `fit` (up to the joints, what planners wait for) and `finish` (the mesh, the
markers and the parameters), so the node can publish the joints before the rest is built;
`process` is both.

The node feeds it from a subscription (on a worker thread), the replay tool from a bag; both
publish or write what `process` returns, so the two can never disagree. Nothing here knows about
rclpy: messages come in duck-typed and go out as plain message objects.
"""
from __future__ import annotations

import dataclasses
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from msg_adapters import outputs
from msg_adapters.frames import OPTICAL_FRAME
from msg_adapters.inputs import INPUT_TYPES, AdapterError, to_frame
from mfpm_ros.model.body_model import MESH_RESOLUTIONS, load_body_model
from mfpm_ros.fitting import FitConfig, Fitter, Tracker
from mfpm_ros.geometry import Camera, CameraInfoError

LAYOUT_CHOICES = ("auto", "body25", "coco17", "coco18")
INIT_CHOICES = ("lifter", "torso")         # fitting.init.INIT_CHOICES
POSE_PRIORS = ("open", "ranges")           # fitting.priors.POSE_PRIORS
DEVICE_CHOICES = ("cpu", "cuda")


@dataclass
class PipelineSettings:
    """Processing settings; the names are the node's parameter names."""

    input_type: str = "float32_multiarray"
    keypoint_layout: str = "auto"          # 'auto': inferred from the keypoint count
    model_path: str = ""                   # '' = the shipped open body model
    pose_prior: str = "open"               # 'open' (learned from CMU mocap) | 'ranges'
    gmm_path: str = ""                     # SMPLify's gmm_08.pkl, if the user has it
    focal_length_px: float = 1000.0        # used until a CameraInfo arrives
    image_width: int = 1280
    image_height: int = 720
    # Frame id of the outputs for inputs without a header, until a CameraInfo names one
    # (REP-103 optical frame; msg_adapters.frames puts camera_link and world above it).
    camera_frame: str = OPTICAL_FRAME
    use_head_term: bool = True
    use_orientation_term: bool = True
    init: str = "lifter"                   # cold fits start from the lifter, or the torso alone
    # warm fits pulled towards each frame's lifted pose (FitConfig.warm_lifter_pull; 0 = off)
    warm_lifter_pull: float = FitConfig.warm_lifter_pull
    publish_mesh: bool = True
    mesh_rate_hz: float = 10.0
    # 'display': the model's coarser display mesh (the open model's: 8000 of its 24724 faces,
    # a third of the bytes and of the skinning), 'full': every face of the skin
    mesh_resolution: str = "display"
    mesh_alpha: float = outputs.MESH_ALPHA   # 1.0: opaque, so viewers keep depth writes on
    marker_lifetime_s: float = 0.5
    max_people: int = 10
    device: str = "cpu"

    def validate(self) -> None:
        """Raises ValueError naming the setting and the reason."""
        if self.input_type not in INPUT_TYPES:
            raise ValueError(f"input_type '{self.input_type}' is not one of {', '.join(INPUT_TYPES)}")
        if self.keypoint_layout not in LAYOUT_CHOICES:
            raise ValueError(f"keypoint_layout '{self.keypoint_layout}' is not one of {', '.join(LAYOUT_CHOICES)}")
        if self.device not in DEVICE_CHOICES:
            raise ValueError(f"device '{self.device}' is not one of {', '.join(DEVICE_CHOICES)}")
        if self.init not in INIT_CHOICES:
            raise ValueError(f"init '{self.init}' is not one of {', '.join(INIT_CHOICES)}")
        if self.pose_prior not in POSE_PRIORS:
            raise ValueError(f"pose_prior '{self.pose_prior}' is not one of {', '.join(POSE_PRIORS)}")
        if self.mesh_resolution not in MESH_RESOLUTIONS:
            raise ValueError(f"mesh_resolution '{self.mesh_resolution}' is not one of "
                             f"{', '.join(MESH_RESOLUTIONS)}")
        positive = {"focal_length_px": self.focal_length_px, "image_width": self.image_width,
                    "image_height": self.image_height, "max_people": self.max_people}
        for name, value in positive.items():
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be positive (got {value})")
        if not (np.isfinite(self.mesh_alpha) and 0.0 < self.mesh_alpha <= 1.0):
            raise ValueError(f"mesh_alpha must be in (0, 1] (got {self.mesh_alpha})")
        for name in ("mesh_rate_hz", "marker_lifetime_s", "warm_lifter_pull"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be zero or positive (got {value})")

    def fit_config(self) -> FitConfig:
        return FitConfig(use_head_term=self.use_head_term,
                         use_orientation_term=self.use_orientation_term, init=self.init,
                         warm_lifter_pull=self.warm_lifter_pull)


# The /diagnostics figures measured with the wall clock.
TIMING_KEYS = ("fit_latency_mean_ms", "fit_latency_p95_ms")

# Settings whose change needs a new model / fitter rather than a new config.
# (init: the lifter's weights are loaded, and a bad file reported, when it is switched on)
_MODEL_SETTINGS = ("model_path", "pose_prior", "gmm_path", "device", "init")


def fitter_key(settings: PipelineSettings) -> tuple:
    """What a Fitter built for `settings` depends on: equal keys, interchangeable fitters."""
    return tuple(getattr(settings, name) for name in _MODEL_SETTINGS) + (repr(settings.fit_config()),)


@dataclass
class PipelineStats:
    frames_in: int = 0
    frames_fitted: int = 0
    people_fitted: int = 0
    fit_failures: int = 0
    rejected: int = 0
    dropped: int = 0
    people_truncated: int = 0
    last_rejection: str = ""
    fit_ms: deque = field(default_factory=lambda: deque(maxlen=1000))
    receipt_ns: deque = field(default_factory=lambda: deque(maxlen=200))
    last_energies: dict = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """Figures for /diagnostics and the replay summary."""
        latencies = np.asarray(self.fit_ms, dtype=float)
        receipts = np.asarray(self.receipt_ns, dtype=float)
        rate = 0.0
        if receipts.size >= 2 and receipts[-1] > receipts[0]:
            rate = (receipts.size - 1) / ((receipts[-1] - receipts[0]) * 1e-9)
        return {
            "input_rate_hz": rate,
            "fit_latency_mean_ms": float(latencies.mean()) if latencies.size else 0.0,
            "fit_latency_p95_ms": float(np.percentile(latencies, 95)) if latencies.size else 0.0,
            "frames_in": self.frames_in,
            "frames_fitted": self.frames_fitted,
            "people_fitted": self.people_fitted,
            "fit_failures": self.fit_failures,
            "dropped": self.dropped,
            "rejected": self.rejected,
            "people_over_max": self.people_truncated,
            "last_rejection": self.last_rejection,
        }


@dataclass
class FittedFrame:
    """A frame fitted, its joints encoded; the rest of its output not built yet (`finish`)."""
    stamp_ns: int
    frame_id: str
    results: list
    joints: bytes         # geometry_msgs/PoseArray as CDR
    fit_ms: float
    with_mesh: bool       # the mesh schedule picked this frame


@dataclass
class FrameOutput:
    stamp_ns: int
    frame_id: str
    results: list
    markers: bytes        # visualization_msgs/MarkerArray as CDR: publish or record as is
    joints: bytes         # geometry_msgs/PoseArray as CDR, likewise
    smpl: Any             # std_msgs/Float32MultiArray
    fit_ms: float


class Pipeline:
    """Adapter -> tracker/optimiser -> message builders, with the counters the node reports."""

    def __init__(self, settings: PipelineSettings, fitter: Fitter | None = None) -> None:
        """fitter: one built for settings with the same `fitter_key` (a process that replays
        many bags loads the model once); None = load the model and build one."""
        settings.validate()
        self.settings = dataclasses.replace(settings)
        self.stats = PipelineStats()
        self._camera_info: Camera | None = None    # from the latest CameraInfo, if any
        self._camera_info_frame = ""    # and its header's frame id
        self._shown_markers: set = set()  # (ns, id) on screen after the last MarkerArray
        self._last_mesh_stamp_ns: int | None = None
        self._next_mesh_ns = 0.0
        self._rejected_at_last_report = 0
        self._load_model(fitter)

    def _load_model(self, fitter: Fitter | None = None) -> None:
        """Loads the body model and builds the fitter (ModelFileError names a bad file)."""
        s = self.settings
        if fitter is None:
            model = load_body_model(s.model_path or None, device=s.device)
            fitter = Fitter(model, s.fit_config(), gmm_path=s.gmm_path or None, device=s.device,
                            pose_prior=s.pose_prior)
        self.model = fitter.model
        self.fitter = fitter
        self.tracker = Tracker(self.fitter)
        self._set_mesh()

    def _set_mesh(self) -> None:
        """The mesh the markers draw: vertex ids (M,) skinned on mesh frames, faces (F, 3) into them."""
        self.mesh_vertex_ids, self.faces = self.model.mesh(self.settings.mesh_resolution)

    @property
    def model_name(self) -> str:
        return self.model.name

    def update_settings(self, settings: PipelineSettings) -> None:
        """Applies new settings; the caller makes sure no frame is being fitted meanwhile."""
        settings.validate()
        previous, self.settings = self.settings, dataclasses.replace(settings)
        if any(getattr(previous, name) != getattr(settings, name) for name in _MODEL_SETTINGS):
            try:
                self._load_model()
            except Exception:
                self.settings = previous
                raise
        elif previous.fit_config() != settings.fit_config():
            self.fitter.config = settings.fit_config()
        if previous.mesh_resolution != settings.mesh_resolution:
            self._set_mesh()
        if not settings.publish_mesh:
            self._last_mesh_stamp_ns = None

    def set_camera_info(self, msg) -> None:
        """Takes intrinsics and image size from a sensor_msgs/CameraInfo (AdapterError if bad)."""
        try:
            camera = Camera.from_camera_info(msg)
        except CameraInfoError as error:
            raise AdapterError(str(error)) from None
        if camera != self.camera():
            # Other intrinsics put every tracked person at another depth and scale: a warm
            # start from the old camera's solution would take frames to walk there.
            self.tracker.reset()
        self._camera_info = camera
        header = getattr(msg, "header", None)
        self._camera_info_frame = str(getattr(header, "frame_id", "") or "")

    def camera(self) -> Camera:
        if self._camera_info is not None:
            return self._camera_info
        s = self.settings
        return Camera.from_image(s.image_width, s.image_height, s.focal_length_px)

    def count_dropped(self, count: int = 1) -> None:
        self.stats.dropped += count

    def reject(self, reason: str) -> None:
        self.stats.rejected += 1
        self.stats.last_rejection = reason

    def _mesh_due(self, stamp_ns: int) -> bool:
        """The mesh is rebuilt at mesh_rate_hz of *stamp* time, so a replay is deterministic and
        the costly mesh never caps the joint rate; a stamp going backwards restarts the clock.
        Mesh frames follow a fixed schedule (the next due time advances by one period) with a
        2 % tolerance, so 30 Hz input gives exactly 10 Hz, not 7.5 Hz from rounding."""
        s = self.settings
        if not s.publish_mesh or s.mesh_rate_hz <= 0:
            return False
        last, due = self._last_mesh_stamp_ns, self._next_mesh_ns
        period = 1e9 / s.mesh_rate_hz
        return last is None or stamp_ns < last or stamp_ns >= due - 0.02 * period

    def _mesh_sent(self, stamp_ns: int) -> None:
        period = 1e9 / self.settings.mesh_rate_hz
        due = self._next_mesh_ns
        on_schedule = self._last_mesh_stamp_ns is not None and stamp_ns >= self._last_mesh_stamp_ns \
            and stamp_ns - due < period
        self._next_mesh_ns = due + period if on_schedule else stamp_ns + period
        self._last_mesh_stamp_ns = stamp_ns

    def process(self, msg, receipt_stamp_ns: int) -> FrameOutput:
        """Fits one keypoint message and builds all its output (`fit`, then `finish`).
        Raises AdapterError (after counting it) when malformed."""
        return self.finish(self.fit(msg, receipt_stamp_ns))

    def fit(self, msg, receipt_stamp_ns: int) -> FittedFrame:
        """Converts and fits one keypoint message, and encodes its joints. Raises AdapterError
        (after counting it) when malformed."""
        s = self.settings
        self.stats.frames_in += 1
        self.stats.receipt_ns.append(receipt_stamp_ns)
        camera = self.camera()
        try:
            frame = to_frame(s.input_type, msg,
                             layout=None if s.keypoint_layout == "auto" else s.keypoint_layout,
                             image_size=(camera.width, camera.height))
        except AdapterError as error:
            self.reject(str(error))
            raise
        stamp_ns = frame.stamp_ns if frame.stamp_ns is not None else receipt_stamp_ns
        # The input's own frame, else the camera's (its CameraInfo), else the parameter.
        frame_id = frame.frame_id or self._camera_info_frame or s.camera_frame
        keypoints, track_ids = self._limit_people(frame.keypoints, frame.track_ids)

        with_mesh = self._mesh_due(stamp_ns)
        started = time.perf_counter()
        results = self.tracker.step(stamp_ns, keypoints, frame.layout, camera, track_ids)
        fit_ms = (time.perf_counter() - started) * 1e3
        if with_mesh:
            self._mesh_sent(stamp_ns)

        # What the builders publish (fitted, all finite) is what the counters count.
        published = outputs.publishable(results)
        self.stats.frames_fitted += 1
        self.stats.people_fitted += len(published)
        self.stats.fit_failures += len(results) - len(published)
        self.stats.fit_ms.append(fit_ms)
        self.stats.last_energies = {f"person {r.track_id}": r.energy for r in published}
        return FittedFrame(stamp_ns=stamp_ns, frame_id=frame_id, results=results,
                           joints=outputs.build_joints_cdr(results, stamp_ns, frame_id),
                           fit_ms=fit_ms, with_mesh=with_mesh)

    def finish(self, fitted: FittedFrame) -> FrameOutput:
        """The rest of a fitted frame's output: the mesh when due, the markers, the parameters."""
        s = self.settings
        with_mesh = fitted.with_mesh
        results = self._with_mesh(fitted.results) if with_mesh else fitted.results
        # A full mesh (~75k points) costs ~100 ms to serialise through rclpy, so markers are encoded
        # straight to CDR; the mesh lives until the next mesh frame so it does not flicker.
        mesh_lifetime_s = s.marker_lifetime_s
        if s.marker_lifetime_s > 0 and s.mesh_rate_hz > 0:
            mesh_lifetime_s = max(s.marker_lifetime_s, 2.0 / s.mesh_rate_hz)
        # A person no longer published gets explicit DELETEs in this very array (no ghost for
        # the rest of a lifetime); a mesh switched off is deleted the same way.
        markers = outputs.build_markers_cdr(results, fitted.stamp_ns, fitted.frame_id,
                                            faces=self.faces if with_mesh else None,
                                            lifetime_s=s.marker_lifetime_s, with_mesh=with_mesh,
                                            mesh_lifetime_s=mesh_lifetime_s,
                                            mesh_alpha=s.mesh_alpha, shown=self._shown_markers,
                                            drop_mesh=not (s.publish_mesh and s.mesh_rate_hz > 0))
        return FrameOutput(stamp_ns=fitted.stamp_ns, frame_id=fitted.frame_id, results=results,
                           markers=markers, joints=fitted.joints, smpl=outputs.build_smpl(results),
                           fit_ms=fitted.fit_ms)

    def _with_mesh(self, results: list) -> list:
        """The results with the vertices (M, 3) of the mesh the markers draw, for the fitted
        people (new FitResults: the tracker's own stay without)."""
        fitted = [k for k, r in enumerate(results) if r.fitted]
        if not fitted:
            return results
        vertices = self.fitter.posed_vertices(np.stack([results[k].params() for k in fitted]),
                                              self.mesh_vertex_ids)
        results = list(results)
        for k, mesh in zip(fitted, vertices):
            results[k] = dataclasses.replace(results[k], vertices=mesh)
        return results

    def _limit_people(self, keypoints: np.ndarray, track_ids):
        """Keeps the max_people most confidently detected people (keypoints: (P, K, 3))."""
        limit = self.settings.max_people
        if keypoints.shape[0] <= limit:
            return keypoints, track_ids
        self.stats.people_truncated += keypoints.shape[0] - limit
        keep = np.sort(np.argsort(-keypoints[:, :, 2].sum(axis=1), kind="stable")[:limit])
        kept_ids = [track_ids[i] for i in keep] if track_ids is not None else None
        return keypoints[keep], kept_ids

    def diagnostics(self, stamp_ns: int, *, timing: bool = True):
        """diagnostic_msgs/DiagnosticArray with the counters and the latest energies.
        timing=False leaves out the wall-clock fit latencies, the only figures that differ
        between two runs over the same input (a replay's output is then reproducible)."""
        summary = self.stats.summary()
        if not timing:
            for key in TIMING_KEYS:
                summary.pop(key)
        summary["model"] = self.model_name
        summary["input_type"] = self.settings.input_type
        warning = ""
        recent_rejects = self.stats.rejected - self._rejected_at_last_report
        self._rejected_at_last_report = self.stats.rejected
        if recent_rejects:
            warning = f"{recent_rejects} malformed message(s) since the last report: {self.stats.last_rejection}"
        return outputs.build_diagnostics(summary, stamp_ns, energies=self.stats.last_energies,
                                         hardware_id=self.settings.camera_frame, warning=warning)

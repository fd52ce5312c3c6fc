"""mfpm_node's parameters: every one declared up front with a description, a range or a list of
choices, and one validation function for what a descriptor cannot express.

Processing parameters take their defaults from ``PipelineSettings`` so the node, the replay tool
and ``config/mfpm.yaml`` cannot drift apart.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from msg_adapters.inputs import INPUT_TYPES, AdapterError, message_class

QOS_CHOICES = ("reliable", "best_effort")
DROP_POLICIES = ("latest", "none")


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
    from mfpm_ros.ros.pipeline import (DEVICE_CHOICES, INIT_CHOICES, LAYOUT_CHOICES,
                                       MESH_RESOLUTIONS, POSE_PRIORS, PipelineSettings)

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
        ParameterSpec("pose_prior", defaults.pose_prior,
                      "pose prior: open = the shipped mixture learned from CMU motion capture, "
                      "ranges = anatomical range limits and a pull to a neutral pose (no data); "
                      "gmm_path, when set, replaces either",
                      constraints="one of " + ", ".join(POSE_PRIORS)),
        ParameterSpec("gmm_path", defaults.gmm_path,
                      "SMPLify pose prior (gmm_08.pkl); empty = the prior pose_prior names",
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
                      "optical frame id of the outputs for inputs without a header "
                      "(float32_multiarray) until a CameraInfo gives one"),
        ParameterSpec("use_head_term", defaults.use_head_term,
                      "MFPM head term (nose, eyes, ears)"),
        ParameterSpec("use_orientation_term", defaults.use_orientation_term,
                      "MFPM orientation term and front/back flip test"),
        ParameterSpec("init", defaults.init,
                      "where a cold fit (a new person, a lost track) starts: lifter = the learned "
                      "initial pose from the keypoints (mfpm_ros/data/open_lifter.npz), torso = "
                      "a neutral pose placed by the shoulders and hips",
                      constraints="one of " + ", ".join(INIT_CHOICES)),
        ParameterSpec("warm_lifter_pull", defaults.warm_lifter_pull,
                      "pull of a tracked person's fit towards each frame's lifted pose, as a "
                      "fraction of the cold fit's (init lifter); 0 = no lift for tracked people "
                      "(about 4 ms less per frame, tracks that keep a wrong limb depth longer)",
                      extra=_float_range(0.0, 10.0)),
        ParameterSpec("publish_mesh", defaults.publish_mesh,
                      "publish the fitted mesh in the `mesh` marker namespace"),
        ParameterSpec("mesh_rate_hz", defaults.mesh_rate_hz,
                      "highest mesh rate (input stamp time); 0 = no mesh",
                      extra=_float_range(0.0, 1000.0)),
        ParameterSpec("mesh_resolution", defaults.mesh_resolution,
                      "mesh drawn: display = the model's coarser display mesh (the open model's "
                      "8000 faces; a model file without one draws its full mesh), full = every "
                      "face of the skin (the open model's 24724: three times the bytes)",
                      constraints="one of " + ", ".join(MESH_RESOLUTIONS)),
        ParameterSpec("mesh_alpha", defaults.mesh_alpha,
                      "opacity of the mesh marker; 1 = opaque (translucent meshes make viewers "
                      "turn depth writes off, so their triangles can sort wrongly)",
                      extra=_float_range(0.01, 1.0)),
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
        # Static TF for viewing without a URDF (on a robot the URDF owns TF): fixed at start.
        ParameterSpec("publish_camera_tf", False,
                      "broadcast camera_link -> camera_frame on /tf_static (and world -> "
                      "camera_link when camera_height_m > 0); needs tf2_msgs", read_only=True),
        ParameterSpec("camera_height_m", 0.0,
                      "camera height above the ground for the world frame of publish_camera_tf; "
                      "0 = unknown (no world frame)", read_only=True,
                      extra=_float_range(0.0, 1000.0)),
        ParameterSpec("camera_pitch_deg", 0.0,
                      "camera pitch below the horizon for publish_camera_tf (REP-103: positive "
                      "looks down)", read_only=True, extra=_float_range(-90.0, 90.0)),
    )


def tf2_msgs_problem() -> str:
    """Why /tf_static cannot be published from this Python ('' when it can): a publisher needs
    the generated tf2_msgs class, which the ROS 2 wheels on PyPI do not have."""
    try:
        from tf2_msgs.msg import TFMessage  # noqa: F401
    except ImportError as error:
        return (f"publish_camera_tf needs the tf2_msgs message package (a ROS 2 install with "
                f"ros-jazzy-tf2-msgs, sourced), which is not importable here ({error}); the bags "
                f"written by mfpm_make_bag and mfpm_replay carry /tf_static without it")
    return ""


def spec_for(name: str) -> ParameterSpec | None:
    return next((spec for spec in parameter_specs() if spec.name == name), None)


def settings_fields() -> tuple[str, ...]:
    """The parameters that are processing settings (PipelineSettings' fields)."""
    from mfpm_ros.ros.pipeline import PipelineSettings

    return tuple(f.name for f in dataclasses.fields(PipelineSettings))


def check_value(name: str, value: Any) -> str:
    """Why `value` is not acceptable for parameter `name` ('' when it is). Covers what the
    descriptors' ranges cannot say; PipelineSettings.validate() covers the rest."""
    from mfpm_ros.model.body_model import OPEN_MODEL
    from mfpm_ros.ros.pipeline import (DEVICE_CHOICES, INIT_CHOICES, LAYOUT_CHOICES,
                                       MESH_RESOLUTIONS, POSE_PRIORS)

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
    elif name == "init" and value not in INIT_CHOICES:
        return f"init '{value}' is not one of {', '.join(INIT_CHOICES)}"
    elif name == "pose_prior" and value not in POSE_PRIORS:
        return f"pose_prior '{value}' is not one of {', '.join(POSE_PRIORS)}"
    elif name == "mesh_resolution" and value not in MESH_RESOLUTIONS:
        return f"mesh_resolution '{value}' is not one of {', '.join(MESH_RESOLUTIONS)}"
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
    elif name == "publish_camera_tf" and value:
        return tf2_msgs_problem()
    elif isinstance(value, float) and not math.isfinite(value):
        return f"{name} must be finite (got {value})"
    return ""


"""Starts mfpm_node with the parameters of config/mfpm.yaml.

    ros2 launch mfpm_ros mfpm.launch.py
    ros2 launch mfpm_ros mfpm.launch.py params_file:=my_yolo.yaml \
        keypoints:=/yolo/detections camera_info:=/camera/color/camera_info namespace:=front

Arguments: `params_file` (default: the installed config/mfpm.yaml; copy it and change
`input_type` etc. for another detector), `namespace` (one node per camera, each in its own
namespace), `keypoints` and `camera_info` (the topics the node's inputs are remapped to).
Outputs are ~/markers, ~/joints, ~/smpl (e.g. /front/mfpm/joints) and /diagnostics.
"""
import os

import yaml
from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _parameters(path: str) -> dict:
    """The `ros__parameters` of the YAML's `mfpm` (or `/**`) entry.

    Passed to the node as a dict rather than as the file: rclpy matches a YAML key `mfpm` only
    against a node at the root namespace (/mfpm), so with `namespace:=front` the file's values
    would silently not apply to /front/mfpm.
    """
    with open(path, encoding="utf-8") as stream:
        data = yaml.safe_load(stream) or {}
    parameters = {}
    for key in ("/**", "mfpm", "/mfpm"):
        parameters.update((data.get(key) or {}).get("ros__parameters") or {})
    return parameters


def _node(context):
    return [Node(
        package="mfpm_ros",
        executable="mfpm_node",
        name="mfpm",
        namespace=LaunchConfiguration("namespace"),
        parameters=[_parameters(LaunchConfiguration("params_file").perform(context))],
        remappings=[("keypoints", LaunchConfiguration("keypoints")),
                    ("camera_info", LaunchConfiguration("camera_info"))],
        output="screen",
        emulate_tty=True,
    )]


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(get_package_share_directory("mfpm_ros"), "config", "mfpm.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="YAML file with the mfpm node's parameters"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of the node (one per camera)"),
        DeclareLaunchArgument("keypoints", default_value="keypoints",
                              description="topic of the 2D keypoint messages"),
        DeclareLaunchArgument("camera_info", default_value="camera_info",
                              description="topic of the camera's sensor_msgs/CameraInfo"),
        OpaqueFunction(function=_node),
    ])

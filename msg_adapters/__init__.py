"""Keypoint messages in, body messages out; no rclpy anywhere in this package.

inputs: keypoint message (rclpy object or decoded MCAP message) -> KeypointFrame.
outputs: fit results -> MarkerArray, PoseArray, Float32MultiArray, DiagnosticArray.
schemas: full `ros2msg` schema text of a type, for writing MCAP files.
"""
from msg_adapters.inputs import (INPUT_TYPES, LAYOUT_SIZES, AdapterError, KeypointFrame,
                                 message_class, message_type_name, to_frame)

__all__ = ["INPUT_TYPES", "LAYOUT_SIZES", "AdapterError", "KeypointFrame", "message_class",
           "message_type_name", "to_frame"]

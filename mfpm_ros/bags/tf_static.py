"""/tf_static in the bags: written as tf2_msgs/msg/TFMessage with its ros2msg schema (no tf2
package needed: msg_adapters.frames encodes it, the schema comes from the vendored definition
when tf2_msgs is not installed), read back as TransformStamped-like objects.

The topic is registered the way `ros2 bag record` stores a static broadcaster's: reliable,
transient local, depth 1, so `ros2 bag play` republishes it latched.
"""
from __future__ import annotations

from msg_adapters.frames import TF_MESSAGE_TYPE, TF_STATIC_TOPIC, tf_message_cdr
from mfpm_ros.bags.mcap_io import Bag, BagWriter, qos_yaml

STATIC_QOS = qos_yaml(reliable=True, transient_local=True, depth=1)


def add_tf_static_topic(writer: BagWriter) -> None:
    writer.add_topic(TF_STATIC_TOPIC, TF_MESSAGE_TYPE, offered_qos_profiles=STATIC_QOS)


def write_tf_static(writer: BagWriter, transforms, log_time_ns: int) -> None:
    """One TFMessage holding `transforms` (geometry_msgs/TransformStamped objects)."""
    add_tf_static_topic(writer)
    writer.write(TF_STATIC_TOPIC, tf_message_cdr(transforms), log_time_ns)


def static_transforms(bag: Bag) -> list:
    """Every transform on the bag's /tf_static, later messages overriding earlier ones for the
    same child frame (what a tf2 static listener keeps). [] when the bag has none."""
    if TF_STATIC_TOPIC not in bag.topics:
        return []
    by_child = {}
    for message in bag.messages([TF_STATIC_TOPIC], decode="dynamic"):
        for transform in message.msg.transforms:
            by_child[transform.child_frame_id] = transform
    return list(by_child.values())

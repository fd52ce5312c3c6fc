"""mfpm_play and mfpm_record: play a bag onto ROS 2 topics and record topics to a bag, with
rclpy and bag_io only (`ros2 bag` is not available as a wheel).

    mfpm_play IN.mcap [--rate R] [--loop] [--topics T ...] [--clock] [--wait-for-subscribers]
    mfpm_record OUT.mcap --topics T ... [--duration S] [--stop-after TOPIC=N] [--stop-when-idle S]
                [--tf-static-from BAG]

The player publishes each message's serialized bytes exactly as stored (no re-encoding) at its
recorded log time, scaled by --rate. The recorder subscribes with raw=True, learns each topic's
type from the ROS graph, and writes the bytes with the type's schema. Both stop on SIGINT or
SIGTERM; the recorder then closes its file, so a recorded bag is always complete and readable
(the file appears under its name only once it is closed: a recorder killed with SIGKILL leaves
no half-written bag).

Also runnable as `python -m mfpm_ros.bags.play_record play|record ...`.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections import Counter

from mfpm_ros.bags.mcap_io import (BagError, BagWriter, message_class, normalize_type_name,
                             open_bag, qos_yaml_from_profiles)
from mfpm_ros.bags.tf_static import add_tf_static_topic
from msg_adapters.frames import TF_STATIC_TOPIC

# Publisher/subscriber history depth: deep enough that a burst (a bag played fast, a node that
# publishes a frame's markers, joints and smpl at once) is never overwritten before DDS has
# delivered it.
QUEUE_DEPTH = 1000


class StopFlag:
    """Set by SIGINT/SIGTERM (installed instead of rclpy's handlers, which would shut the
    context down under our feet before the file is closed)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal_name = ""

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum, _frame) -> None:
        self.signal_name = signal.Signals(signum).name
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()

    def wait(self, seconds: float) -> bool:
        return self.event.wait(max(0.0, seconds))


def _init_rclpy(name: str):
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    return rclpy, rclpy.create_node(name)


def _qos(reliable: bool = True, transient_local: bool = False):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=QUEUE_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local
                      else DurabilityPolicy.VOLATILE)


def _say(tool: str, text: str) -> None:
    print(f"{tool}: {text}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- play

def play_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mfpm_play", description="Publish a ROS 2 MCAP bag's "
                                "messages at their recorded timing (bytes as stored).")
    p.add_argument("bag", help="input .mcap file")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--loop", action="store_true", help="play again from the start until stopped")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics (default: all)")
    p.add_argument("--clock", action="store_true",
                   help="also publish /clock (rosgraph_msgs/Clock) with each message's log time")
    p.add_argument("--wait-for-subscribers", action="store_true",
                   help="start only when every played topic has a subscriber")
    p.add_argument("--wait-timeout", type=float, default=60.0, metavar="S",
                   help="give up waiting for subscribers after S seconds (default 60)")
    p.add_argument("--start-delay", type=float, default=0.0, metavar="S",
                   help="sleep S seconds after the publishers are created (default 0)")
    return p


def play_main(argv: list[str] | None = None) -> int:
    args = play_parser().parse_args(argv)
    if not args.rate > 0:
        _say("mfpm_play", f"--rate must be positive (got {args.rate})")
        return 2
    try:
        bag = open_bag(args.bag)
        topics = list(args.topics) if args.topics else sorted(bag.topics)
        bag.require_topics(topics)
    except BagError as error:
        _say("mfpm_play", f"error: {error}")
        return 1

    # Publishers need the generated class (its type support); a type whose package is not
    # installed (the third-party detector messages, outside a ROS workspace that builds them)
    # cannot be published from Python and is skipped, saying so.
    classes = {}
    for topic in topics:
        type_name = bag.topics[topic].type_name
        cls = message_class(type_name) if type_name else None
        if cls is None:
            _say("mfpm_play", f"skipping {topic}: its type {type_name or '(no schema)'} is not "
                              f"installed here (cannot import {type_name.split('/')[0]}.msg)")
        else:
            classes[topic] = cls
    if not classes:
        _say("mfpm_play", f"error: {args.bag}: none of the topics {', '.join(topics)} has an "
                          f"installed message type; nothing to play")
        return 1

    stop = StopFlag()
    stop.install()
    rclpy, node = _init_rclpy("mfpm_play")
    from rclpy.duration import Duration

    try:
        publishers = {topic: node.create_publisher(cls, topic, _qos()) for topic, cls in classes.items()}
        clock_pub = None
        if args.clock:
            from rosgraph_msgs.msg import Clock

            clock_pub = node.create_publisher(Clock, "/clock", _qos())
        if args.wait_for_subscribers and not _wait_for_subscribers(publishers, stop, args.wait_timeout):
            if stop.is_set():
                return 0
            missing = [t for t, p in publishers.items() if p.get_subscription_count() == 0]
            _say("mfpm_play", f"error: no subscriber on {', '.join(missing)} after "
                              f"{args.wait_timeout:g} s")
            return 1
        if args.start_delay > 0:
            stop.wait(args.start_delay)
        counts = _play(bag, publishers, clock_pub, args.rate, args.loop, stop)
        for publisher in publishers.values():
            # Reliable delivery of the last messages before the process (and its DDS writer)
            # goes away.
            publisher.wait_for_all_acked(Duration(seconds=5.0))
        total = sum(counts.values())
        detail = ", ".join(f"{t} {n}" for t, n in sorted(counts.items()))
        _say("mfpm_play", f"published {total} messages ({detail})"
                          + (f"; stopped by {stop.signal_name}" if stop.is_set() else ""))
        return 0
    except BagError as error:
        _say("mfpm_play", f"error: {error}")
        return 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _wait_for_subscribers(publishers, stop: StopFlag, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not stop.is_set():
        if all(p.get_subscription_count() > 0 for p in publishers.values()):
            # Discovery is two-sided: give the subscriber's side a moment to match our writer
            # too, or the first samples can arrive before it accepts them.
            stop.wait(0.5)
            return True
        if time.monotonic() > deadline:
            return False
        stop.wait(0.05)
    return False


def _play(bag, publishers, clock_pub, rate: float, loop: bool, stop: StopFlag) -> Counter:
    """Publishes in log-time order; message i goes out at start + (t_i - t_0) / rate."""
    counts: Counter = Counter()
    clock_msg = None
    if clock_pub is not None:
        from rosgraph_msgs.msg import Clock

        clock_msg = Clock()
    while not stop.is_set():
        start_wall = time.monotonic()
        first_ns = None
        for m in bag.messages(list(publishers), decode=None):
            if first_ns is None:
                first_ns = m.log_time_ns
            due = start_wall + (m.log_time_ns - first_ns) * 1e-9 / rate
            if stop.wait(due - time.monotonic()):
                return counts
            if clock_msg is not None:
                clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(m.log_time_ns, 1_000_000_000)
                clock_pub.publish(clock_msg)
            publishers[m.topic].publish(m.raw)
            counts[m.topic] += 1
        if not loop or first_ns is None:
            break
    return counts


# --------------------------------------------------------------------------- record

def record_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mfpm_record", description="Record ROS 2 topics to an MCAP "
                                "bag (raw bytes, schemas from the types in the ROS graph).")
    p.add_argument("bag", help="output .mcap file (written when the recorder stops)")
    p.add_argument("--topics", nargs="+", required=True, metavar="TOPIC")
    p.add_argument("--duration", type=float, default=0.0, metavar="S",
                   help="stop after S seconds (default: run until SIGINT/SIGTERM)")
    p.add_argument("--stop-after", action="append", default=[], metavar="TOPIC=N",
                   help="stop once N messages of TOPIC are recorded (repeatable: all must be met)")
    p.add_argument("--stop-when-idle", type=float, default=0.0, metavar="S",
                   help="with --stop-after: also stop when none of those topics had a message for "
                        "S seconds since the first one arrived (a lost message must not make the "
                        "recorder wait forever)")
    p.add_argument("--tf-static-from", metavar="BAG", default=None,
                   help="start the recording with BAG's /tf_static (for a ROS without tf2_msgs, "
                        "where it cannot be played or recorded over DDS)")
    return p


def _parse_stop_after(items: list[str]) -> dict[str, int]:
    targets = {}
    for item in items:
        topic, sep, count = item.rpartition("=")
        if not sep or not topic or not count.isdigit():
            raise ValueError(f"--stop-after expects TOPIC=N, got '{item}'")
        targets[topic] = int(count)
    return targets


class Recorder:
    """Subscribes to each requested topic once the graph shows its type; writes raw bytes."""

    def __init__(self, node, writer: BagWriter, topics: list[str]) -> None:
        self.node, self.writer = node, writer
        self.wanted = list(dict.fromkeys(topics))
        self.counts: Counter = Counter()
        self.last_message_s: dict[str, float] = {}   # topic -> time.monotonic() of its last message
        self.subscriptions = {}
        self.skipped: dict[str, str] = {}

    def discover(self) -> None:
        types = dict(self.node.get_topic_names_and_types())
        for topic in self.wanted:
            if topic in self.subscriptions or topic in self.skipped or topic not in types:
                continue
            type_names = types[topic]
            if len(type_names) != 1:
                self.skipped[topic] = f"several types advertised ({', '.join(type_names)})"
                continue
            type_name = normalize_type_name(type_names[0])
            cls = message_class(type_name)
            if cls is None:
                self.skipped[topic] = f"type {type_name} is not installed here"
                continue
            infos = self.node.get_publishers_info_by_topic(topic)
            if not infos:
                continue  # advertised by a subscriber only: wait for a publisher's QoS
            try:
                self.writer.add_topic(topic, type_name,
                                      offered_qos_profiles=qos_yaml_from_profiles(i.qos_profile for i in infos),
                                      type_hash=_type_hash(infos[0]))
            except Exception as error:  # noqa: BLE001 - no schema for this type: skip, say why
                self.skipped[topic] = f"no message definition for {type_name} ({error})"
                continue
            from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

            # Request what every publisher offers (rosbag2's rule): reliable only if all are.
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            self.subscriptions[topic] = self.node.create_subscription(
                cls, topic, self._callback(topic), _qos(reliable, latched), raw=True)
            _say("mfpm_record", f"recording {topic} ({type_name})")

    def _callback(self, topic: str):
        def on_message(raw: bytes, info) -> None:
            # rosbag2 logs the receive time and keeps the source time as publish time.
            received = int(info.get("received_timestamp") or time.time_ns())
            published = int(info.get("source_timestamp") or received)
            self.writer.write(topic, raw, received, publish_time_ns=published)
            self.counts[topic] += 1
            self.last_message_s[topic] = time.monotonic()
            if self.counts[topic] == 1:
                # Subscribed is not yet matched: this line says the topic really arrives.
                _say("mfpm_record", f"first message on {topic}")
        return on_message

    def subscribed_all(self) -> bool:
        return all(t in self.subscriptions or t in self.skipped for t in self.wanted)


def _type_hash(info) -> str:
    hash_value = getattr(info, "topic_type_hash", None)
    if hash_value is None:
        return ""
    text = str(hash_value)
    return text if text.startswith("RIHS") else ""


def record_main(argv: list[str] | None = None) -> int:
    args = record_parser().parse_args(argv)
    try:
        targets = _parse_stop_after(args.stop_after)
    except ValueError as error:
        _say("mfpm_record", f"error: {error}")
        return 2
    topics = list(args.topics) + [t for t in targets if t not in args.topics]
    static = []
    if args.tf_static_from:
        try:
            source = open_bag(args.tf_static_from)
            source.require_topics([TF_STATIC_TOPIC])
            static = list(source.messages([TF_STATIC_TOPIC], decode=None))
        except BagError as error:
            _say("mfpm_record", f"error: --tf-static-from: {error}")
            return 2
    try:
        writer = BagWriter(args.bag)
    except (BagError, OSError) as error:
        _say("mfpm_record", f"error: cannot write {args.bag}: {error}")
        return 1
    if static:
        # Static transforms hold for all time; logged first, at the recording's start.
        add_tf_static_topic(writer)
        started_ns = time.time_ns()
        for message in static:
            writer.write(TF_STATIC_TOPIC, message.raw, started_ns)

    stop = StopFlag()
    stop.install()
    rclpy, node = _init_rclpy("mfpm_record")
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor()
    executor.add_node(node)
    recorder = Recorder(node, writer, topics)
    started = time.monotonic()
    reason = ""
    try:
        next_discovery = 0.0
        while True:
            if stop.is_set():
                reason = f"stopped by {stop.signal_name}"
                break
            if args.duration > 0 and time.monotonic() - started >= args.duration:
                reason = f"duration {args.duration:g} s reached"
                break
            if targets and all(recorder.counts[t] >= n for t, n in targets.items()):
                reason = "message counts reached"
                break
            heard = [recorder.last_message_s[t] for t in targets if t in recorder.last_message_s]
            if (args.stop_when_idle > 0 and heard
                    and time.monotonic() - max(heard) >= args.stop_when_idle):
                missing = ", ".join(f"{t} {recorder.counts[t]}/{n}" for t, n in targets.items()
                                    if recorder.counts[t] < n)
                reason = f"idle for {args.stop_when_idle:g} s before the counts were reached ({missing})"
                break
            if time.monotonic() >= next_discovery and not recorder.subscribed_all():
                recorder.discover()
                next_discovery = time.monotonic() + 0.1
            executor.spin_once(timeout_sec=0.05)
    except Exception:
        writer.abort()
        raise
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    # Only now, with no callback left to run, is the file finished and renamed into place.
    path = writer.close()
    for topic, why in recorder.skipped.items():
        _say("mfpm_record", f"skipped {topic}: {why}")
    never = [t for t in topics if t not in recorder.subscriptions and t not in recorder.skipped]
    if never:
        _say("mfpm_record", f"never saw a publisher on {', '.join(never)}")
    detail = ", ".join(f"{t} {recorder.counts[t]}" for t in recorder.subscriptions)
    _say("mfpm_record", f"wrote {path} ({writer.message_count} messages: {detail or 'none'}); {reason}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in ("play", "record"):
        print("usage: python -m mfpm_ros.bags.play_record play|record ...", file=sys.stderr)
        return 2
    return (play_main if argv[0] == "play" else record_main)(argv[1:])


if __name__ == "__main__":
    sys.exit(main())

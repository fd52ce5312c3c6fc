"""Bags in and out of a test: `play` runs mfpm_play as a child on the test's domain; `Recording`
records topics in this process (mfpm_record's Recorder, with the publishers' QoS) to an MCAP
file that the checks read and a failing test can point at."""
from __future__ import annotations

import contextlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from mfpm_ros.ros.processes import play_command, published_counts
from mfpm_ros.testing.ros import RosEndpoint, RosProcess, wait_until

# Bounds a broken run only (a player that never finds its subscribers).
PLAY_TIMEOUT_S = 600.0
SUBSCRIBE_TIMEOUT_S = 180.0


@dataclass
class Played:
    """What one mfpm_play run published."""

    bag: Path
    counts: dict[str, int]        # topic -> messages published
    log: str

    def count(self, topic: str) -> int:
        return self.counts.get(topic, 0)


def play(bag, domain_id: int, *, rate: float = 1.0, topics: Sequence[str] | None = None,
         timeout_s: float = PLAY_TIMEOUT_S) -> Played:
    """Plays `bag` at its recorded timing (`rate` x) once every played topic has a subscriber;
    returns when the player has published everything and exited."""
    bag = Path(bag)
    args = ["--rate", str(rate), "--wait-for-subscribers", "--wait-timeout", str(SUBSCRIBE_TIMEOUT_S)]
    if topics:
        args += ["--topics", *topics]
    player = RosProcess(play_command(bag, *args), domain_id, name="mfpm_play")
    try:
        code = player.wait(timeout_s)
    finally:
        player.stop()
    log = player.output()
    if code != 0:
        raise AssertionError(f"mfpm_play {bag} exited {code}:\n{log[-3000:]}")
    return Played(bag, published_counts(log), log)


class Recording:
    """Topics recorded in this process while a test runs; `bag()` closes the file and returns
    its path (an MCAP like mfpm_record writes: raw bytes, receive times as log times)."""

    def __init__(self, endpoint: RosEndpoint, topics: Sequence[str], path: Path) -> None:
        from mfpm_ros.bags.mcap_io import BagWriter
        from mfpm_ros.bags.play_record import Recorder

        self.endpoint, self.topics, self.path = endpoint, list(topics), Path(path)
        self._writer = BagWriter(self.path)
        self._recorder = Recorder(endpoint.node, self._writer, self.topics)
        self._closed: Path | None = None

    def wait_subscribed(self, timeout_s: float = SUBSCRIBE_TIMEOUT_S) -> None:
        """Until every topic has a publisher, this recording subscribes to it, and DDS has
        matched the two (a sample sent before that would be lost)."""
        recorder = self._recorder

        def ready() -> bool:
            recorder.discover()
            return recorder.subscribed_all() and all(
                subscription.get_publisher_count() > 0
                for subscription in recorder.subscriptions.values())
        wait_until(ready, timeout_s, f"publishers of {', '.join(self.topics)} to record", poll_s=0.1)
        if recorder.skipped:
            raise AssertionError("cannot record " + "; ".join(
                f"{topic}: {why}" for topic, why in recorder.skipped.items()))

    def count(self, topic: str) -> int:
        return self._recorder.counts[topic]

    def wait_count(self, topic: str, count: int, timeout_s: float = 60.0) -> bool:
        """True once `count` messages of `topic` are in; False after timeout_s (no raise: the
        caller says what was expected)."""
        try:
            wait_until(lambda: self.count(topic) >= count, timeout_s, f"{count} on {topic}")
        except TimeoutError:
            return False
        return True

    def bag(self) -> Path:
        """Stops recording and returns the finished MCAP file."""
        if self._closed is None:
            with self.endpoint.paused():
                for subscription in self._recorder.subscriptions.values():
                    with contextlib.suppress(Exception):
                        self.endpoint.node.destroy_subscription(subscription)
                self._recorder.subscriptions.clear()
                self._closed = self._writer.close()
        return self._closed

    def joint_frames(self, topic: str = "/mfpm/joints"):
        """The recorded PoseArrays of `topic` as bags.evaluate.JointFrame (receive times as
        log times)."""
        from mfpm_ros.bags.evaluate import read_joint_frames

        return read_joint_frames(self.bag(), topic) if self.count(topic) else []

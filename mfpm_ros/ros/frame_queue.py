"""The hand-over between the node's subscription callback and its worker thread."""
from __future__ import annotations

import threading
from collections import deque

# With drop_policy none every frame waits for its fit; this bound only keeps a runaway producer
# from exhausting memory (about 100 MB of keypoint messages), beyond it the oldest are dropped
# and counted like any other drop.
NONE_POLICY_LIMIT = 100_000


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

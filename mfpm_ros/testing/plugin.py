"""pytest plugin of mfpm_ros.testing, registered through the `pytest11` entry point (so any
pytest in an environment where mfpm_ros is installed has these fixtures; `-p
no:mfpm_ros.testing.plugin` turns it off). Importing it costs nothing: ROS is loaded only when a
test uses a fixture, and without rclpy that fixture fails with one message saying what to install.

Fixtures:
    ros_domain    (session) a private ROS_DOMAIN_ID, locked on this machine, localhost discovery
    ros_endpoint  (session) this process's rclpy node on that domain, spun in a thread
    ros_process   factory: ros_process([cmd, ...]) runs a child on the domain, stopped at the end
    mfpm_node     factory: mfpm_node(**parameters) starts mfpm_node, waits until it subscribes
    play_bag      play_bag(path, rate=1.0, topics=None) plays a bag into the domain (blocking)
    record        record(topics) records topics from now on (a Recording, an MCAP at the end)
"""
from __future__ import annotations

import pytest

PLUGIN_NAME = "mfpm_ros.testing.plugin"


def _require_rclpy() -> None:
    from mfpm_ros.testing.ros import RclpyMissing, require_rclpy

    try:
        require_rclpy()
        return
    except RclpyMissing as error:
        message = str(error)
    pytest.fail(message, pytrace=False)      # outside the except: no "during handling" chain


@pytest.fixture(scope="session")
def ros_domain():
    """A ROS_DOMAIN_ID of this test session's own: a lock file per id, so parallel sessions and
    pytest-xdist workers on one machine never share one. Children started through these
    fixtures discover each other on localhost only."""
    from mfpm_ros.ros.processes import DomainLease

    lease = DomainLease()
    yield lease.domain_id
    lease.release()


@pytest.fixture(scope="session")
def ros_endpoint(ros_domain):
    """This test process's rclpy node on `ros_domain` (subscriptions, publishers, services)."""
    _require_rclpy()
    from mfpm_ros.testing.ros import RosEndpoint

    endpoint = RosEndpoint(ros_domain)
    yield endpoint
    endpoint.close()


@pytest.fixture
def ros_process(ros_domain, request):
    """Factory: `ros_process([cmd, ...])` starts a child on the test's domain; all are stopped at
    the end of the test, and the log of any that did not exit cleanly is shown."""
    from mfpm_ros.testing.ros import RosProcess

    started: list[RosProcess] = []

    def start(command, **kwargs) -> RosProcess:
        process = RosProcess(command, ros_domain, **kwargs)
        started.append(process)
        return process

    yield start
    for process in started:
        code = process.stop()
        if code not in (0, -2, 130):  # clean exit, or interrupted before it installed handlers
            request.node.add_report_section("teardown", f"{process.name} (exit {code})",
                                            process.output()[-4000:])


@pytest.fixture
def mfpm_node(ros_endpoint, request):
    """Factory: `mfpm_node(**parameters)` starts mfpm_node as a separate process on the test's
    domain with these ROS parameters (`namespace=`, `params_file=`, `remap={from: to}` too),
    waits until it has loaded its model and subscribes to its input, and returns its
    NodeHandle. Stopped cleanly (SIGINT) at the end of the test; its log is shown when the test
    fails, and a node that did not exit cleanly fails the test."""
    from mfpm_ros.testing.node import NodeHandle

    started: list[NodeHandle] = []

    def start(*, namespace: str = "", params_file=None, remap: dict | None = None,
              **parameters) -> NodeHandle:
        ros_args: list[str] = []
        if params_file:
            ros_args += ["--params-file", str(params_file)]
        for source, target in (remap or {}).items():
            ros_args += ["-r", f"{source}:={target}"]
        node = NodeHandle(ros_endpoint, parameters, namespace=namespace, ros_args=ros_args)
        started.append(node)
        request.node.user_properties.append(("ros_domain_id", ros_endpoint.domain_id))
        node.wait_ready()
        return node

    yield start
    unclean = []
    for node in started:
        was_running = node.process.running()
        code = node.stop()
        request.node.user_properties.append(("mfpm_node_running", f"{node.started_at:.3f} {node.stopped_at:.3f}"))
        request.node.add_report_section("teardown", f"mfpm_node{node.namespace} log (exit {code})",
                                        node.log())
        if was_running and code != 0:
            unclean.append(f"{node.fqn} exited {code} when stopped")
    if unclean:
        pytest.fail("; ".join(unclean), pytrace=False)


@pytest.fixture
def play_bag(ros_domain):
    """`play_bag(path, rate=1.0, topics=None)`: plays the bag (mfpm_play, the bytes as recorded,
    at the recorded timing) once every played topic has a subscriber, and returns what was
    published (a Played) when the player is done."""
    _require_rclpy()
    from mfpm_ros.testing.bags import play

    def run(path, rate: float = 1.0, topics=None):
        return play(path, ros_domain, rate=rate, topics=topics)

    return run


@pytest.fixture
def record(ros_endpoint, tmp_path, request):
    """`record(topics)`: records the topics from now on (returns once every topic's publisher is
    matched); a Recording. The MCAP file is kept in the test's tmp_path and named when the test
    fails."""
    from mfpm_ros.testing.bags import Recording

    recordings: list[Recording] = []

    def start(topics) -> Recording:
        topics = [topics] if isinstance(topics, str) else list(topics)
        recording = Recording(ros_endpoint, topics, tmp_path / f"recorded_{len(recordings)}.mcap")
        recordings.append(recording)
        recording.wait_subscribed()
        return recording

    yield start
    for recording in recordings:
        request.node.add_report_section("teardown", "mfpm_ros.testing",
                                        f"recorded {', '.join(recording.topics)}: {recording.bag()}")


def pytest_sessionfinish(session, exitstatus):
    import sys

    # Only when the harness was used (importing it here would load it for nothing).
    ros = sys.modules.get("mfpm_ros.testing.ros")
    if ros is not None:
        ros.stop_all()

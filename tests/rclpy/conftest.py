"""Fixtures of the rclpy tests: one ROS domain per run, loopback-only Fast DDS, the node as a
process that is always stopped, and an rclpy client."""

import os
from pathlib import Path

# Before rclpy is imported: this run's own domain and a loopback-only transport, so that runs
# cannot see each other or any other host.
os.environ.setdefault("ROS_DOMAIN_ID", str(101 + os.getpid() % 100))
os.environ.setdefault("FASTDDS_DEFAULT_PROFILES_FILE",
                      str(Path(__file__).with_name("fastdds_loopback.xml")))
os.environ.setdefault("ROS_DISTRO", "kilted")
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")

import pytest  # noqa: E402
import rclpy  # noqa: E402

from harness import Client, NodeProcess  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def ros_context():
    rclpy.init()
    yield
    rclpy.shutdown()


@pytest.fixture
def start_node():
    started = []

    def start(*ros_args, **kwargs):
        proc = NodeProcess(*ros_args, **kwargs)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        proc.stop()


@pytest.fixture
def client():
    c = Client()
    yield c
    c.destroy()

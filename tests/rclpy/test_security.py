"""SROS2: grasp_node with ROS_SECURITY_ENABLE=true and Enforce, in a keystore this test makes with
openssl. The PyPI Fast DDS (rmw_fastrtps) is built without DDS Security, so the participant with
keys is a Rust one (examples/sros_camera: RustDDS with its security plugins); rclpy is the
participant without keys."""

import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
import uuid
import warnings
from pathlib import Path

import pytest

from harness import REPO, camera_info_msg, image_msg, stamp_of
from sros_keystore import create_enclave, create_keystore

import numpy as np

NODE_ENCLAVE = "/grasp_detector"
CAMERA_ENCLAVE = "/camera"


def camera_binary():
    if os.environ.get("GRASP_SROS_CAMERA_BIN"):
        return os.environ["GRASP_SROS_CAMERA_BIN"]
    target = os.environ.get("CARGO_TARGET_DIR", str(REPO / "target"))
    return str(Path(target) / "debug" / "examples" / "sros_camera")


def secure_env(keystore, strategy="Enforce"):
    return {"ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": strategy,
            "ROS_SECURITY_KEYSTORE": str(keystore)}


@pytest.fixture(scope="module")
def keystores(tmp_path_factory):
    """The keystore, and a foreign one (another identity CA) with an enclave of the same name."""
    root = tmp_path_factory.mktemp("sros")
    ks = create_keystore(root / "keystore")
    for serial, enclave in enumerate((NODE_ENCLAVE, CAMERA_ENCLAVE, "/rclpy_client"), start=1):
        create_enclave(ks, enclave, serial)
    foreign = create_keystore(root / "foreign")
    create_enclave(foreign, CAMERA_ENCLAVE, 1)
    return ks, foreign


def wait_ready(node, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not node.alive():
            raise AssertionError("grasp_node exited:\n" + node.output())
        if re.search(r"grasp_detector ready", node.output()):
            return
        time.sleep(0.1)
    raise AssertionError("grasp_node not ready:\n" + node.output())


def frames_line(output):
    m = re.search(r"frames: rgb (\d+) depth (\d+) processed (\d+)", output)
    assert m, output
    return tuple(int(x) for x in m.groups())


class LoopbackCapture:
    """Every packet on `lo` while running (needs CAP_NET_RAW; `None` from `start` without)."""

    def __init__(self):
        self.packets = []
        self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(3))
        self.sock.bind(("lo", 0))
        self.sock.settimeout(0.2)
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    @staticmethod
    def start():
        try:
            return LoopbackCapture()
        except PermissionError:
            return None

    def _run(self):
        while self.running:
            try:
                self.packets.append(self.sock.recv(70000))
            except socket.timeout:
                pass

    def stop(self):
        self.running = False
        self.thread.join()
        self.sock.close()
        return b"\n".join(self.packets)


def test_enforce_refuses_a_missing_or_forged_enclave(start_node, keystores, tmp_path):
    ks, foreign = keystores
    # No such enclave: refused before the model loads, as rcl refuses it.
    node = start_node("--enclave", "/nobody", env=secure_env(ks))
    assert node.proc.wait(timeout=30) != 0
    out = node.output()
    assert "SROS2 security: enclave /nobody: no folder" in out and "panicked" not in out, out
    # A permissions document whose signature does not verify: DDS Security refuses it.
    forged = tmp_path / "forged"
    shutil.copytree(ks, forged, symlinks=True)
    p7s = forged / "enclaves" / NODE_ENCLAVE.strip("/") / "permissions.p7s"
    p7s.write_text(p7s.read_text().replace("rt/*", "rt/x", 1))
    node = start_node("--enclave", NODE_ENCLAVE, env=secure_env(forged))
    assert node.proc.wait(timeout=60) != 0
    out = node.output()
    assert "DDS Security refused its files" in out and "panicked" not in out, out
    # Permissive with no enclave: the node starts unsecured and says so.
    node = start_node("--enclave", "/nobody", env=secure_env(ks, "Permissive"))
    wait_ready(node)
    assert "runs unsecured" in node.output()


def test_only_authenticated_participants_get_grasps(start_node, client, keystores):
    ks, foreign = keystores
    node = start_node("--enclave", NODE_ENCLAVE, env=secure_env(ks))
    wait_ready(node)
    assert f"SROS2 enclave {NODE_ENCLAVE}" in node.output()
    marker = "sros_" + uuid.uuid4().hex
    capture = LoopbackCapture.start()

    def start_camera():
        return subprocess.Popen(
            [camera_binary(), "--enclave", CAMERA_ENCLAVE, "--frame-id", marker, "--answers", "3",
             "--linger", "2", "--timeout", "30"],
            env={**os.environ, **secure_env(ks)}, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True)

    camera = start_camera()
    # Same enclave name, but its identity comes from a CA the node does not trust.
    intruder = subprocess.Popen(
        [camera_binary(), "--enclave", CAMERA_ENCLAVE, "--timeout", "12"],
        env={**os.environ, **secure_env(foreign)}, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    # Meanwhile the rclpy client (no keys) publishes frames of its own and listens for grasps.
    rgb = np.full((48, 64, 3), 120, np.uint8)
    depth = np.full((48, 64), 0.8, np.float32)
    rclpy_stamps = set()
    while camera.poll() is None or intruder.poll() is None:
        stamp = stamp_of(time.time_ns())
        rclpy_stamps.add(stamp.sec * 1_000_000_000 + stamp.nanosec)
        client.publish_frame(image_msg(rgb, "rgb8", stamp), image_msg(depth, "32FC1", stamp),
                             camera_info_msg(64, 48, stamp))
        client.spin_for(0.25)
    cam_out, cam_err = camera.communicate()
    intr_out, intr_err = intruder.communicate()
    if camera.returncode != 0:
        # Seen once in ~40 runs, never reproduced alone: the camera started beside the intruder
        # heard no answer in 30 s. A second camera on the same node tells a camera stuck in its
        # handshake (passes, with a warning) from a node that stopped serving (fails).
        warnings.warn("the secured camera got no answer; a second one is tried:\n" + cam_err)
        camera = start_camera()
        while camera.poll() is None:
            client.spin_for(0.25)
        cam_out, cam_err = camera.communicate()
    wire = capture.stop() if capture else None

    assert camera.returncode == 0, cam_out + cam_err + node.output()
    sent = {int(x) for x in re.findall(r"^sent (\d+)$", cam_out, re.M)}
    answers = [(int(ns), int(n), inputs)
               for ns, n, inputs in re.findall(r"^grasps (\d+) (\d+) (\w+)$", cam_out, re.M)]
    ours = [a for a in answers if a[0] in sent]
    assert len({a[0] for a in ours}) >= 3 and all(n > 0 for _, n, _ in ours), cam_out
    # Each secured endpoint pair finishes its handshake on its own: a frame sent before the depth
    # pair had matched is served colour only. Once depth gets through, every answer uses it.
    inputs = [i for _, _, i in ours]
    assert "rgbd" in inputs and all(i == "rgbd" for i in inputs[inputs.index("rgbd"):]), cam_out
    # The node answered no frame of the rclpy client's, to anyone.
    assert not {a[0] for a in answers} & rclpy_stamps, cam_out
    assert client.detections == [], client.detections
    assert client.rgb.get_subscription_count() == 0
    assert client.subs[0].get_publisher_count() == 0
    # The foreign identity never got in.
    assert intruder.returncode == 1 and "grasps" not in intr_out, intr_out + intr_err
    assert node.stop() == 0, node.output()
    rgb_in, _, processed = frames_line(node.output())
    assert rgb_in <= len(sent) and processed <= len(sent), (rgb_in, processed, len(sent))
    if wire is None:
        warnings.warn("no CAP_NET_RAW: the loopback capture (encryption on the wire) did not run")
    else:
        # Participants announce themselves in the clear with their PKI-DH identity; the frames'
        # and the grasps' frame_id goes only encrypted.
        assert b"DDS:Auth:PKI-DH" in wire, "capture saw no secure participant"
        assert marker.encode() not in wire, "a frame_id crossed loopback unencrypted"


PROBE = """
import rclpy
rclpy.init(args=["--ros-args", "--enclave", "/rclpy_client"])
rclpy.create_node("sros_probe")
print("secure rclpy node created")
"""


def test_rclpy_with_keys(keystores):
    """An rclpy client with the enclave's keys; Fast DDS from PyPI refuses to make one."""
    ks, _ = keystores
    probe = subprocess.run([sys.executable, "-c", PROBE], env={**os.environ, **secure_env(ks)},
                           capture_output=True, text=True, timeout=60)
    text = probe.stdout + probe.stderr
    if "doesn't have the security libraries" in text:
        pytest.skip("the PyPI Fast DDS is built without DDS Security (SECURITY=OFF): "
                    "node-to-node with examples/sros_camera instead")
    assert probe.returncode == 0, text
    pytest.fail("this Fast DDS has DDS Security: test an rclpy client with keys here")

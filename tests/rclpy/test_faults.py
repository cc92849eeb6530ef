"""Faults around grasp_node seen through real rclpy: a camera that dies and comes back, a
subscriber that joins late, camera_info late or of the wrong size, depth that stops, a bundle
truncated under a model swap, SIGTERM mid-inference and a 300 Hz burst. After each the node
serves the next good Cornell frame correctly and its /diagnostics counters add up. The camera
dies twice over: as an rclpy node destroyed in this process, and as a process of its own
killed with SIGKILL (reliable topics), each time followed by a new camera.

What "add up" means (src/ros/state.rs, sync.rs, inference.rs): every RGB image the node
receives ("received rgb") ends in exactly one place: handed to the detector, or given up in
the pairer ("unpaired rgb": older than a match, beyond the pairer's queue, or never newer than
what went on alone), or still waiting. Each frame handed to the detector is replaced in the
one-frame slot before inference took it ("dropped"), or is taken and then either processed
("processed"), refused as bad input ("refused") or failed inside the model ("model
failures"). So once the camera has been quiet for longer than depth_timeout and inference is
idle:

    received rgb == processed + dropped + refused + model failures + unpaired rgb

and always "colour only" <= "processed" and the node never counts more images than were sent,
received and lost on the way together ("model failures" also counts ~/detect requests that
failed, which these tests make none of).
"""

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy

from grasp_msgs.msg import GraspDetections
from sensor_msgs.msg import CameraInfo, Image

from harness import REPO, camera_info_msg, cornell_frame, image_msg, rectangle_metric, stamp_of

STEM = "pcd0100"
COUNTERS = ("received rgb", "received depth", "processed", "colour only", "dropped", "refused",
            "model failures", "unpaired rgb", "lost rgb", "lost depth")


# ---------------------------------------------------------------------------------------------
# Frames, answers and counters.

def cornell(stem=STEM):
    """(rgb, depth, labels) of a Cornell frame the default model grasps correctly."""
    return cornell_frame(stem)


def maker(rgb, depth, info=True, info_size=None):
    """make(stamp) -> (rgb, depth or None, camera_info or None) for Client.detect."""
    h, w = rgb.shape[:2]
    iw, ih = info_size or (w, h)

    def make(stamp):
        return (image_msg(rgb, "rgb8", stamp),
                None if depth is None else image_msg(depth, "32FC1", stamp),
                camera_info_msg(iw, ih, stamp) if info else None)
    return make


def key(msg):
    return (msg.header.stamp.sec, msg.header.stamp.nanosec)


def check_good_answer(client, d, depth, labels):
    """The Cornell frame answered as test_node.py expects: RGB-D, ranked, the best grasp on a
    label, with its pose in front of the table."""
    assert d.inputs == "rgbd", d.inputs
    assert d.rectangles, "no grasp"
    scores = [r.score for r in d.rectangles]
    assert scores == sorted(scores, reverse=True)
    best = d.rectangles[0]
    assert rectangle_metric(best, labels), f"best grasp {best} misses every label"
    assert best.has_pose and 0.0 < best.opening_m < 0.3, best
    pose = client.wait_for(client.poses, lambda m: key(m) == key(d))
    assert pose is not None, "no grasp_pose for the frame"
    x, y = int(round(best.x)), int(round(best.y))
    table = float(np.nanmedian(depth[max(0, y - 100):y + 100, max(0, x - 100):x + 100]))
    z = pose.pose.position.z
    assert 0 < z < table + 0.02 and table - z < 0.12, (z, table)


def publish_info(client, width, height, publisher=None, times=3):
    """camera_info a few times (best-effort), so that the node has it before the next frame:
    published with the frame alone, it may reach the node after the image."""
    for _ in range(times):
        (publisher or client.info).publish(camera_info_msg(width, height, stamp_of(time.time_ns())))
        client.spin_for(0.1)


def serves_good_frame(client, rgb, depth, labels, publish=None, info_pub=None, timeout=30.0):
    h, w = depth.shape
    publish_info(client, w, h, info_pub)
    client.detections.clear()
    d = client.detect(maker(rgb, depth), timeout=timeout, publish=publish)
    check_good_answer(client, d, depth, labels)
    return d


class Sent:
    """Counts what a test published, to compare with what the node says it received."""

    def __init__(self):
        self.rgb = 0
        self.depth = 0

    def wrap(self, publish):
        def counted(rgb, depth, info=None):
            self.rgb += 1
            self.depth += depth is not None
            publish(rgb, depth, info)
        return counted


def serving(start_node, client, *ros_args):
    """The node started with `ros_args`, matched, and answering a good Cornell frame:
    (node, sent counts, the counting publish, (rgb, depth, labels), that first answer)."""
    rgb, depth, labels = cornell()
    node = start_node(*ros_args)
    client.wait_matched(node)
    sent = Sent()
    publish = sent.wrap(client.publish_frame)
    first = serves_good_frame(client, rgb, depth, labels, publish=publish)
    return node, sent, publish, (rgb, depth, labels), first


def our_counters(client):
    """The counters of grasp_detector's newest /diagnostics report, or None."""
    for arr in reversed(client.diagnostics):
        for s in arr.status:
            if s.name.startswith("grasp_detector"):
                values = {kv.key: kv.value for kv in s.values}
                missing = [k for k in COUNTERS if k not in values]
                assert not missing, f"/diagnostics lacks {missing}: {values}"
                return {k: int(values[k]) for k in COUNTERS}
    return None


def balance(c):
    return c["received rgb"] - (c["processed"] + c["dropped"] + c["refused"] + c["model failures"]
                                + c["unpaired rgb"])


def check_counters(client, sent, timeout=20.0):
    """Waits for the camera's frames to settle (two reports a second apart the same, nothing
    waiting), then checks that the counters add up (see the module's docstring) against what
    `sent` published; returns the counters."""
    deadline = time.monotonic() + timeout
    c = previous = None
    seen = len(client.diagnostics)
    while time.monotonic() < deadline:
        client.spin_for(0.2)
        if len(client.diagnostics) == seen:
            continue
        seen = len(client.diagnostics)
        c = our_counters(client)
        if c is None:
            continue
        # Invariants at any time.
        assert c["colour only"] <= c["processed"], c
        assert c["received rgb"] <= sent.rgb and c["received depth"] <= sent.depth, (c, vars(sent))
        # What the node counts as lost on the way was sent and never received.
        assert c["received rgb"] + c["lost rgb"] <= sent.rgb, (c, vars(sent))
        assert c["received depth"] + c["lost depth"] <= sent.depth, (c, vars(sent))
        assert balance(c) >= 0, f"more frames accounted for than received: {c}"
        if c == previous and balance(c) == 0:
            break
        previous = c
    assert c is not None, "no /diagnostics from grasp_detector"
    assert balance(c) == 0 and c == previous, \
        f"counters do not add up once quiet: {c} (balance {balance(c)})"
    # Every test sends good frames only.
    assert c["model failures"] == 0 and c["refused"] == 0, c
    assert c["received rgb"] > 0 and c["processed"] > 0, c
    return c


def set_params(client_node, params, timeout=30.0):
    pc = AsyncParameterClient(client_node, "/grasp_detector")
    assert pc.wait_for_services(timeout_sec=timeout), "parameter services not found"
    future = pc.set_parameters(params)
    rclpy.spin_until_future_complete(client_node, future, timeout_sec=timeout)
    assert future.done(), "set_parameters timed out"
    return future.result().results


def get_param(client_node, name, timeout=30.0):
    pc = AsyncParameterClient(client_node, "/grasp_detector")
    assert pc.wait_for_services(timeout_sec=timeout)
    future = pc.get_parameters([name])
    rclpy.spin_until_future_complete(client_node, future, timeout_sec=timeout)
    assert future.done(), "get_parameters timed out"
    return future.result().values[0]


class Camera:
    """A second rclpy node acting as the camera driver: its own RGB, depth and camera_info
    publishers, so that the camera can die (destroy) and come back as a new node."""

    def __init__(self, name):
        self.node = Node(name)
        qos = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.rgb = self.node.create_publisher(Image, "rgb/image", qos)
        self.depth = self.node.create_publisher(Image, "depth/image", qos)
        self.info = self.node.create_publisher(CameraInfo, "rgb/camera_info", qos)

    def wait_matched(self, node_proc, timeout=60.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert node_proc.alive(), node_proc.output()
            if all(p.get_subscription_count() > 0 for p in (self.rgb, self.depth, self.info)):
                return
            rclpy.spin_once(self.node, timeout_sec=0.05)
        raise AssertionError("the camera did not match grasp_node")

    def publish(self, rgb, depth, info=None):
        if info is not None:
            self.info.publish(info)
        self.rgb.publish(rgb)
        if depth is not None:
            self.depth.publish(depth)

    def destroy(self):
        self.node.destroy_node()


def no_panic(node):
    log = node.output()
    assert node.alive(), log
    assert "panic" not in log.lower(), log


# ---------------------------------------------------------------------------------------------
# 1. The camera publisher killed and started again.

def test_camera_killed_and_started_again(start_node, client):
    rgb, depth, labels = cornell()
    node = start_node()
    client.wait_matched(node)
    # The client's own camera publishers leave: a separate camera node does the publishing.
    for p in (client.rgb, client.depth, client.info):
        client.node.destroy_publisher(p)
    sent = Sent()
    cam = Camera("fault_camera")
    try:
        cam.wait_matched(node)
        serves_good_frame(client, rgb, depth, labels, publish=sent.wrap(cam.publish),
                          info_pub=cam.info)
    finally:
        cam.destroy()
    # The camera is gone for a while; the node must go on without it.
    client.spin_for(2.0)
    assert node.alive(), node.output()
    cam = Camera("fault_camera")
    try:
        cam.wait_matched(node)
        serves_good_frame(client, rgb, depth, labels, publish=sent.wrap(cam.publish),
                          info_pub=cam.info)
        check_counters(client, sent)
    finally:
        cam.destroy()
    no_panic(node)


CAMERA_PROCESS = """
import sys, time
sys.path.insert(0, {here!r})
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from harness import camera_info_msg, cornell_frame, image_msg, stamp_of
rclpy.init()
node = rclpy.create_node("fault_camera_process")
qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
rgb_pub = node.create_publisher(Image, "rgb/image", qos)
depth_pub = node.create_publisher(Image, "depth/image", qos)
info_pub = node.create_publisher(CameraInfo, "rgb/camera_info", qos)
rgb, depth, _ = cornell_frame({stem!r})
h, w = depth.shape
n = 0
while True:
    stamp = stamp_of(time.time_ns())
    n += 1
    print(n, flush=True)  # before publishing: never fewer counted than sent
    info_pub.publish(camera_info_msg(w, h, stamp))
    rgb_pub.publish(image_msg(rgb, "rgb8", stamp))
    depth_pub.publish(image_msg(depth, "32FC1", stamp))
    time.sleep(0.1)
"""


class CameraProcess:
    """The camera as a process of its own (10 Hz), to be killed outright (SIGKILL: no DDS
    goodbye, its writers linger in the node's discovery until their lease ends)."""

    def __init__(self, tmp_path, name):
        script = tmp_path / "camera.py"
        script.write_text(CAMERA_PROCESS.format(here=str(Path(__file__).parent), stem=STEM))
        self.out = tmp_path / f"{name}.out"
        with open(self.out, "w") as f:
            self.proc = subprocess.Popen([sys.executable, str(script)], stdout=f,
                                         stderr=subprocess.STDOUT)

    def sent(self):
        lines = [line for line in self.out.read_text().splitlines() if line.strip().isdigit()]
        return int(lines[-1]) if lines else 0

    def stop(self, sig=signal.SIGINT):
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def answer_after(client, node, ns, timeout=60.0):
    """The first answer to a frame stamped after `ns` whose best grasp has a pose (the camera's
    first camera_info may reach the node after its first image)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert node.alive(), node.output()
        for d in client.detections:
            t = d.header.stamp.sec * 1_000_000_000 + d.header.stamp.nanosec
            if t > ns and d.rectangles and d.rectangles[0].has_pose:
                return d
        rclpy.spin_once(client.node, timeout_sec=0.05)
    raise AssertionError("no answer to the camera's frames within %.0f s" % timeout)


def test_camera_process_killed_and_started_again(start_node, client, tmp_path):
    # Reliable camera topics: the node's readers keep state per writer (the dead one included).
    rgb, depth, labels = cornell()
    node = start_node("-p", "qos_reliability:=reliable")
    client.wait_matched(node)
    for p in (client.rgb, client.depth, client.info):
        client.node.destroy_publisher(p)
    cameras = []
    try:
        for round_ in range(2):
            start_ns = time.time_ns()
            cam = CameraProcess(tmp_path, f"camera{round_}")
            cameras.append(cam)
            d = answer_after(client, node, start_ns)
            check_good_answer(client, d, depth, labels)
            # A few more frames, then the camera dies mid-stream.
            client.spin_for(0.5)
            cam.stop(signal.SIGKILL)
            client.detections.clear()
            client.spin_for(1.0)
        sent = Sent()
        sent.rgb = sent.depth = sum(c.sent() for c in cameras)
        check_counters(client, sent)
    finally:
        for cam in cameras:
            cam.stop(signal.SIGKILL)
    no_panic(node)


# ---------------------------------------------------------------------------------------------
# 2. A subscriber that joins late.

def test_subscriber_joining_late_gets_the_next_answers(start_node, client):
    node, sent, publish, (rgb, depth, labels), _ = serving(start_node, client)
    for _ in range(2):
        serves_good_frame(client, rgb, depth, labels, publish=publish)
    late = Node("late_robot")
    got = []
    sub = late.create_subscription(GraspDetections, "grasps", got.append,
                                   QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    try:
        deadline = time.monotonic() + 30
        while sub.get_publisher_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(late, timeout_sec=0.05)
        assert sub.get_publisher_count() > 0, "the late subscriber did not match"
        # Discovery is two-sided: the node's writer may match a moment after we see it.
        answers = []
        deadline = time.monotonic() + 30
        while len(answers) < 2 and time.monotonic() < deadline:
            d = serves_good_frame(client, rgb, depth, labels, publish=publish)
            end = time.monotonic() + 3.0
            while time.monotonic() < end and not any(key(m) == key(d) for m in got):
                rclpy.spin_once(late, timeout_sec=0.05)
            if any(key(m) == key(d) for m in got):
                answers.append(d)
        assert len(answers) == 2, "the late subscriber got no answers (%d messages)" % len(got)
        m = next(m for m in got if key(m) == key(answers[-1]))
        assert m == answers[-1], "the late subscriber got another answer than the first one"
    finally:
        late.destroy_node()
    # The late subscriber leaves again: nothing changes for the first one.
    client.spin_for(1.0)
    serves_good_frame(client, rgb, depth, labels, publish=publish)
    check_counters(client, sent)
    no_panic(node)


# ---------------------------------------------------------------------------------------------
# 3. camera_info late, or of another size.

def answer_where(client, make, publish, predicate, timeout=30.0):
    """Answers until one meets `predicate` (a camera_info published just before a frame may
    reach the node after it: the first answers may still see the old one)."""
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        client.detections.clear()
        d = client.detect(make, timeout=max(1.0, deadline - time.monotonic()), publish=publish)
        if predicate(d):
            return d
        seen.append([r.has_pose for r in d.rectangles[:1]])
    raise AssertionError(f"no such answer within {timeout:.0f} s: {seen}")


def test_camera_info_late_and_of_another_size(start_node, client):
    rgb, depth, labels = cornell()
    h, w = depth.shape
    node = start_node()
    client.wait_matched(node)
    sent = Sent()
    publish = sent.wrap(client.publish_frame)
    no_pose = lambda d: d.rectangles and not any(r.has_pose for r in d.rectangles)  # noqa: E731
    # No camera_info yet: grasps in pixels, none placed in 3D.
    d = client.detect(maker(rgb, depth, info=False), publish=publish)
    assert d.inputs == "rgbd" and no_pose(d), d
    assert rectangle_metric(d.rectangles[0], labels)
    client.spin_for(0.3)
    assert not any(key(p) == key(d) for p in client.poses), "a pose without camera_info"
    # camera_info arrives late: poses from then on.
    publish_info(client, w, h)
    d = answer_where(client, maker(rgb, depth), publish, lambda d: d.rectangles[0].has_pose)
    check_good_answer(client, d, depth, labels)
    # camera_info for another size: refused with a warning, no pose.
    publish_info(client, 320, 240)
    d = answer_where(client, maker(rgb, depth, info_size=(320, 240)), publish, no_pose)
    client.detections.clear()
    d = client.detect(maker(rgb, depth, info_size=(320, 240)), publish=publish)
    assert no_pose(d), "a pose from camera_info of another size"
    client.spin_for(0.3)
    assert not any(key(p) == key(d) for p in client.poses)
    assert "camera_info is for 320x240, the image is 640x480" in node.output()
    # The right size again: poses again.
    publish_info(client, w, h)
    d = answer_where(client, maker(rgb, depth), publish, lambda d: d.rectangles[0].has_pose)
    check_good_answer(client, d, depth, labels)
    check_counters(client, sent)
    no_panic(node)


# ---------------------------------------------------------------------------------------------
# 4. Depth that stops while RGB goes on.

def test_depth_stops_while_rgb_goes_on(start_node, client):
    node, sent, publish, (rgb, depth, labels), _ = serving(start_node, client)
    h, w = depth.shape
    before = our_counters(client) or {"colour only": 0}
    # Depth stops: the answers go on, colour only.
    colour_only = set()
    for _ in range(3):
        client.detections.clear()
        d = client.detect(maker(rgb, None), inputs="rgb", publish=publish, resend=1.5)
        assert d.rectangles and not any(r.has_pose for r in d.rectangles), d
        assert all(0 <= r.x < w and 0 <= r.y < h for r in d.rectangles)
        colour_only.add(key(d))
    client.spin_for(0.3)
    assert not any(key(p) in colour_only for p in client.poses), "a pose from a colour-only frame"
    assert "no depth image within depth_timeout" in node.output()
    # Depth comes back: RGB-D again.
    serves_good_frame(client, rgb, depth, labels, publish=publish)
    c = check_counters(client, sent)
    assert c["colour only"] >= before["colour only"] + 3, c
    no_panic(node)


# ---------------------------------------------------------------------------------------------
# 5. A bundle truncated while a swap is loading it.

MODEL = "resnet_grid"


def test_truncated_bundle_is_refused_and_the_old_model_keeps_serving(start_node, client, tmp_path):
    good = (REPO / "weights" / f"{MODEL}.bpk").read_bytes()
    node, sent, publish, (rgb, depth, labels), before = serving(start_node, client, "-p", f"model:={MODEL}")
    for cut in [0, 8, 200, len(good) // 2, len(good) - 1]:
        path = tmp_path / f"cut{cut}.bpk"
        path.write_bytes(good[:cut])
        results = set_params(client.node, [Parameter("weights", value=str(path))])
        assert not results[0].successful, f"a bundle cut at {cut} of {len(good)} bytes loaded"
        assert path.name in results[0].reason, results[0].reason
        assert get_param(client.node, "weights").string_value == ""
        assert node.alive(), node.output()
    assert f"{MODEL} keeps serving" in node.output()
    d = serves_good_frame(client, rgb, depth, labels, publish=publish)
    assert d.model == MODEL
    assert (d.rectangles[0].x, d.rectangles[0].angle) == \
        pytest.approx((before.rectangles[0].x, before.rectangles[0].angle), abs=1e-6), \
        "the old model changed"
    # A copy still being written when the swap is asked for (deterministically: the swap reads
    # the first half, the rest is written afterwards): refused; once the file is whole, the
    # same path loads, with no trace of the failed try.
    growing = tmp_path / "growing.bpk"
    with open(growing, "wb") as f:
        f.write(good[:len(good) // 2])
        f.flush()
        results = set_params(client.node, [Parameter("weights", value=str(growing))])
        assert not results[0].successful, "a half-written bundle loaded"
        f.write(good[len(good) // 2:])
    results = set_params(client.node, [Parameter("weights", value=str(growing))])
    assert results[0].successful, results[0].reason
    assert get_param(client.node, "weights").string_value == str(growing)
    d = serves_good_frame(client, rgb, depth, labels, publish=publish)
    assert d.model == MODEL
    assert d.rectangles[0].x == pytest.approx(before.rectangles[0].x, abs=1e-6), \
        "the same weights answer otherwise"
    assert f"now serving {MODEL} from {growing}" in node.output()
    check_counters(client, sent)
    no_panic(node)


# ---------------------------------------------------------------------------------------------
# 6. SIGTERM during inference.

STATS = re.compile(r"frames: rgb (\d+) depth (\d+) processed (\d+) \(colour only (\d+)\) "
                   r"dropped (\d+) unpaired (\d+) waiting (\d+) skipped (\d+)")


def test_sigterm_during_inference_exits_cleanly(start_node, client):
    node, sent, publish, (rgb, depth, labels), _ = serving(start_node, client)
    # A burst at 30 Hz: the detector is busy with one frame and another waits in the slot.
    make = maker(rgb, depth)
    answered = len(client.detections)
    for i in range(15):
        publish(*make(stamp_of(time.time_ns())))
        client.spin_for(1 / 30)
    deadline = time.monotonic() + 10
    while len(client.detections) == answered and time.monotonic() < deadline:
        publish(*make(stamp_of(time.time_ns())))
        client.spin_for(1 / 30)
    assert len(client.detections) > answered, "the burst got no answer"
    # The detector is working: a few more pairs back to back, and SIGTERM right after them.
    for _ in range(5):
        publish(*make(stamp_of(time.time_ns())))
    node.proc.send_signal(signal.SIGTERM)
    sent_at = time.monotonic()
    try:
        rc = node.proc.wait(timeout=15)
    except Exception:
        raise AssertionError("grasp_node still running 15 s after SIGTERM:\n" + node.output())
    took = time.monotonic() - sent_at
    log = node.output()
    assert rc == 0, log
    assert took < 15, took
    lines = [line for line in log.splitlines() if line.strip()]
    down = max(i for i, line in enumerate(lines) if "shutting down" in line)
    after = lines[down + 1:]
    # After "shutting down" only the final statistics (and no error, no panic).
    assert len(after) == 1 and STATS.search(after[0]), after
    assert "panic" not in log.lower() and "ERROR" not in log, log
    rgb_n, depth_n, processed, _, dropped, unpaired, waiting, skipped = map(
        int, STATS.search(after[0]).groups())
    assert rgb_n <= sent.rgb and depth_n <= sent.depth
    # A frame may still have been in the slot when the node stopped: at most one unaccounted
    # (RGB images still waiting for their depth in the pairer are counted as waiting).
    assert 0 <= rgb_n - (processed + dropped + skipped + waiting) <= 1 + unpaired, after[0]


# ---------------------------------------------------------------------------------------------
# 7. A burst of 200 pairs at 300 Hz.

def test_burst_of_200_pairs_at_300_hz(start_node, client):
    node, sent, publish, (rgb, depth, labels), _ = serving(start_node, client)
    make = maker(rgb, depth)
    before = sent.rgb
    # Stamps 1/300 s apart (as a 300 Hz camera's), published as fast as 300 Hz allows.
    t0, base = time.monotonic(), time.time_ns()
    for i in range(200):
        wait = t0 + i / 300 - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        publish(*make(stamp_of(base + i * 3_333_333)))
        if i % 20 == 0:
            rclpy.spin_once(client.node, timeout_sec=0)
    assert node.alive(), node.output()
    c = check_counters(client, sent, timeout=30.0)
    assert sent.rgb == before + 200 and c["received rgb"] > before, c
    serves_good_frame(client, rgb, depth, labels, publish=publish)
    check_counters(client, sent)
    no_panic(node)

"""Shared pieces of the rclpy tests and scripts: the node as a process, an rclpy client that
publishes frames and collects what comes back, Cornell frames, the rectangle metric, and the
benchmark and soak's frame stream, node statistics and RSS."""

import json
import math
import os
import re
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import rclpy
from PIL import Image as PilImage
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from shapely.geometry import Polygon

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from grasp_msgs.msg import GraspDetections
from sensor_msgs.msg import CameraInfo, Image
from visualization_msgs.msg import MarkerArray

REPO = Path(__file__).resolve().parents[2]
CORNELL = (REPO / ".." / "shared" / "data" / "cornell").resolve()
KINECT = (525.0, 525.0, 319.5, 239.5)


def node_binary():
    if os.environ.get("GRASP_NODE_BIN"):
        return os.environ["GRASP_NODE_BIN"]
    target = os.environ.get("CARGO_TARGET_DIR", str(REPO / "target"))
    return str(Path(target) / "debug" / "grasp_node")


def write_json(path, data):
    """Atomically, as every file the tools write: a reader never sees half a file."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=2)
        f.write("\n")
    os.replace(tmp, path)


class NodeProcess:
    """grasp_node started with ROS arguments; always stopped by `stop` (the fixture calls it).
    `localhost_only` (the tests' loopback-only Fast DDS can reach nothing else) makes the
    node's default `dds_interfaces: [auto]` mean loopback; `prefix` runs it under a command
    (`ip netns exec NAME`)."""

    def __init__(self, *ros_args, env=None, binary=None, cwd=None, inherit_env=True,
                 localhost_only=True, prefix=()):
        self.log = tempfile.NamedTemporaryFile("w+", prefix="grasp_node_", suffix=".log", delete=False)
        cmd = [*prefix, binary or node_binary(), "--ros-args", *ros_args]
        base = dict(os.environ) if inherit_env else {}
        if localhost_only:
            base["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT,
                                     env={**base, **(env or {})}, cwd=cwd)

    def alive(self):
        return self.proc.poll() is None

    def output(self):
        with open(self.log.name) as f:
            return f.read()

    def stop(self):
        if self.alive():
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


def stamp_of(ns):
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def image_msg(array, encoding, stamp, frame_id="camera_color_optical_frame"):
    msg = Image()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = array.shape[:2]
    msg.encoding = encoding
    msg.is_bigendian = 0
    data = np.ascontiguousarray(array)
    msg.step = data.strides[0]
    msg.data = data.tobytes()
    return msg


def raw_image(width, height, encoding, step, data, stamp, frame_id="camera"):
    msg = Image()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.width, msg.height, msg.encoding, msg.step = width, height, encoding, step
    msg.data = bytes(data)
    return msg


def camera_info_msg(width, height, stamp, k=KINECT, frame_id="camera_color_optical_frame"):
    fx, fy, cx, cy = k
    info = CameraInfo()
    info.header.stamp = stamp
    info.header.frame_id = frame_id
    info.width, info.height = width, height
    info.distortion_model = "plumb_bob"
    info.d = [0.0] * 5
    info.k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    info.p = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return info


def read_cpos(path):
    pts = [tuple(map(float, line.split())) for line in open(path) if line.strip()]
    rects = [pts[i:i + 4] for i in range(0, len(pts) - 3, 4)]
    return [r for r in rects if all(math.isfinite(c) for p in r for c in p)]


def cornell_frame(stem):
    """(rgb HxWx3 uint8, depth HxW float32 z-metres with NaN holes, positive rectangles)."""
    rgb = np.array(PilImage.open(CORNELL / f"{stem}r.png").convert("RGB"))
    rng = np.array(PilImage.open(CORNELL / f"{stem}d.tiff"), dtype=np.float32)
    # The TIFFs hold distance from the camera centre; ROS depth images hold z.
    h, w = rng.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    fx, fy, cx, cy = KINECT
    ray = np.sqrt(((u - cx) / fx) ** 2 + ((v - cy) / fy) ** 2 + 1.0)
    depth = (rng / ray).astype(np.float32)
    depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    return rgb, depth, read_cpos(CORNELL / f"{stem}cpos.txt")


def rect_corners(r):
    c, s = math.cos(r.angle), math.sin(r.angle)
    d = (c * r.width / 2, s * r.width / 2)
    n = (-s * r.height / 2, c * r.height / 2)
    return [(r.x + a * d[0] + b * n[0], r.y + a * d[1] + b * n[1])
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]


def label_angle(corners):
    (x1, y1), (x2, y2) = corners[0], corners[1]
    return math.atan2(y2 - y1, x2 - x1)


def rectangle_metric(rect, labels, iou_min=0.25, angle_max_deg=30.0):
    """True when `rect` (a GraspRectangle) matches one label (four corners) as the papers do."""
    p = Polygon(rect_corners(rect))
    for corners in labels:
        d = abs(rect.angle - label_angle(corners)) % math.pi
        d = min(d, math.pi - d)
        if math.degrees(d) >= angle_max_deg:
            continue
        q = Polygon(corners)
        union = p.union(q).area
        if union > 0 and p.intersection(q).area / union > iou_min:
            return True
    return False


# After we see every match with the node: time for the node to see its side (wait_matched).
MATCH_SETTLE_S = 0.5


class Client:
    """An rclpy node that talks to grasp_node the way a camera driver and a robot would."""

    def __init__(self, name="grasp_test_client", namespace="", on_detections=None, out_depth=10,
                 keep_outputs=True):
        """`keep_outputs` False: the other outputs are still subscribed (the node serves them
        as to a robot) but not kept; a long run would hold every affordance image."""
        self.node = Node(name, namespace=namespace)
        cam_qos = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE)
        self.rgb = self.node.create_publisher(Image, "rgb/image", cam_qos)
        self.depth = self.node.create_publisher(Image, "depth/image", cam_qos)
        self.info = self.node.create_publisher(CameraInfo, "rgb/camera_info", cam_qos)
        out_qos = QoSProfile(depth=out_depth, reliability=ReliabilityPolicy.RELIABLE)
        self.detections = []
        self.affordances = []
        self.poses = []
        self.overlays = []
        self.markers = []
        self.diagnostics = []
        def kept(items):
            return items.append if keep_outputs else (lambda _msg: None)

        self.subs = [
            self.node.create_subscription(GraspDetections, "grasps",
                                          on_detections or self.detections.append, out_qos),
            self.node.create_subscription(Image, "affordance", kept(self.affordances), out_qos),
            self.node.create_subscription(PoseStamped, "grasp_pose", kept(self.poses), out_qos),
            self.node.create_subscription(Image, "overlay", kept(self.overlays), out_qos),
            self.node.create_subscription(MarkerArray, "grasp_markers", kept(self.markers), out_qos),
            self.node.create_subscription(DiagnosticArray, "/diagnostics", kept(self.diagnostics),
                                          out_qos),
        ]

    def spin_for(self, seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            rclpy.spin_once(self.node, timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))

    def wait_matched(self, node_proc=None, timeout=60.0):
        """Until the node's subscriptions match our publishers and each of its output
        publishers our subscription (DDS discovery matches every topic on its own, and a
        reliable volatile message sent before its topic matched never arrives), or the node
        died. Each side discovers the other on its own: once we see every match, the node's
        writers may not yet know our readers (seen: a grasp_pose of the first answer never came),
        so we wait a moment more for its side."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if node_proc is not None and not node_proc.alive():
                raise AssertionError("grasp_node exited:\n" + node_proc.output())
            pubs_ok = all(p.get_subscription_count() > 0 for p in (self.rgb, self.depth, self.info))
            # /diagnostics (the last) is matched by any node's diagnostics, not only ours.
            subs_ok = all(s.get_publisher_count() > 0 for s in self.subs[:-1])
            if pubs_ok and subs_ok:
                self.spin_for(MATCH_SETTLE_S)
                return
            rclpy.spin_once(self.node, timeout_sec=0.05)
        raise AssertionError("no DDS match with grasp_node within %.0f s" % timeout)

    def publish_frame(self, rgb_msg, depth_msg, info_msg=None):
        """Publishes a frame; `depth_msg` None publishes colour only."""
        if info_msg is not None:
            self.info.publish(info_msg)
        self.rgb.publish(rgb_msg)
        if depth_msg is not None:
            self.depth.publish(depth_msg)

    def detect(self, make_msgs, timeout=30.0, resend=2.0, inputs="rgbd", publish=None):
        """Publishes `make_msgs(stamp)` = (rgb, depth or None, info) until a GraspDetections with
        one of the published stamps and the given `inputs` (None: any) comes back. Best-effort
        camera topics may lose a frame, and an RGB image whose depth was lost is answered
        colour only ("rgb") after the node's depth_timeout: such answers are passed over.
        `publish(rgb, depth, info)` replaces `publish_frame` (other transports)."""
        deadline = time.monotonic() + timeout
        sent = {}
        passed_over = []
        while time.monotonic() < deadline:
            ns = time.time_ns()
            rgb, depth, info = make_msgs(stamp_of(ns))
            sent[(rgb.header.stamp.sec, rgb.header.stamp.nanosec)] = rgb
            (publish or self.publish_frame)(rgb, depth, info)
            until = time.monotonic() + resend
            while time.monotonic() < min(until, deadline):
                rclpy.spin_once(self.node, timeout_sec=0.05)
                for d in self.detections:
                    key = (d.header.stamp.sec, d.header.stamp.nanosec)
                    if key not in sent:
                        continue
                    if inputs is None or d.inputs == inputs:
                        return d
                    if key not in passed_over:
                        passed_over.append(key)
        raise AssertionError("no detections with inputs %r within %.0f s (%d answers with other "
                             "inputs)" % (inputs, timeout, len(passed_over)))

    def wait_for(self, items, predicate, timeout=10.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for x in items:
                if predicate(x):
                    return x
            rclpy.spin_once(self.node, timeout_sec=0.05)
        return None

    def destroy(self):
        self.node.destroy_node()




# --- the scripts' pieces (bench_node.py, soak_node.py) ---

NODE_STATS = re.compile(r"frames: rgb (\d+) depth (\d+) processed (\d+) \(colour only (\d+)\) "
                        r"dropped (\d+) unpaired (\d+) waiting (\d+) skipped (\d+) "
                        r"lost rgb (\d+) depth (\d+)")
NODE_STATS_FIELDS = ("rgb", "depth", "processed", "colour_only", "dropped", "unpaired", "waiting",
                     "skipped", "lost_rgb", "lost_depth")


def node_rss_mib(pid):
    """The resident memory of process `pid` in MiB (VmRSS)."""
    status = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(r"VmRSS:\s+(\d+)", status).group(1)) / 1024.0


def node_stats(log):
    """The node's last statistics line as a dict of NODE_STATS_FIELDS, or None."""
    found = NODE_STATS.findall(log)
    return dict(zip(NODE_STATS_FIELDS, map(int, found[-1]))) if found else None


def node_detection_ms(log):
    """(mean detection ms, per-stage text) from the node's last statistics line, or Nones."""
    mean = re.findall(r"mean detection ([0-9.]+) ms", log)
    split = re.findall(r"mean detection [0-9.]+ ms \((.*?) ms\)", log)
    return (float(mean[-1]) if mean else None), (split[-1] if split else None)


class FrameStream:
    """Publishes one Cornell frame (640x480 rgb8 + 32FC1 + camera_info) at a fixed rate, each
    with a fresh stamp, and pairs every GraspDetections that comes back with its frame.
    Give `on_detections` to the Client; `run` publishes and samples the node's RSS."""

    def __init__(self, rate, stem="pcd0100"):
        self.period = 1.0 / rate
        rgb, depth, _ = cornell_frame(stem)
        self.msgs = (image_msg(rgb, "rgb8", stamp_of(0)), image_msg(depth, "32FC1", stamp_of(0)),
                     camera_info_msg(640, 480, stamp_of(0)))
        self.sent = {}          # (sec, nanosec) -> publish time (ns)
        self.latency_ms = []    # publish -> GraspDetections received, in arrival order
        self.colour_only = 0
        self.rss = []           # (seconds since start, MiB)

    def on_detections(self, msg):
        now = time.time_ns()
        sent = self.sent.pop((msg.header.stamp.sec, msg.header.stamp.nanosec), None)
        if sent is not None:
            self.latency_ms.append((now - sent) / 1e6)
            if msg.inputs != "rgbd":
                self.colour_only += 1

    def run(self, client, node, seconds, rss_every=1.0, on_rss=None):
        """Publishes for `seconds`, then waits 2 s for the last answers. `on_rss(t, mib)` is
        called after each RSS sample; the node dying ends the run with AssertionError."""
        start = time.monotonic()
        next_at, next_rss = start, start
        self.published = 0
        self.first_ns = None
        while time.monotonic() - start < seconds:
            now = time.monotonic()
            if now >= next_at:
                ns = time.time_ns()
                stamp = stamp_of(ns)
                for m in self.msgs:
                    m.header.stamp = stamp
                self.sent[(stamp.sec, stamp.nanosec)] = ns
                self.first_ns = self.first_ns or ns
                client.publish_frame(*self.msgs)
                self.published += 1
                next_at += self.period
            if now >= next_rss:
                if not node.alive():
                    raise AssertionError("grasp_node exited:\n" + node.output()[-4000:])
                self.rss.append((now - start, node_rss_mib(node.proc.pid)))
                if on_rss:
                    on_rss(*self.rss[-1])
                next_rss += rss_every
            rclpy.spin_once(client.node, timeout_sec=max(0.0, min(0.005, next_at - time.monotonic())))
        client.spin_for(2.0)

    def unanswered(self):
        """The frames without an answer, as their index in publishing order."""
        return sorted(round((ns - self.first_ns) / 1e9 / self.period) for ns in self.sent.values())

    def answered(self):
        return len(self.latency_ms)

"""What ROS tools see of grasp_node through real rclpy: RViz markers, /diagnostics and
image_transport's compressed topics."""

import io
import math
import struct
import time

import numpy as np
from PIL import Image as PilImage

import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from harness import camera_info_msg, cornell_frame, image_msg, rectangle_metric, stamp_of

DELETEALL, CUBE = 3, 1
THICKNESS = 0.008  # the node's finger thickness


def make_cornell(stem="pcd0100", with_info=True):
    rgb, depth, _ = cornell_frame(stem)
    h, w = depth.shape

    def make(stamp):
        info = camera_info_msg(w, h, stamp) if with_info else None
        return image_msg(rgb, "rgb8", stamp), image_msg(depth, "32FC1", stamp), info
    return make


def same_stamp(a, b):
    return (a.header.stamp.sec, a.header.stamp.nanosec) == (b.header.stamp.sec, b.header.stamp.nanosec)


def test_markers_draw_each_grasp_as_a_gripper(start_node, client):
    node = start_node("-p", "top_k:=3")
    client.wait_matched(node)
    d = client.detect(make_cornell())
    arr = client.wait_for(client.markers, lambda m: m.markers and same_stamp(m.markers[0], d))
    assert arr is not None, "no grasp_markers for the frame"
    m = arr.markers
    assert m[0].action == DELETEALL
    with_pose = [r for r in d.rectangles if r.has_pose]
    assert with_pose and len(m) == 1 + 3 * len(with_pose)
    assert all(k.type == CUBE and k.header.frame_id == "camera_color_optical_frame" for k in m[1:])
    assert len({(k.ns, k.id) for k in m[1:]}) == len(m) - 1, "marker ids repeat"
    best = with_pose[0]
    a, b, palm = (k.pose.position for k in m[1:4])
    gap = math.dist((a.x, a.y, a.z), (b.x, b.y, b.z))
    assert abs(gap - (best.opening_m + THICKNESS)) < 1e-4, (gap, best.opening_m)
    mid = ((a.x + b.x) / 2, (a.y + b.y) / 2)
    assert math.dist(mid, (best.pose.position.x, best.pose.position.y)) < 1e-4
    assert palm.z < a.z, "the palm is not behind the fingers"
    assert m[1].color.a == 1.0 and m[1].color.g > 0

    # Off: a later frame's grasps come without markers.
    pc = AsyncParameterClient(client.node, "/grasp_detector")
    assert pc.wait_for_services(timeout_sec=20.0)
    future = pc.set_parameters([Parameter("publish_markers", Parameter.Type.BOOL, False)])
    rclpy.spin_until_future_complete(client.node, future, timeout_sec=20.0)
    assert future.result().results[0].successful
    client.markers.clear()
    d = client.detect(make_cornell())
    client.spin_for(1.0)
    assert not any(m.markers and same_stamp(m.markers[0], d) for m in client.markers)

    # Without camera_info no pose can be placed: no markers either (but grasps still come).
    node.stop()
    node = start_node()
    client.wait_matched(node)
    client.markers.clear()
    d = client.detect(make_cornell(with_info=False))
    assert d.rectangles and not any(r.has_pose for r in d.rectangles)
    client.spin_for(1.0)
    assert not client.markers


def level(status):
    return status.level[0] if isinstance(status.level, (bytes, bytearray)) else int(status.level)


def ours(client, predicate, timeout):
    """The first /diagnostics status of grasp_detector meeting `predicate`, waiting up to
    `timeout` seconds (the node reports once a second)."""
    def find():
        for arr in client.diagnostics:
            for s in arr.status:
                if s.name.startswith("grasp_detector") and predicate(s):
                    return s
        return None
    return client.wait_for([True], lambda _: find() is not None, timeout) and find()


def values(status):
    return {kv.key: kv.value for kv in status.values}


def test_diagnostics_report_rates_latency_and_health(start_node, client):
    node = start_node()
    client.wait_matched(node)
    # No camera yet: a warning, once a second.
    s = ours(client, lambda s: level(s) == 1, 10.0)
    assert s, "no WARN status before the first frame"
    assert "no camera frame" in s.message
    assert s.hardware_id == "/grasp_detector"

    # A 10 Hz camera for 4 s: OK, with rates, latencies and counters.
    make = make_cornell()
    client.diagnostics.clear()
    end = time.monotonic() + 4.0
    while time.monotonic() < end:
        client.publish_frame(*make(stamp_of(time.time_ns())))
        client.spin_for(0.1)
    # From the tenth frame on, the one-second window the rates are counted over is the stream's
    # (the first status after the camera starts may see a single frame: 0.9 Hz, seen under load).
    s = ours(client, lambda s: level(s) == 0 and int(values(s)["processed"]) >= 10, 5.0)
    assert s, "no OK status while frames flow: %s" % [
        (level(x), x.message) for a in client.diagnostics for x in a.status]
    v = values(s)
    assert v["model"] == "resnet_grid" and v["backend"] == "fused"
    assert float(v["rgb rate (Hz)"]) > 2.0 and float(v["processed rate (Hz)"]) > 1.0, v
    assert 0.0 < float(v["latency p50 (ms)"]) <= float(v["latency p99 (ms)"]) < 2000.0, v
    assert int(v["refused"]) == 0 and int(v["model failures"]) == 0

    # The camera stops: a warning within a few seconds.
    client.diagnostics.clear()
    s = ours(client, lambda s: level(s) == 1 and "no camera frame for" in s.message, 6.0)
    assert s, "no WARN after the camera stopped"


def compressed_colour(rgb, codec, stamp):
    from sensor_msgs.msg import CompressedImage
    buf = io.BytesIO()
    PilImage.fromarray(rgb).save(buf, format="JPEG" if codec == "jpeg" else "PNG", quality=92)
    msg = CompressedImage()
    msg.header.stamp = stamp
    msg.header.frame_id = "camera_color_optical_frame"
    msg.format = f"rgb8; {codec} compressed rgb8"
    msg.data = buf.getvalue()
    return msg


def compressed_depth(depth, encoding, stamp):
    """As compressed_depth_image_transport writes it: a 12-byte header (format, two floats),
    then a 16-bit png of millimetres (16UC1) or of quantised inverse depth (32FC1)."""
    from sensor_msgs.msg import CompressedImage
    valid = np.isfinite(depth) & (depth > 0)
    if encoding == "16UC1":
        stored = np.where(valid, np.round(np.nan_to_num(depth) * 1000.0), 0)
        a = b = 0.0
    else:
        a = 100.0 * 101.0
        b = 1.0 - a / 10.0
        stored = np.where(valid & (depth < 10.0), np.round(a / np.where(valid, depth, 1.0) + b), 0)
    buf = io.BytesIO()
    PilImage.fromarray(stored.astype(np.uint16)).save(buf, format="PNG")
    msg = CompressedImage()
    msg.header.stamp = stamp
    msg.header.frame_id = "camera_color_optical_frame"
    msg.format = f"{encoding}; compressedDepth png"
    msg.data = struct.pack("<iff", 0, a, b) + buf.getvalue()
    return msg


def test_compressed_transport_jpeg_png_and_compressed_depth(start_node, client):
    from sensor_msgs.msg import CompressedImage
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    node = start_node("-p", "image_transport:=compressed")
    qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
    rgb_pub = client.node.create_publisher(CompressedImage, "rgb/image/compressed", qos)
    depth_pub = client.node.create_publisher(CompressedImage, "depth/image/compressedDepth", qos)
    deadline = time.monotonic() + 60
    while rgb_pub.get_subscription_count() == 0 or depth_pub.get_subscription_count() == 0 \
            or client.subs[0].get_publisher_count() == 0:
        assert node.alive() and time.monotonic() < deadline, node.output()
        rclpy.spin_once(client.node, timeout_sec=0.05)
    rgb, depth, labels = cornell_frame("pcd0100")
    h, w = depth.shape

    class Sender:
        """Stands in for the client's raw publishers in `detect`."""
        def __init__(self, codec, encoding, corrupt=False):
            self.codec, self.encoding, self.corrupt = codec, encoding, corrupt

        def __call__(self, stamp):
            c = compressed_colour(rgb, self.codec, stamp)
            d = compressed_depth(depth, self.encoding, stamp)
            if self.corrupt:
                d.data = bytes(d.data)[: len(d.data) // 2]
            return c, d, camera_info_msg(w, h, stamp)

    def publish(c, d, info):
        client.info.publish(info)
        rgb_pub.publish(c)
        depth_pub.publish(d)

    for codec, encoding in [("jpeg", "32FC1"), ("png", "16UC1")]:
        d = client.detect(Sender(codec, encoding), publish=publish)
        assert d.inputs == "rgbd", (codec, encoding)
        best = d.rectangles[0]
        assert rectangle_metric(best, labels), f"{codec}/{encoding}: {best}"
        # The pose lies on what the depth shows there (32FC1's quantisation: under 1 mm here).
        x, y = int(round(best.x)), int(round(best.y))
        table = float(np.nanmedian(depth[max(0, y - 100):y + 100, max(0, x - 100):x + 100]))
        assert best.has_pose and table - 0.12 < best.pose.position.z < table + 0.02, (table, best)

    # A truncated depth png is refused like any bad input; the node goes on serving.
    client.detections.clear()
    send = Sender("jpeg", "16UC1", corrupt=True)
    for _ in range(3):
        publish(*send(stamp_of(time.time_ns())))
        client.spin_for(0.3)
    assert node.alive()
    assert not [d for d in client.detections if d.inputs == "rgbd"]
    d = client.detect(Sender("png", "32FC1"), publish=publish)
    assert d.inputs == "rgbd" and rectangle_metric(d.rectangles[0], labels)
    node.stop()
    assert "compressed" in node.output() and "cannot decode" in node.output()


def call(client, cli, req, timeout=30.0):
    future = cli.call_async(req)
    rclpy.spin_until_future_complete(client.node, future, timeout_sec=timeout)
    assert future.done(), "no response from ~/detect"
    return future.result()


def test_detect_service_answers_good_and_refuses_bad_requests(start_node, client):
    from grasp_msgs.srv import DetectGrasps
    node = start_node()
    cli = client.node.create_client(DetectGrasps, "/grasp_detector/detect")
    assert cli.wait_for_service(timeout_sec=60.0), node.output()
    rgb, depth, labels = cornell_frame("pcd0101")
    h, w = depth.shape
    stamp = stamp_of(time.time_ns())

    def request(**changes):
        req = DetectGrasps.Request()
        req.rgb = image_msg(rgb, "rgb8", stamp)
        req.depth = image_msg(depth, "32FC1", stamp)
        req.camera_info = camera_info_msg(w, h, stamp)
        for k, v in changes.items():
            setattr(req, k, v)
        return req

    r = call(client, cli, request())
    assert r.success, r.message
    d = r.detections
    assert d.inputs == "rgbd" and d.model == "resnet_grid"
    assert (d.header.stamp.sec, d.header.stamp.nanosec) == (stamp.sec, stamp.nanosec)
    assert rectangle_metric(d.rectangles[0], labels) and d.rectangles[0].has_pose

    # Colour only, and a region of interest around the labelled grasps.
    from sensor_msgs.msg import CameraInfo, Image, RegionOfInterest
    r = call(client, cli, request(depth=Image(), camera_info=CameraInfo()))
    assert r.success and r.detections.inputs == "rgb"
    assert not any(x.has_pose for x in r.detections.rectangles)
    xs = [p[0] for rect in labels for p in rect]
    ys = [p[1] for rect in labels for p in rect]
    x0, y0 = int(min(xs)) - 40, int(min(ys)) - 40
    roi = RegionOfInterest(x_offset=x0, y_offset=y0, width=int(max(xs)) + 40 - x0,
                           height=int(max(ys)) + 40 - y0)
    r = call(client, cli, request(roi=roi))
    assert r.success and len(r.detections.proposals) == 1
    assert rectangle_metric(r.detections.rectangles[0], labels)

    # Bad requests: refused with the reason, never a crash.
    small = image_msg(depth[::2, ::2].copy(), "32FC1", stamp)
    bad = {
        "encoding": request(rgb=image_msg(rgb, "yuv422", stamp)),
        "size": request(depth=small),
        "empty": request(rgb=Image()),
        "roi": request(roi=RegionOfInterest(x_offset=600, y_offset=0, width=100, height=50)),
        "camera_info": request(camera_info=camera_info_msg(320, 240, stamp)),
    }
    for what, req in bad.items():
        r = call(client, cli, req)
        assert not r.success and r.message, what
        assert not r.detections.rectangles, what
    assert "yuv422" in call(client, cli, bad["encoding"]).message
    assert node.alive()

    # A model swap while requests come in: every request is served, by the old model or the new.
    pc = AsyncParameterClient(client.node, "/grasp_detector")
    assert pc.wait_for_services(timeout_sec=20.0)
    swap = pc.set_parameters([Parameter("model", Parameter.Type.STRING, "graspnet")])
    models = []
    for _ in range(12):
        r = call(client, cli, request())
        assert r.success, r.message
        models.append(r.detections.model)
    rclpy.spin_until_future_complete(client.node, swap, timeout_sec=30.0)
    assert swap.result().results[0].successful
    models.append(call(client, cli, request()).detections.model)
    assert set(models) <= {"resnet_grid", "graspnet"} and models[-1] == "graspnet", models

"""grasp_node seen by a real ROS 2 client: rclpy from the ROS 2 Kilted wheels."""

import math
import os
import re
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from grasp_msgs.msg import GraspDetections, GraspRectangle
from sensor_msgs.msg import Image, RegionOfInterest

from harness import (REPO, camera_info_msg, cornell_frame, image_msg, raw_image,
                     rectangle_metric, stamp_of)

PARAMS = sorted((REPO / "params").glob("*.yaml"))
MODELS = ["resnet_grid", "resnet_unimodal", "resnet_multimodal", "graspnet"]


def frame_maker(rgb, depth, colour="rgb8", depth_encoding="32FC1", frame_id="camera_color_optical_frame"):
    if colour == "bgr8":
        rgb = rgb[:, :, ::-1]
    if depth_encoding == "16UC1":
        mm = np.nan_to_num(depth * 1000.0, nan=0.0)
        depth = np.clip(np.round(mm), 0, 65535).astype(np.uint16)
    h, w = depth.shape

    def make(stamp):
        return (image_msg(rgb, colour, stamp, frame_id), image_msg(depth, depth_encoding, stamp, frame_id),
                camera_info_msg(w, h, stamp, frame_id=frame_id))
    return make


def check_cornell_answer(client, d, stem, depth):
    _, _, labels = cornell_frame(stem)
    assert d.header.frame_id == "camera_color_optical_frame"
    assert d.inputs == "rgbd"
    assert d.rectangles, "no grasp"
    scores = [r.score for r in d.rectangles]
    assert scores == sorted(scores, reverse=True)
    best = d.rectangles[0]
    assert rectangle_metric(best, labels), f"{stem}: best grasp {best} misses every label"
    stamp = (d.header.stamp.sec, d.header.stamp.nanosec)
    aff = client.wait_for(client.affordances,
                          lambda m: (m.header.stamp.sec, m.header.stamp.nanosec) == stamp)
    assert aff is not None and (aff.width, aff.height, aff.encoding) == (640, 480, "mono8")
    pose = client.wait_for(client.poses, lambda m: (m.header.stamp.sec, m.header.stamp.nanosec) == stamp)
    assert pose is not None and best.has_pose
    # The table around the grasp (the frame's table is tilted, so its depth varies across it).
    x, y = int(round(best.x)), int(round(best.y))
    window = depth[max(0, y - 100):y + 100, max(0, x - 100):x + 100]
    table = float(np.nanmedian(window))
    z = pose.pose.position.z
    assert 0 < z < table + 0.02, f"grasp at z={z:.3f} m is not in front of the table at {table:.3f} m"
    assert table - z < 0.12, f"grasp at z={z:.3f} m floats far above the table at {table:.3f} m"
    assert 0.0 < best.opening_m < 0.3


@pytest.mark.parametrize("stem", ["pcd0100", "pcd0101"])
@pytest.mark.parametrize("colour,depth_encoding", [("rgb8", "32FC1"), ("bgr8", "16UC1")])
def test_cornell_frame_comes_back_graspable(start_node, client, stem, colour, depth_encoding):
    node = start_node()
    client.wait_matched(node)
    rgb, depth, _ = cornell_frame(stem)
    d = client.detect(frame_maker(rgb, depth, colour, depth_encoding))
    check_cornell_answer(client, d, stem, depth)


@pytest.mark.parametrize("stem", ["pcd0100", "pcd0101"])
def test_cornell_object_found_in_the_real_depth(start_node, client, stem):
    # depth_segment on the real sensor's depth: the object's crop, not the table's or the floor's.
    node = start_node("-p", "proposal_mode:=depth_segment")
    client.wait_matched(node)
    rgb, depth, labels = cornell_frame(stem)
    d = client.detect(frame_maker(rgb, depth))
    best = d.rectangles[0]
    p = d.proposals[best.proposal_index]
    assert p.x_offset <= best.x <= p.x_offset + p.width and p.y_offset <= best.y <= p.y_offset + p.height
    check_cornell_answer(client, d, stem, depth)


def set_params(client_node, target, params, timeout=20.0):
    pc = AsyncParameterClient(client_node, target)
    assert pc.wait_for_services(timeout_sec=timeout), "parameter services not found"
    future = pc.set_parameters(params)
    rclpy.spin_until_future_complete(client_node, future, timeout_sec=timeout)
    assert future.done(), "set_parameters timed out"
    return future.result().results


def get_param(client_node, target, name, timeout=20.0):
    pc = AsyncParameterClient(client_node, target)
    assert pc.wait_for_services(timeout_sec=timeout)
    future = pc.get_parameters([name])
    rclpy.spin_until_future_complete(client_node, future, timeout_sec=timeout)
    return future.result().values[0]


@pytest.mark.parametrize("params_file", PARAMS, ids=[p.stem for p in PARAMS])
def test_params_file_model_switch_and_bad_weights(start_node, client, params_file, tmp_path):
    model = yaml.safe_load(params_file.read_text())["grasp_detector"]["ros__parameters"]["model"]
    node = start_node("--params-file", str(params_file))
    client.wait_matched(node)
    assert get_param(client.node, "/grasp_detector", "model").string_value == model
    rgb, depth, _ = cornell_frame("pcd0100")
    make = frame_maker(rgb, depth)
    assert client.detect(make).model == model

    other = MODELS[(MODELS.index(model) + 1) % len(MODELS)]
    results = set_params(client.node, "/grasp_detector", [Parameter("model", value=other)])
    assert results[0].successful, results[0].reason
    client.detections.clear()
    assert client.detect(make).model == other

    results = set_params(client.node, "/grasp_detector",
                         [Parameter("weights", value="/nonexistent/model.bpk")])
    assert not results[0].successful
    assert "nonexistent" in results[0].reason
    assert get_param(client.node, "/grasp_detector", "weights").string_value == ""
    corrupt = tmp_path / "corrupt.bpk"
    corrupt.write_bytes(b"not a bundle" * 100)
    results = set_params(client.node, "/grasp_detector", [Parameter("weights", value=str(corrupt))])
    assert not results[0].successful and "corrupt.bpk" in results[0].reason
    for bad in [Parameter("top_k", value=0), Parameter("nms_iou", value=2.0),
                Parameter("proposal_mode", value="everywhere"), Parameter("qos_depth", value=9)]:
        results = set_params(client.node, "/grasp_detector", [bad])
        assert not results[0].successful, bad.name
    client.detections.clear()
    assert client.detect(make).model == other, "the old model must keep serving"
    assert node.alive()


def bad_inputs(stamp):
    """(what, rgb, depth) pairs that must each be refused without harm."""
    w, h = 64, 48
    good_rgb = np.full((h, w, 3), 128, np.uint8)
    good_depth = np.full((h, w), 0.8, np.float32)
    rgb = image_msg(good_rgb, "rgb8", stamp)
    depth = image_msg(good_depth, "32FC1", stamp)
    yield "encoding", image_msg(good_rgb, "yuv422", stamp), depth
    yield "depth encoding", rgb, image_msg(good_depth, "64FC1", stamp)
    yield "step", raw_image(w, h, "rgb8", w * 3 - 1, bytes(w * 3 * h), stamp), depth
    yield "data length", raw_image(w, h, "rgb8", w * 3, bytes(w * 3 * h - 7), stamp), depth
    yield "zero size", raw_image(0, 0, "rgb8", 0, b"", stamp), raw_image(0, 0, "32FC1", 0, b"", stamp)
    yield "oversized", raw_image(100000, 100000, "rgb8", 300000, b"", stamp), \
        raw_image(100000, 100000, "32FC1", 400000, b"", stamp)
    yield "size mismatch", image_msg(np.zeros((h, w + 2, 3), np.uint8), "rgb8", stamp), depth


def test_bad_inputs_leave_the_node_serving(start_node, client):
    node = start_node()
    client.wait_matched(node)
    rgb, depth, _ = cornell_frame("pcd0101")
    make = frame_maker(rgb, depth)
    before = client.detect(make)
    base = time.time_ns()
    for i, (what, bad_rgb, bad_depth) in enumerate(bad_inputs(stamp_of(base))):
        client.detections.clear()
        client.publish_frame(bad_rgb, bad_depth)
        client.spin_for(0.3)
        assert node.alive(), f"node died on {what}:\n{node.output()}"
        assert not client.detections, f"{what} produced detections"
        after = client.detect(make)
        assert after.rectangles[0].x == pytest.approx(before.rectangles[0].x, abs=1e-6), what
        assert after.rectangles[0].angle == pytest.approx(before.rectangles[0].angle, abs=1e-6), what
    log = node.output()
    assert "frame skipped" in log and "panic" not in log


def colour_only(rgb):
    """Frames of `rgb` with camera info and no depth image at all."""
    h, w = rgb.shape[:2]

    def make(stamp):
        return image_msg(rgb, "rgb8", stamp), None, camera_info_msg(w, h, stamp)
    return make


def check_colour_only_answer(client, d, width, height):
    """The output contract without depth: grasps ranked in image pixels, an affordance of the
    frame's size, and no 3D pose anywhere."""
    assert d.inputs == "rgb", d.inputs
    assert d.rectangles, f"{d.model}: no grasp from colour alone"
    scores = [r.score for r in d.rectangles]
    assert scores == sorted(scores, reverse=True)
    for r in d.rectangles:
        assert not r.has_pose and r.opening_m == 0.0 and r.plate_m == 0.0, r
        assert (r.pose.position.x, r.pose.position.y, r.pose.position.z) == (0.0, 0.0, 0.0), r
        assert all(math.isfinite(v) for v in (r.x, r.y, r.width, r.height, r.angle, r.score)), r
        assert 0 <= r.x < width and 0 <= r.y < height and r.width > 0 and r.height > 0, r
        assert r.proposal_index < len(d.proposals), r
    stamp = (d.header.stamp.sec, d.header.stamp.nanosec)
    aff = client.wait_for(client.affordances,
                          lambda m: (m.header.stamp.sec, m.header.stamp.nanosec) == stamp)
    assert aff is not None and (aff.width, aff.height, aff.encoding) == (width, height, "mono8")


def test_colour_only_every_model_without_a_depth_topic_then_depth_returns(start_node, client):
    # Nothing is ever published on depth/image: the first frame goes on alone after
    # depth_timeout, the rest after a 10 ms grace, through every shipped model.
    node = start_node()
    client.wait_matched(node)
    rgb, depth, _ = cornell_frame("pcd0100")
    h, w = depth.shape
    first = client.detect(colour_only(rgb), inputs=None)
    check_colour_only_answer(client, first, w, h)
    for model in MODELS:
        if model == first.model:
            continue
        results = set_params(client.node, "/grasp_detector", [Parameter("model", value=model)])
        assert results[0].successful, results[0].reason
        client.detections.clear()
        d = client.detect(colour_only(rgb), inputs=None)
        assert d.model == model
        check_colour_only_answer(client, d, w, h)
    client.spin_for(0.2)
    assert not client.poses, "a colour-only frame gave a grasp_pose"
    assert "no depth image within depth_timeout" in node.output()
    # Depth comes back: the same node, on its default model again (whose RGB-D answer on this
    # frame is known good), pairs again and the 3D grasp returns.
    results = set_params(client.node, "/grasp_detector", [Parameter("model", value=first.model)])
    assert results[0].successful, results[0].reason
    client.detections.clear()
    d = client.detect(frame_maker(rgb, depth), resend=1.0)
    check_cornell_answer(client, d, "pcd0100", depth)


def test_depth_without_a_valid_pixel_is_served_colour_only(start_node, client):
    # depth_segment has nothing to segment without depth: the centre crop instead.
    node = start_node("-p", "proposal_mode:=depth_segment")
    client.wait_matched(node)
    rgb, _, _ = cornell_frame("pcd0101")
    h, w = rgb.shape[:2]
    holes = np.full((h, w), np.nan, np.float32)
    for encoding in ["32FC1", "16UC1"]:  # NaN everywhere; 0 (no reading) everywhere
        client.detections.clear()
        d = client.detect(frame_maker(rgb, holes, depth_encoding=encoding), inputs=None)
        check_colour_only_answer(client, d, w, h)
        assert len(d.proposals) == 1, d.proposals
        p = d.proposals[0]
        assert abs(p.x_offset + p.width / 2 - w / 2) <= 1 and abs(p.y_offset + p.height / 2 - h / 2) <= 1, p
    client.spin_for(0.2)
    assert not client.poses, "a colour-only frame gave a grasp_pose"
    assert node.stop() == 0
    log = node.output()
    assert "the depth image has no valid pixel" in log
    counts = re.findall(r"processed (\d+) \(colour only (\d+)\)", log)
    assert counts, log
    processed, colour = map(int, counts[-1])
    assert processed == colour >= 2, counts[-1]


def test_depth_segment_gives_one_grasp_per_object(start_node, client):
    # A table 0.8 m away with three boxes of different colours standing on it.
    h, w = 480, 640
    depth = np.full((h, w), 0.8, np.float32)
    rgb = np.full((h, w, 3), 200, np.uint8)
    boxes = [((100, 150), (180, 230), (200, 40, 40)), ((300, 260), (360, 380), (40, 160, 40)),
             ((470, 90), (560, 150), (40, 40, 200))]
    for (x0, y0), (x1, y1), colour in boxes:
        depth[y0:y1, x0:x1] = 0.75
        rgb[y0:y1, x0:x1] = colour
    node = start_node("-p", "proposal_mode:=depth_segment", "-p", "max_per_proposal:=1",
                      "-p", "top_k:=10", "-p", "crop_size:=160.0", "-p", "publish_overlay:=true")
    client.wait_matched(node)
    d = client.detect(frame_maker(rgb, depth))
    assert len(d.proposals) == 3, d.proposals
    assert len(d.rectangles) == 3, d.rectangles
    hit = set()
    for r in d.rectangles:
        on = [i for i, ((x0, y0), (x1, y1), _) in enumerate(boxes)
              if x0 - 10 <= r.x <= x1 + 10 and y0 - 10 <= r.y <= y1 + 10]
        assert len(on) == 1, f"grasp at ({r.x:.0f}, {r.y:.0f}) is on no box"
        p = d.proposals[r.proposal_index]
        assert p.x_offset <= r.x <= p.x_offset + p.width and p.y_offset <= r.y <= p.y_offset + p.height
        hit.add(on[0])
    assert hit == {0, 1, 2}
    # A table farther than crop_depth: each box's least crop shrinks to what the box needs.
    results = set_params(client.node, "/grasp_detector", [Parameter("crop_depth", value=0.4)])
    assert results[0].successful, results[0].reason
    client.detections.clear()
    near = client.detect(frame_maker(rgb, depth))
    before = sorted(p.width for p in d.proposals)
    after = sorted(p.width for p in near.proposals)
    assert len(after) == 3 and all(a < b for a, b in zip(after, before)), (before, after)
    stamp = (d.header.stamp.sec, d.header.stamp.nanosec)
    overlay = client.wait_for(client.overlays,
                              lambda m: (m.header.stamp.sec, m.header.stamp.nanosec) == stamp)
    assert overlay is not None and (overlay.width, overlay.height, overlay.encoding) == (640, 480, "rgb8")
    drawn = np.frombuffer(bytes(overlay.data), np.uint8).reshape(480, 640, 3)
    assert (drawn != rgb).any(), "the overlay shows no grasp"


def test_custom_messages_round_trip_every_field(client):
    echo_bin = os.environ.get("GRASP_ECHO_BIN") or \
        Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target")) / "debug" / "examples" / "grasp_msgs_echo"
    proc = subprocess.Popen([str(echo_bin)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        pub = client.node.create_publisher(GraspDetections, "/grasp_echo/in", qos)
        got = []
        client.node.create_subscription(GraspDetections, "/grasp_echo/out", got.append, qos)
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(client.node, timeout_sec=0.05)
        assert pub.get_subscription_count() > 0, "echo did not match"
        msg = GraspDetections()
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1765000000, 123456789
        msg.header.frame_id = "camera_optical"
        msg.model = "resnet_multimodal"
        msg.inputs = "rgbd"
        for i in range(3):
            r = GraspRectangle(x=10.5 + i, y=-20.25, width=33.0, height=12.5, angle=-1.25 + i,
                               score=0.75, proposal_index=7 + i, has_pose=True,
                               opening_m=0.045, plate_m=0.0125 * (i + 1))
            r.pose.position.x, r.pose.position.y, r.pose.position.z = 0.1, -0.2, 0.9 + i
            r.pose.orientation.x, r.pose.orientation.y = 0.1, 0.2
            r.pose.orientation.z, r.pose.orientation.w = 0.3, 0.927
            msg.rectangles.append(r)
        msg.proposals = [RegionOfInterest(x_offset=5, y_offset=6, height=7, width=8, do_rectify=True),
                         RegionOfInterest(x_offset=1, y_offset=2, height=3, width=4, do_rectify=False)]
        deadline = time.monotonic() + 20
        while not got and time.monotonic() < deadline:
            pub.publish(msg)
            client.spin_for(0.5)
        assert got, "nothing came back"
        assert got[0] == msg
    finally:
        proc.send_signal(2)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_node_logs_reach_rosout(start_node, client):
    from rcl_interfaces.msg import Log
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    logs = []
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    client.node.create_subscription(Log, "/rosout", logs.append, qos)
    node = start_node()
    client.wait_matched(node)
    # A bad frame makes the node warn; the warning must reach /rosout from our node's name.
    # Best-effort camera topics may lose a frame, so the bad frame is sent until the node warns.
    def warned(m):
        return m.name == "grasp_detector" and m.level == Log.WARN and "yuv422" in m.msg
    warning = None
    deadline = time.monotonic() + 20
    while warning is None and time.monotonic() < deadline:
        stamp = stamp_of(time.time_ns())
        client.publish_frame(raw_image(4, 4, "yuv422", 8, bytes(32), stamp),
                             raw_image(4, 4, "32FC1", 16, bytes(64), stamp))
        warning = client.wait_for(logs, warned, timeout=1.0)
    assert warning is not None, [(m.name, m.msg) for m in logs]


def test_namespace_and_remapping_then_sigterm(start_node):
    import signal
    from harness import Client
    # The node in /robot, its colour topic remapped to an absolute camera topic.
    node = start_node("-r", "__ns:=/robot", "-r", "rgb/image:=/camera/color/image_raw")
    client = Client(name="grasp_ns_client", namespace="/robot")
    try:
        client.node.destroy_publisher(client.rgb)
        client.rgb = client.node.create_publisher(Image, "/camera/color/image_raw", 5)
        client.wait_matched(node)
        rgb, depth, _ = cornell_frame("pcd0100")
        d = client.detect(frame_maker(rgb, depth))
        assert d.rectangles and d.model
        assert "/robot/grasp_detector" in node.output()
    finally:
        client.destroy()
    node.proc.send_signal(signal.SIGTERM)
    assert node.proc.wait(timeout=10) == 0, node.output()
    assert "shutting down" in node.output()

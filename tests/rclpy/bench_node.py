#!/usr/bin/env python3
"""End-to-end benchmark of grasp_node with rclpy (a script, not a test).

Publishes 640x480 RGB-D frames (a real Cornell frame, rgb8 + 32FC1 + camera_info) at a fixed rate
and reports the latency from publishing to receiving the frame's GraspDetections (p50, p99),
the node's own detection time, frames processed and dropped, and the node's resident memory.

    source ~/.cache/grasp_detector/ros-venv/ros_env
    python tests/rclpy/bench_node.py --seconds 60 --rate 30 [-- extra ROS args for the node]

--all-interfaces runs both sides on every network interface instead of loopback only (the
node with `dds_interfaces: [all]`); --camera-all-interfaces only this side, the node keeps its
own setting (its default `[auto]`, or what the node arguments say); --node-netns NAME starts the
node in network namespace NAME (`tests/rclpy/netns.py` builds such hosts); --json PATH writes
the counts.
"""

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--all-interfaces", action="store_true")
    ap.add_argument("--camera-all-interfaces", action="store_true")
    ap.add_argument("--node-netns")
    ap.add_argument("--json")
    ap.add_argument("node_args", nargs="*", help="extra ROS arguments for grasp_node (after --)")
    args = ap.parse_args()

    os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
    wide = args.all_interfaces or args.camera_all_interfaces
    profile = "fastdds_all_interfaces.xml" if wide else "fastdds_loopback.xml"
    os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] = str(HERE / profile)
    import numpy as np
    import rclpy
    from harness import Client, NodeProcess, camera_info_msg, cornell_frame, image_msg, stamp_of

    node_args = list(args.node_args)
    if args.all_interfaces and not any(a.startswith("dds_interfaces:=") for a in node_args):
        node_args += ["-p", "dds_interfaces:=[all]"]
    rclpy.init()
    prefix = ("ip", "netns", "exec", args.node_netns) if args.node_netns else ()
    node = NodeProcess(*node_args, localhost_only=not wide, prefix=prefix)
    received = {}
    colour_only = []

    def on_detections(msg):
        received[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = time.time_ns()
        if msg.inputs != "rgbd":
            colour_only.append(msg)

    client = Client(name="grasp_bench", on_detections=on_detections, out_depth=50)
    try:
        client.wait_matched(node)
        rgb, depth, _ = cornell_frame("pcd0100")
        rgb_msg = image_msg(rgb, "rgb8", stamp_of(0))
        depth_msg = image_msg(depth, "32FC1", stamp_of(0))
        info = camera_info_msg(640, 480, stamp_of(0))
        sent = []
        rss = []
        period = 1.0 / args.rate
        start = time.monotonic()
        next_at = start
        last_rss = 0.0
        while time.monotonic() - start < args.seconds:
            now = time.monotonic()
            if now >= next_at:
                ns = time.time_ns()
                stamp = stamp_of(ns)
                for m in (rgb_msg, depth_msg, info):
                    m.header.stamp = stamp
                client.publish_frame(rgb_msg, depth_msg, info)
                sent.append((stamp.sec, stamp.nanosec, ns))
                next_at += period
            if now - last_rss >= 1.0:
                status = Path(f"/proc/{node.proc.pid}/status").read_text()
                rss.append(int(re.search(r"VmRSS:\s+(\d+)", status).group(1)) / 1024.0)
                if os.environ.get("BENCH_RSS_TRACE"):
                    print(f"rss {now - start:5.1f} s {rss[-1]:.0f} MiB", flush=True)
                last_rss = now
            rclpy.spin_once(client.node, timeout_sec=max(0.0, min(0.005, next_at - time.monotonic())))
        client.spin_for(2.0)
        lat = np.array([(received[(s, n)] - ns) / 1e6 for s, n, ns in sent if (s, n) in received])
        node.stop()
        log = node.output()
        mean = re.findall(r"mean detection ([0-9.]+) ms", log)
        counts = re.findall(r"frames: rgb (\d+) depth (\d+) processed (\d+) \(colour only (\d+)\) "
                            r"dropped (\d+) unpaired (\d+) waiting (\d+) skipped (\d+)", log)
        where = ("all interfaces" if args.all_interfaces else
                 "camera on all interfaces" if args.camera_all_interfaces else "loopback")
        print(f"published      {len(sent)} frames at {args.rate:.0f} Hz for {args.seconds:.0f} s "
              f"({where})")
        result = {"published": len(sent), "answered": len(lat), "colour_only": len(colour_only)}
        if counts:
            rgb_n, depth_n, processed, colour, dropped, unpaired, waiting, skipped = counts[-1]
            result.update(rgb=int(rgb_n), depth=int(depth_n), processed=int(processed),
                          dropped=int(dropped), unpaired=int(unpaired))
            print(f"node received  rgb {rgb_n}, depth {depth_n}; processed {processed} (colour only "
                  f"{colour}), dropped {dropped} (newer frame waiting), unpaired {unpaired}, "
                  f"waiting {waiting}, skipped {skipped}")
        print(f"detections     {len(lat)} received back ({len(sent) - len(lat)} frames without an answer, "
              f"{len(colour_only)} answered colour only)")
        if len(lat):
            print(f"latency        p50 {np.percentile(lat, 50):.1f} ms, p99 {np.percentile(lat, 99):.1f} ms, "
                  f"max {lat.max():.1f} ms (publish -> GraspDetections received)")
        split = re.findall(r"mean detection [0-9.]+ ms \((.*?) ms\)", log)
        if mean:
            print(f"detection      {float(mean[-1]):.1f} ms mean inside the node (conversion to publish)")
        if split:
            print(f"  per stage    {split[-1]} ms")
        if args.json:
            Path(args.json).write_text(json.dumps(result))
        if rss:
            print(f"node RSS       start {rss[0]:.0f} MiB, max {max(rss):.0f} MiB, end {rss[-1]:.0f} MiB")
    finally:
        node.stop()
        client.destroy()
        rclpy.shutdown()


if __name__ == "__main__":
    main()

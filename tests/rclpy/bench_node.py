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
import os
import sys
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
    from harness import (Client, FrameStream, NodeProcess, node_detection_ms, node_stats,
                         write_json)

    node_args = list(args.node_args)
    if args.all_interfaces and not any(a.startswith("dds_interfaces:=") for a in node_args):
        node_args += ["-p", "dds_interfaces:=[all]"]
    rclpy.init()
    prefix = ("ip", "netns", "exec", args.node_netns) if args.node_netns else ()
    node = NodeProcess(*node_args, localhost_only=not wide, prefix=prefix)
    stream = FrameStream(args.rate)
    client = Client(name="grasp_bench", on_detections=stream.on_detections, out_depth=50,
                    keep_outputs=False)
    def trace(t, mib):
        print(f"rss {t:5.1f} s {mib:.0f} MiB", flush=True)
    try:
        client.wait_matched(node)
        stream.run(client, node, args.seconds,
                   on_rss=trace if os.environ.get("BENCH_RSS_TRACE") else None)
        node.stop()
        log = node.output()
        lat = np.array(stream.latency_ms)
        rss = [mib for _, mib in stream.rss]
        sent = stream.published
        where = ("all interfaces" if args.all_interfaces else
                 "camera on all interfaces" if args.camera_all_interfaces else "loopback")
        print(f"published      {sent} frames at {args.rate:.0f} Hz for {args.seconds:.0f} s "
              f"({where})")
        result = {"published": sent, "answered": len(lat), "colour_only": stream.colour_only,
                  "unanswered": stream.unanswered()}
        c = node_stats(log)
        if c:
            result.update(rgb=c["rgb"], depth=c["depth"], processed=c["processed"],
                          dropped=c["dropped"], unpaired=c["unpaired"], lost_rgb=c["lost_rgb"],
                          lost_depth=c["lost_depth"])
            print(f"node received  rgb {c['rgb']}, depth {c['depth']}; processed {c['processed']} "
                  f"(colour only {c['colour_only']}), dropped {c['dropped']} (newer frame waiting), "
                  f"unpaired {c['unpaired']}, waiting {c['waiting']}, skipped {c['skipped']}; lost on the "
                  f"way rgb {c['lost_rgb']}, depth {c['lost_depth']}")
        print(f"detections     {len(lat)} received back ({sent - len(lat)} frames without an answer, "
              f"{stream.colour_only} answered colour only)")
        if len(lat):
            print(f"latency        p50 {np.percentile(lat, 50):.1f} ms, p99 {np.percentile(lat, 99):.1f} ms, "
                  f"max {lat.max():.1f} ms (publish -> GraspDetections received)")
        mean, split = node_detection_ms(log)
        if mean is not None:
            print(f"detection      {mean:.1f} ms mean inside the node (conversion to publish)")
        if split:
            print(f"  per stage    {split} ms")
        if args.json:
            write_json(args.json, result)
        if rss:
            print(f"node RSS       start {rss[0]:.0f} MiB, max {max(rss):.0f} MiB, end {rss[-1]:.0f} MiB")
    finally:
        node.stop()
        client.destroy()
        rclpy.shutdown()


if __name__ == "__main__":
    main()

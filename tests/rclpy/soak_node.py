#!/usr/bin/env python3
"""Soak of grasp_node with rclpy (a script, not a test): the default model served for an hour.

Publishes 640x480 rgb8 + 32FC1 + camera_info (a real Cornell frame) at 30 Hz on loopback and
checks that the node does not crash, that its resident memory after the first minute grows by
less than 5% (median of the second minute against the last five) and stays at most 150 MiB, that the p99 latency (publish -> GraspDetections
received) is within twice the p50, and that every frame is answered or counted by the node
(dropped for a newer frame, unpaired, skipped, or still waiting at the end).

    source ~/.cache/grasp_detector/ros-venv/ros_env
    python tests/rclpy/soak_node.py --minutes 60 --json soak.json [-- extra ROS args]

The JSON (rewritten every minute, `complete` false until the end) holds the frames sent,
answered and counted, the RSS (medians, maximum, end, one a minute), the growth, p50/p99 and
whether each limit held; the exit status is 0 only if all held.
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

RSS_LIMIT_MIB = 150.0
GROWTH_LIMIT = 0.05
P99_OVER_P50_LIMIT = 2.0
# A frame may be in the one-frame slot when the node stops: counted by no counter.
IN_SLOT = 1


def summary(stream, args, log, started, complete, crashed=None):
    import numpy as np
    from harness import node_detection_ms, node_stats

    lat = np.array(stream.latency_ms)
    rss = stream.rss
    rss_max = max(mib for _, mib in rss) if rss else None
    # The node gives freed memory back every 10 s, so RSS is a sawtooth: growth compares the
    # median of the second minute with that of the last five (of the last minute in short runs).
    end_t = rss[-1][0] if rss else 0.0
    tail = 300.0 if end_t >= 600.0 else 60.0
    second_minute = [mib for t, mib in rss if 60.0 <= t < 120.0]
    last = [mib for t, mib in rss if t >= max(120.0, end_t - tail)]
    rss_1min = float(np.median(second_minute)) if second_minute else None
    rss_last = float(np.median(last)) if last else None
    growth = (rss_last - rss_1min) / rss_1min if rss_1min and rss_last else None
    c = node_stats(log) or {}
    sent = stream.published
    answered = stream.answered()
    counted = sum(c.get(k, 0) for k in ("dropped", "unpaired", "skipped", "waiting"))
    p50 = float(np.percentile(lat, 50)) if len(lat) else None
    p99 = float(np.percentile(lat, 99)) if len(lat) else None
    mean, stages = node_detection_ms(log)
    out = {
        "complete": complete,
        "crashed": crashed,
        "minutes": args.minutes,
        "rate_hz": args.rate,
        "started_utc": started,
        "elapsed_s": round(rss[-1][0], 1) if rss else 0.0,
        "node_args": args.node_args,
        "frames": {
            "sent": sent,
            "answered": answered,
            "answered_colour_only": stream.colour_only,
            "node": c,
            "counted_not_answered": counted,
            # Sent frames neither answered nor counted by the node (lost on the way in or out).
            "unaccounted": sent - answered - counted,
        },
        "rss_mib": {
            "median_second_minute": rss_1min,
            "median_last_minutes": rss_last,
            "max": rss_max,
            "end": rss[-1][1] if rss else None,
            "growth_after_1_min": growth,
            # One sample a minute (the full trace is one a second).
            "per_minute": [round(mib, 1) for t, mib in rss[::60]],
        },
        "latency_ms": {
            "p50": p50,
            "p99": p99,
            "max": float(lat.max()) if len(lat) else None,
            "node_mean_detection": mean,
            "node_stages": stages,
        },
    }
    out["passed"] = {
        "no_crash": crashed is None,
        "rss_at_most_150_mib": rss_max is not None and rss_max <= RSS_LIMIT_MIB,
        "growth_under_5_percent": growth is not None and growth < GROWTH_LIMIT,
        "p99_within_2x_p50": p50 is not None and p99 <= P99_OVER_P50_LIMIT * p50,
        "every_frame_answered_or_counted": complete and sent - answered - counted <= IN_SLOT,
    }
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--json", default="soak.json", help="where the figures go (default soak.json)")
    ap.add_argument("node_args", nargs="*", help="extra ROS arguments for grasp_node (after --)")
    args = ap.parse_args()

    os.environ.setdefault("ROS_DOMAIN_ID", str(200 + os.getpid() % 30))
    os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] = str(HERE / "fastdds_loopback.xml")
    import rclpy
    from harness import Client, FrameStream, NodeProcess, write_json

    rclpy.init()
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    node = NodeProcess(*args.node_args)
    stream = FrameStream(args.rate)
    client = Client(name="grasp_soak", on_detections=stream.on_detections, out_depth=50,
                    keep_outputs=False)

    minutes_written = [0]

    def every_minute(t, mib):
        if t >= 60.0 * (minutes_written[0] + 1):
            minutes_written[0] += 1
            s = summary(stream, args, node.output(), started, complete=False)
            write_json(args.json, s)
            print(f"{t / 60:5.1f} min  rss {mib:.0f} MiB  sent {s['frames']['sent']}  answered "
                  f"{s['frames']['answered']}  p50 {s['latency_ms']['p50']:.1f} ms  p99 "
                  f"{s['latency_ms']['p99']:.1f} ms", flush=True)

    crashed = None
    try:
        client.wait_matched(node)
        try:
            stream.run(client, node, args.minutes * 60.0, on_rss=every_minute)
        except AssertionError as e:
            crashed = str(e)[-2000:]
        code = node.stop()
        if crashed is None and code not in (0, None):
            crashed = f"grasp_node exited with {code} when stopped"
        result = summary(stream, args, node.output(), started, complete=True, crashed=crashed)
        write_json(args.json, result)
        print(json.dumps(result, indent=2))
        return 0 if all(result["passed"].values()) else 1
    finally:
        node.stop()
        client.destroy()
        rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())

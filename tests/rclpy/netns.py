#!/usr/bin/env python3
"""Two hosts with several network interfaces, made of network namespaces and veth pairs (the
addresses exist only inside them), for DDS over real, non-loopback interfaces.

    node host  (lo; n0 10.231.1.1 LAN, default route; n1 10.231.2.1; n2 10.231.9.1)
    camera host (lo; c0 10.231.1.2 LAN, default route; c1 10.231.2.2)
    a third host on n2's network (10.231.9.2), like a docker bridge or a second robot LAN

The camera's links are shaped to 1 Gbit/s (tc tbf), as gigabit Ethernet: veths alone have no
line rate. Needs root, `ip` (netns, veth) and `tc`.

As a script, the full measurement (run once; figures in the report, not a test):

    sudo -E python tests/rclpy/netns.py --seconds 60 [--all]

runs tests/rclpy/bench_node.py on the camera host against the node on the node host.
"""

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
LAN_NODE = "10.231.1.1"


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], check=check, capture_output=True, text=True)


def unavailable():
    """Why the namespaces cannot be made here (None when they can)."""
    if os.geteuid() != 0:
        return "needs root (ip netns, veth, tc)"
    for tool in ("ip", "tc"):
        if shutil.which(tool) is None:
            return f"`{tool}` not found"
    probe = f"gdprobe{os.getpid()}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return "cannot add a network namespace: " + made.stderr.strip()
    try:
        veth = _ip("-n", probe, "link", "add", "p0", "type", "veth", "peer", "name", "p1", check=False)
        if veth.returncode != 0:
            return "cannot add a veth pair: " + veth.stderr.strip()
        tbf = subprocess.run(["ip", "netns", "exec", probe, "tc", "qdisc", "add", "dev", "p0", "root",
                              "tbf", "rate", "1gbit", "burst", "256kb", "latency", "20ms"],
                             capture_output=True, text=True)
        if tbf.returncode != 0:
            return "cannot shape a link with tc tbf: " + tbf.stderr.strip()
    finally:
        _ip("netns", "del", probe, check=False)
    return None


class TwoHosts:
    """The namespaces of the module docstring, removed again on exit."""

    def __init__(self, rate="1gbit"):
        tag = f"{os.getpid() % 100000}"
        self.node, self.camera, self.third = f"gdn{tag}", f"gdc{tag}", f"gdx{tag}"
        self.rate = rate

    def __enter__(self):
        try:
            self._build()
        except BaseException:
            self.__exit__()
            raise
        return self

    def _build(self):
        for ns in (self.node, self.camera, self.third):
            _ip("netns", "add", ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        links = [  # (node side, peer namespace, peer side, subnet)
            ("n0", self.camera, "c0", "10.231.1"),
            ("n1", self.camera, "c1", "10.231.2"),
            ("n2", self.third, "x0", "10.231.9"),
        ]
        for mine, peer_ns, theirs, net in links:
            _ip("link", "add", mine, "netns", self.node, "type", "veth", "peer", "name", theirs,
                "netns", peer_ns)
            _ip("-n", self.node, "addr", "add", f"{net}.1/24", "dev", mine)
            _ip("-n", peer_ns, "addr", "add", f"{net}.2/24", "dev", theirs)
            _ip("-n", self.node, "link", "set", mine, "up")
            _ip("-n", peer_ns, "link", "set", theirs, "up")
        _ip("-n", self.node, "route", "add", "default", "via", "10.231.1.2", "dev", "n0")
        _ip("-n", self.camera, "route", "add", "default", "via", LAN_NODE, "dev", "c0")
        for dev in ("c0", "c1"):
            subprocess.run(["ip", "netns", "exec", self.camera, "tc", "qdisc", "add", "dev", dev,
                            "root", "tbf", "rate", self.rate, "burst", "256kb", "latency", "20ms"],
                           check=True, capture_output=True)

    def __exit__(self, *exc):
        for ns in (self.node, self.camera, self.third):
            _ip("netns", "del", ns, check=False)

    def snmp(self, ns):
        """/proc/net/snmp of namespace `ns` as {"Udp.RcvbufErrors": n, "Ip.ReasmFails": n, ...}."""
        text = subprocess.run(["ip", "netns", "exec", ns, "cat", "/proc/net/snmp"], check=True,
                              capture_output=True, text=True).stdout
        lines = [line.split() for line in text.splitlines()]
        counters = {}
        for names, values in zip(lines[::2], lines[1::2]):
            proto = names[0].rstrip(":")
            counters.update({f"{proto}.{n}": int(v) for n, v in zip(names[1:], values[1:])})
        return counters

    def drops(self):
        """Where the kernel dropped packets: the node host's receive buffers, IP reassembly and
        input, the camera host's send buffers and link shaping, and the host-wide backlog of
        packets that veths hand to the receiving CPU (/proc/net/softnet_stat, every namespace)."""
        node, camera = self.snmp(self.node), self.snmp(self.camera)
        shaped = subprocess.run(["ip", "netns", "exec", self.camera, "tc", "-s", "qdisc", "show"],
                                check=True, capture_output=True, text=True).stdout
        backlog = sum(int(line.split()[1], 16)
                      for line in Path("/proc/net/softnet_stat").read_text().splitlines())
        return {
            "rcvbuf_errors": node["Udp.RcvbufErrors"],
            "node_udp_in_errors": node["Udp.InErrors"],
            "node_reassembly_fails": node["Ip.ReasmFails"],
            "node_ip_in_discards": node["Ip.InDiscards"],
            "camera_sndbuf_errors": camera["Udp.SndbufErrors"],
            "camera_shaper_dropped": sum(int(d) for d in re.findall(r"dropped (\d+)", shaped)),
            "backlog_dropped": backlog,
        }

    def bench(self, seconds, rate=30.0, node_args=(), timeout=None):
        """bench_node.py on the camera host, the node on the node host; its counts as a dict
        (with the kernel's drops during the run under "kernel_drops", see `drops`) and its printed
        report."""
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "bench.json"
            before = self.drops()
            cmd = ["ip", "netns", "exec", self.camera, sys.executable, str(HERE / "bench_node.py"),
                   "--seconds", str(seconds), "--rate", str(rate), "--camera-all-interfaces",
                   "--node-netns", self.node, "--json", str(out)]
            if node_args:
                cmd += ["--", *node_args]
            env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
            run = subprocess.run(cmd, capture_output=True, text=True, env=env,
                                 timeout=timeout or seconds + 120)
            report = run.stdout + run.stderr
            if run.returncode != 0 or not out.exists():
                raise RuntimeError(f"bench_node.py failed ({run.returncode}):\n{report}")
            result = json.loads(out.read_text())
            result["kernel_drops"] = {k: v - before[k] for k, v in self.drops().items()}
            return result, report


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--all", action="store_true", help="the node with dds_interfaces: [all]")
    args = ap.parse_args()
    why = unavailable()
    if why:
        sys.exit(f"netns.py: {why}")
    with TwoHosts() as hosts:
        node_args = ["-p", "dds_interfaces:=[all]"] if args.all else []
        result, report = hosts.bench(args.seconds, args.rate, node_args)
    print(report.rstrip())
    print(json.dumps(result))


if __name__ == "__main__":
    main()

"""grasp_detector as a ROS 2 package: a colcon workspace holding this repository builds the node
and grasp_msgs (colcon-ros-cargo, cargo-ament-build, colcon-ros from PyPI), and the installed
node, run from outside the checkout, finds its weights in the install space and serves grasps."""

import os
import shutil
import subprocess
from pathlib import Path

from harness import REPO, NodeProcess, camera_info_msg, cornell_frame, image_msg, rectangle_metric

CACHE = Path(os.environ.get("GRASP_CACHE_DIR", Path.home() / ".cache" / "grasp_detector"))
# Kept between runs (outside the clone), so that a warm run rebuilds only what changed.
WORKSPACE = CACHE / "colcon"


def tested_target_dir():
    """The cargo target directory of the node under test (None when not known)."""
    node_bin = os.environ.get("GRASP_NODE_BIN")
    return Path(node_bin).resolve().parents[1] if node_bin else None


def link(path, to):
    """Makes `path` a symbolic link to the directory `to`, replacing what was there."""
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.exists():
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.symlink_to(to, target_is_directory=True)


def build_workspace():
    link(WORKSPACE / "src" / "grasp_detector", REPO)
    # colcon-ros-cargo builds the package with `--target-dir <build-base>/grasp_detector`: the
    # tested build's own target directory there spares a second build of every dependency (the
    # same sources and dev profile; about 10 minutes from cold on 2 cores). Cargo does not hold
    # the directory's lock while `cargo test` runs its tests.
    target = tested_target_dir()
    if target is not None:
        link(WORKSPACE / "build" / "grasp_detector", target)
    env = {k: v for k, v in os.environ.items() if not k.startswith("CARGO_")}
    cmd = ["colcon", "build", "--base-paths", "src", "src/grasp_detector/msg",
           "--build-base", "build", "--install-base", "install"]
    done = subprocess.run(cmd, cwd=WORKSPACE, env=env, capture_output=True, text=True, timeout=2400)
    assert done.returncode == 0, f"colcon build failed:\n{done.stdout[-4000:]}\n{done.stderr[-4000:]}"
    return WORKSPACE / "install"


def test_colcon_workspace_builds_and_the_installed_node_serves(client, tmp_path):
    install = build_workspace()
    pkg = install / "grasp_detector"
    node_bin = pkg / "lib" / "grasp_detector" / "grasp_node"
    share = pkg / "share" / "grasp_detector"
    assert node_bin.is_file() and os.access(node_bin, os.X_OK)
    for f in ["package.xml", "launch/grasp_detector.launch.py", "params/resnet_grid.yaml",
              "params/graspnet.yaml", "weights/resnet_grid.bpk", "weights/graspnet.bpk"]:
        assert (share / f).is_file(), f
    assert (pkg / "share" / "ament_index" / "resource_index" / "packages" / "grasp_detector").is_file()
    msgs = install / "grasp_msgs" / "share" / "grasp_msgs"
    assert (msgs / "srv" / "DetectGrasps.srv").is_file() and (msgs / "msg" / "GraspDetections.msg").is_file()

    # Run from elsewhere, with nothing pointing at the checkout: the weights come from share/.
    env = {k: v for k, v in os.environ.items() if not k.startswith("CARGO_") and k != "GRASP_WEIGHTS_DIR"}
    proc = NodeProcess("--params-file", str(share / "params" / "resnet_grid.yaml"),
                       binary=str(node_bin), env=env, cwd=tmp_path, inherit_env=False)
    try:
        client.wait_matched(proc)
        rgb, depth, labels = cornell_frame("pcd0100")
        h, w = depth.shape
        d = client.detect(lambda stamp: (image_msg(rgb, "rgb8", stamp), image_msg(depth, "32FC1", stamp),
                                         camera_info_msg(w, h, stamp)))
        assert d.model == "resnet_grid" and rectangle_metric(d.rectangles[0], labels)
    finally:
        proc.stop()
    log = proc.output()
    assert f"from {share / 'weights' / 'resnet_grid.bpk'}" in log, log

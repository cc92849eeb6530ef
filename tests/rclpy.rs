//! Runs the rclpy tests (`tests/rclpy`, pytest) against the binaries this build made: the node
//! is only done when a real ROS 2 client sees it work. `.ci/ros_env.sh` makes (once) the Python
//! environment with the ROS 2 wheels and our message package.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    grasp_detector::files::in_repository("")
}

fn venv() -> PathBuf {
    if let Some(v) = std::env::var_os("GRASP_ROS_VENV") {
        return v.into();
    }
    let cache = std::env::var_os("GRASP_CACHE_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(std::env::var_os("HOME").expect("HOME is set"))
                .join(".cache/grasp_detector")
        });
    cache.join("ros-venv")
}

/// The examples folder beside this test binary (`target/debug/deps/rclpy-*`).
fn example(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    exe.parent()
        .and_then(Path::parent)
        .expect("target/debug")
        .join("examples")
        .join(name)
}

#[test]
fn rclpy_suite() {
    let setup = Command::new("bash")
        .arg(repo().join(".ci/ros_env.sh"))
        .status()
        .expect("run .ci/ros_env.sh");
    assert!(setup.success(), ".ci/ros_env.sh failed");
    let venv = venv();
    let echo = example("grasp_msgs_echo");
    let sros_camera = example("sros_camera");
    for e in [&echo, &sros_camera] {
        assert!(e.exists(), "{} not built", e.display());
    }
    let mut pytest = Command::new("bash");
    pytest
        .arg("-c")
        .arg(format!(
            "source '{}' && exec python -m pytest -q -p no:cacheprovider tests/rclpy",
            venv.join("ros_env").display()
        ))
        .current_dir(repo())
        .env("GRASP_NODE_BIN", env!("CARGO_BIN_EXE_grasp_node"))
        .env("GRASP_ECHO_BIN", &echo)
        .env("GRASP_SROS_CAMERA_BIN", &sros_camera);
    let out = pytest.output().expect("run pytest");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{text}");
    assert!(out.status.success(), "rclpy tests failed:\n{text}");
}

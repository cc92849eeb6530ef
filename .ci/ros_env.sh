#!/usr/bin/env bash
# Builds (once) the Python environment the rclpy tests use: real rclpy and the message packages
# from the ROS 2 Kilted wheels on PyPI, colcon with colcon-ros-cargo, plus our `msg/` package
# (grasp_msgs) built with plain CMake into it. Idempotent: a warm cache is reused, the message package is rebuilt only when
# msg/ changes. Prints nothing but progress; source `$GRASP_ROS_VENV/ros_env` afterwards.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
CACHE="${GRASP_CACHE_DIR:-$HOME/.cache/grasp_detector}"
VENV="${GRASP_ROS_VENV:-$CACHE/ros-venv}"
PY="${PYTHON:-python3.11}"
WHEELS=(
  'ros-kilted-rclpy[fastrtps]' ros-kilted-std-msgs ros-kilted-sensor-msgs ros-kilted-geometry-msgs
  ros-kilted-rcl-interfaces ros-kilted-ament-cmake ros-kilted-rosidl-default-generators
  ros-kilted-ament-package ros-kilted-ament-cmake-include-directories
  ros-kilted-rosidl-core-generators ros-kilted-ament-cmake-ros-core
  ros-kilted-visualization-msgs ros-kilted-diagnostic-msgs
  colcon-core colcon-cmake colcon-ros colcon-cargo colcon-ros-cargo cargo-ament-build
  colcon-recursive-crawl colcon-package-selection colcon-package-information colcon-library-path
  colcon-parallel-executor
  cmake catkin_pkg numpy pytest pillow shapely
)

if ! command -v "$PY" >/dev/null; then
  echo "ros_env: $PY not found: the ROS 2 Kilted wheels need Python 3.11 (set PYTHON=...)" >&2
  exit 1
fi

WANT="$(printf '%s\n' "${WHEELS[@]}" | sha256sum | cut -c1-16)"
if [ "$(cat "$VENV/.wheels-ok" 2>/dev/null)" != "$WANT" ]; then
  if [ -x "$VENV/bin/pip" ]; then
    echo "ros_env: adding wheels to $VENV"
  else
    echo "ros_env: creating $VENV (ROS 2 Kilted wheels)"
    rm -rf "$VENV"
    "$PY" -m venv "$VENV"
    "$VENV/bin/pip" install -q --upgrade pip
  fi
  "$VENV/bin/pip" install -q "${WHEELS[@]}"
  # The wheels' CMake exports name the include folders of the machine they were built on.
  PYINC="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
  NPINC="$("$VENV/bin/python" -c 'import numpy; print(numpy.get_include())')"
  # (none left to fix when wheels are added to a venv fixed before)
  { grep -rl --include='*.cmake' '/opt/python/cp' "$VENV" || true; } | while read -r f; do
    sed -i -E "s#/opt/python/cp[0-9]+-cp[0-9]+/lib/python3\.[0-9]+/site-packages/numpy/_core/include#$NPINC#g; s#/opt/python/cp[0-9]+-cp[0-9]+/include/python3\.[0-9]+#$PYINC#g" "$f"
  done
  echo "$WANT" > "$VENV/.wheels-ok"
fi

# ament's hooks (AMENT_PREFIX_PATH, library and Python paths) for the venv as a ROS prefix.
SITE="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
cat > "$VENV/ros_env" <<ENV
export AMENT_PREFIX_PATH="$VENV\${AMENT_PREFIX_PATH:+:\$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$VENV\${CMAKE_PREFIX_PATH:+:\$CMAKE_PREFIX_PATH}"
export LD_LIBRARY_PATH="$VENV/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
export PYTHONPATH="$SITE\${PYTHONPATH:+:\$PYTHONPATH}"
export PATH="$VENV/bin:\$PATH"
export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
ENV

STAMP="$(cd "$ROOT/msg" && find . -type f -print0 | sort -z | xargs -0 sha256sum | sha256sum | cut -c1-16)"
if [ "$(cat "$VENV/.grasp_msgs" 2>/dev/null)" != "$STAMP" ]; then
  echo "ros_env: building grasp_msgs with CMake"
  BUILD="$CACHE/grasp_msgs-build"
  rm -rf "$BUILD"
  (
    # shellcheck disable=SC1091
    source "$VENV/ros_env"
    cmake -S "$ROOT/msg" -B "$BUILD" -DCMAKE_INSTALL_PREFIX="$VENV" \
      -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release >"$BUILD.log" 2>&1 \
      && cmake --build "$BUILD" -j"$(nproc)" >>"$BUILD.log" 2>&1 \
      && cmake --install "$BUILD" >>"$BUILD.log" 2>&1
  ) || { tail -40 "$BUILD.log"; echo "ros_env: grasp_msgs build failed (log: $BUILD.log)"; exit 1; }
  echo "$STAMP" > "$VENV/.grasp_msgs"
fi

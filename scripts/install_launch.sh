#!/usr/bin/env bash
# Install the ROS 2 Jazzy launch system (ros2 launch) into this checkout's .venv from source.
#
#   scripts/install_launch.sh SRC
#
# SRC holds jazzy checkouts of github.com/ros2/{launch,launch_ros,rcl_interfaces,ros2cli,
# rosidl_runtime_py} (e.g. `git clone -b jazzy <url> SRC/launch` for each). There are no PyPI
# wheels of them; osrf-pycommon, lark, argcomplete, psutil and packaging come from PyPI.
# composition_interfaces (which launch_ros imports) builds into the venv with CMake, as
# scripts/setup.sh builds msg_schemas. Not needed by ued_ros or its CI: docs/LAUNCH.md.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
VPY="$VENV/bin/python"
SRC="$(cd "${1:?usage: scripts/install_launch.sh SRC (jazzy checkouts, see the header)}" && pwd)"
[[ -x "$VPY" ]] || { echo "error: no $VENV; run scripts/setup.sh first" >&2; exit 2; }
for repo in launch launch_ros rcl_interfaces ros2cli rosidl_runtime_py; do
  [[ -d "$SRC/$repo" ]] || { echo "error: $SRC/$repo is missing; allowed: a directory with" \
    "jazzy checkouts of launch launch_ros rcl_interfaces ros2cli rosidl_runtime_py" >&2; exit 2; }
done

echo "[launch] PyPI dependencies"
"$VPY" -m pip install -q osrf-pycommon lark argcomplete psutil packaging
echo "[launch] pure-Python packages from $SRC"
for pkg in launch/launch launch/launch_xml launch/launch_yaml launch_ros/launch_ros \
           rosidl_runtime_py ros2cli/ros2cli ros2cli/ros2pkg ros2cli/ros2node \
           ros2cli/ros2topic ros2cli/ros2param ros2cli/ros2service launch_ros/ros2launch; do
  "$VPY" -m pip install -q --no-deps --no-build-isolation "$SRC/$pkg"
done

echo "[launch] composition_interfaces (CMake) into $VENV"
"$VPY" "$ROOT/scripts/fix_wheel_cmake.py" "$VENV"
BUILD="$ROOT/build/composition_interfaces"
rm -rf "$BUILD"
mkdir -p "$BUILD"
(
  export AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV"
  cd "$BUILD"
  cmake "$SRC/rcl_interfaces/composition_interfaces" -DCMAKE_INSTALL_PREFIX="$VENV" \
    -DPython3_EXECUTABLE="$VPY" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release \
    > cmake.log 2>&1 || { cat cmake.log; exit 1; }
  make -j"$(nproc)" > make.log 2>&1 || { tail -50 make.log; exit 1; }
  make install > install.log 2>&1 || { tail -50 install.log; exit 1; }
)
"$VPY" -c 'import launch, launch_ros.actions, ros2launch, composition_interfaces.srv; print("[launch] ok")'

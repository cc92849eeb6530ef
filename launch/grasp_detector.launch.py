"""Launch grasp_detector's grasp_node (for users with a ROS 2 install and launch_ros).

In a colcon workspace (after `colcon build` and sourcing install/setup.bash):

    ros2 launch grasp_detector grasp_detector.launch.py \
        rgb:=/camera/color/image_raw depth:=/camera/aligned_depth_to_color/image_raw \
        camera_info:=/camera/color/camera_info

From a checkout, with grasp_node on PATH (cargo install --path .) or given with
node_executable:=..., run this file by its path: ros2 launch launch/grasp_detector.launch.py.
Without a depth camera, leave depth pointing at a topic nobody publishes: after the parameter
depth_timeout the frames are served colour only (GraspDetections.inputs "rgb", no 3D grasp).
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_PARAMS = os.path.join(HERE, "..", "params", "resnet_grid.yaml")


def generate_launch_description():
    args = [
        DeclareLaunchArgument("params_file", default_value=DEFAULT_PARAMS,
                              description="ROS 2 parameter file of the node (see params/)"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of the node"),
        DeclareLaunchArgument("rgb", default_value="/camera/color/image_raw",
                              description="colour image topic (rgb8, bgr8, rgba8, bgra8, mono8)"),
        DeclareLaunchArgument("depth", default_value="/camera/aligned_depth_to_color/image_raw",
                              description="registered depth topic (16UC1 mm or 32FC1 m)"),
        DeclareLaunchArgument("camera_info", default_value="/camera/color/camera_info",
                              description="camera info of the colour image"),
        DeclareLaunchArgument("node_executable", default_value="",
                              description="path of a grasp_node binary (default: the package's)"),
    ]
    return LaunchDescription(args + [OpaqueFunction(function=grasp_node)])


def grasp_node(context):
    """The package's grasp_node, or the binary node_executable names."""
    executable = LaunchConfiguration("node_executable").perform(context)
    where = {"executable": executable} if executable else {
        "package": "grasp_detector", "executable": "grasp_node"}
    return [Node(
        **where,
        name="grasp_detector",
        namespace=LaunchConfiguration("namespace"),
        parameters=[LaunchConfiguration("params_file")],
        remappings=[
            ("rgb/image", LaunchConfiguration("rgb")),
            ("depth/image", LaunchConfiguration("depth")),
            ("rgb/camera_info", LaunchConfiguration("camera_info")),
        ],
        output="screen",
        emulate_tty=True,
    )]

"""ROS 2 launch file: Livox MID-360 (livox_ros_driver2) with its topics under the robot namespace.

    ros2 launch robots/scout_mini/launch/mid360_scout.launch.py [config:=/path/MID360_config.json]

Publishes /scout/livox/lidar (sensor_msgs/PointCloud2, xfer_format 0) and /scout/livox/imu
(sensor_msgs/Imu) in frame ``livox_frame``, what the controller expects through
zenoh-bridge-ros2dds (keys scout/livox/lidar, scout/livox/imu). The parameters are those of the
driver's own launch_ROS2/msg_MID360_launch.py; the node is declared here instead of included
because its topic names may be absolute (/livox/lidar), which a pushed namespace would not move:
the remappings cover both forms. Runs on the robot computer (ROS 2 Humble or later with
livox_ros_driver2 built); nothing in this repository imports it, and it was not run here.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

NAMESPACE = "scout"


def generate_launch_description() -> LaunchDescription:
    share = get_package_share_directory("livox_ros_driver2")
    config = DeclareLaunchArgument(
        "config",
        default_value=os.path.join(share, "config", "MID360_config.json"),
        description="livox_ros_driver2 MID360_config.json (the LiDAR's and host's IP addresses)",
    )
    driver = Node(
        package="livox_ros_driver2",
        executable="livox_ros_driver2_node",
        name="livox_lidar_publisher",
        namespace=NAMESPACE,
        output="screen",
        parameters=[
            {
                "xfer_format": 0,  # sensor_msgs/PointCloud2 (1 would be the Livox custom message)
                "multi_topic": 0,  # one topic for the one LiDAR
                "data_src": 0,
                "publish_freq": 10.0,  # Hz, the MID-360's frame rate in the simulation
                "output_data_type": 0,
                "frame_id": "livox_frame",
                "lvx_file_path": "",
                "user_config_path": LaunchConfiguration("config"),
                "cmdline_input_bd_code": "livox0000000001",
            }
        ],
        remappings=[
            ("/livox/lidar", f"/{NAMESPACE}/livox/lidar"),
            ("/livox/imu", f"/{NAMESPACE}/livox/imu"),
            ("livox/lidar", f"/{NAMESPACE}/livox/lidar"),
            ("livox/imu", f"/{NAMESPACE}/livox/imu"),
        ],
    )
    return LaunchDescription([config, driver])

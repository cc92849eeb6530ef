<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>grasp_detector</name>
  <version>0.1.0</version>
  <description>A ROS 2 grasp detection node in pure Rust: RGB-D frames in, oriented grasp rectangles, affordance masks, 3D grasp poses and RViz markers out.</description>
  <maintainer email="grasp-detector@example.org">grasp_detector developers</maintainer>
  <license>MIT OR Apache-2.0</license>

  <!-- The node speaks DDS itself (ros2-client); these are the messages it exchanges. -->
  <exec_depend>grasp_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>

  <export>
    <build_type>ament_cargo</build_type>
  </export>
</package>

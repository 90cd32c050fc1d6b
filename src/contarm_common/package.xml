<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>contarm_common</name>
  <version>0.1.0</version>
  <description>What every contarm package shares, in plain Python: the arm description (config parsing and validation, tendon names, the shipped arm files), the AX-12 servo model and constants, the one TendonCommand check, command ages, the CLI parser, DDS domain claims, rosbag2 writing (recording.py); and in contarm_common.ros the few rclpy helpers (parameter declaration with descriptors, node main, an action client safe beside a spinning thread).</description>
  <maintainer email="maintainers@contarm.dev">contarm maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

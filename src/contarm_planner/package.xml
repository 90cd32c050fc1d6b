<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>contarm_planner</name>
  <version>0.1.0</version>
  <description>Path planning around spherical obstacles (control points and polynomials), path tracking open and closed loop, load and contact detection and compensation: planner_node (plan_path service, track_path action), the plan tool and the demo.</description>
  <maintainer email="maintainers@contarm.dev">contarm maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>contarm_interfaces</exec_depend>
  <exec_depend>contarm_common</exec_depend>
  <exec_depend>contarm_model</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

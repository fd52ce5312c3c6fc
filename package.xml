<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mfpm_ros</name>
  <version>0.1.0</version>
  <description>
    3D human pose and body mesh from 2D keypoints: an SMPLify-style fit with the MFPM
    orientation flip test and head term, as a ROS 2 node, an offline MCAP replay tool and a
    benchmark. Ships a licence-free SMPL-format body model and loads real SMPL files.
  </description>
  <maintainer email="mfpm-ros@users.noreply.github.com">mfpm_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- launch/mfpm.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- torch, smplx and mcap have no rosdep keys on Jazzy: `make venv` (or pip with
       requirements.txt) installs them; see README "In a ROS 2 workspace". -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

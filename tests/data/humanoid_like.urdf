<?xml version="1.0" encoding="UTF-8"?>
<!-- A humanoid-like tree for planecal's tests: the pelvis is the root, two legs, a torso with
     two arms and a head; a chain from a foot to a hand runs against the tree up the leg. -->
<robot name="humanoid_like">
  <material name="grey"><color rgba="0.6 0.6 0.6 1"/></material>
  <link name="pelvis">
    <inertial>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <mass value="8.0"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/>
    </inertial>
    <visual>
      <geometry><box size="0.3 0.2 0.1"/></geometry>
      <material name="grey"/>
    </visual>
  </link>
  <!-- left leg -->
  <link name="l_thigh"><visual><geometry><mesh filename="meshes/thigh.stl"/></geometry></visual></link>
  <link name="l_shin"><visual><geometry><mesh filename="meshes/shin.stl"/></geometry></visual></link>
  <link name="l_foot"><collision><geometry><box size="0.2 0.1 0.03"/></geometry></collision></link>
  <joint name="l_hip_roll" type="revolute">
    <origin xyz="0 0.09 -0.06" rpy="0 0 0"/>
    <parent link="pelvis"/>
    <child link="l_hip"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.5" upper="0.8" effort="100" velocity="5"/>
  </joint>
  <link name="l_hip"/>
  <joint name="l_hip_pitch" type="revolute">
    <origin xyz="0 0 -0.05"/>
    <parent link="l_hip"/>
    <child link="l_thigh"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="1.0" effort="100" velocity="5"/>
    <dynamics damping="0.5"/>
  </joint>
  <joint name="l_knee" type="revolute">
    <origin xyz="0.01 0 -0.38" rpy="0 0.05 0"/>
    <parent link="l_thigh"/>
    <child link="l_shin"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="2.5" effort="100" velocity="5"/>
  </joint>
  <joint name="l_ankle" type="revolute">
    <origin xyz="0 0 -0.37"/>
    <parent link="l_shin"/>
    <child link="l_foot"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="1.0" effort="60" velocity="5"/>
  </joint>
  <!-- right leg, mirrored -->
  <link name="r_hip"/>
  <link name="r_thigh"/>
  <link name="r_shin"/>
  <link name="r_foot"/>
  <joint name="r_hip_roll" type="revolute">
    <origin xyz="0 -0.09 -0.06" rpy="0 0 0"/>
    <parent link="pelvis"/>
    <child link="r_hip"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.8" upper="0.5" effort="100" velocity="5"/>
  </joint>
  <joint name="r_hip_pitch" type="revolute">
    <origin xyz="0 0 -0.05"/>
    <parent link="r_hip"/>
    <child link="r_thigh"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="1.0" effort="100" velocity="5"/>
  </joint>
  <joint name="r_knee" type="revolute">
    <origin xyz="0.01 0 -0.38" rpy="0 0.05 0"/>
    <parent link="r_thigh"/>
    <child link="r_shin"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="2.5" effort="100" velocity="5"/>
  </joint>
  <joint name="r_ankle" type="revolute">
    <origin xyz="0 0 -0.37"/>
    <parent link="r_shin"/>
    <child link="r_foot"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="1.0" effort="60" velocity="5"/>
  </joint>
  <!-- torso, head and arms -->
  <link name="torso"><visual><geometry><mesh filename="meshes/torso.dae" scale="0.001 0.001 0.001"/></geometry></visual></link>
  <link name="head"/>
  <joint name="waist_yaw" type="continuous">
    <origin xyz="0 0 0.12"/>
    <parent link="pelvis"/>
    <child link="torso"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="neck" type="revolute">
    <origin xyz="0 0 0.45"/>
    <parent link="torso"/>
    <child link="head"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.7" upper="0.7" effort="5" velocity="2"/>
  </joint>
  <link name="r_upper_arm"/>
  <link name="r_forearm"/>
  <link name="r_hand"><visual><geometry><sphere radius="0.04"/></geometry></visual></link>
  <link name="r_finger"/>
  <link name="r_thumb"/>
  <joint name="r_shoulder_pitch" type="revolute">
    <origin xyz="0 -0.2 0.38" rpy="0.2 0 0"/>
    <parent link="torso"/>
    <child link="r_upper_arm"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="3.0" effort="40" velocity="4"/>
  </joint>
  <joint name="r_elbow" type="revolute">
    <origin xyz="0 0 -0.28"/>
    <parent link="r_upper_arm"/>
    <child link="r_forearm"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="0" effort="40" velocity="4"/>
  </joint>
  <joint name="r_wrist" type="revolute">
    <origin xyz="0 0 -0.25" rpy="0 0 0.3"/>
    <parent link="r_forearm"/>
    <child link="r_hand"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5" upper="1.5" effort="10" velocity="4"/>
  </joint>
  <joint name="r_finger_joint" type="revolute">
    <origin xyz="0.03 0 -0.05"/>
    <parent link="r_hand"/>
    <child link="r_finger"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="1.2" effort="1" velocity="1"/>
  </joint>
  <joint name="r_thumb_joint" type="revolute">
    <origin xyz="-0.03 0 -0.05"/>
    <parent link="r_hand"/>
    <child link="r_thumb"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="1.2" effort="1" velocity="1"/>
    <mimic joint="r_finger_joint" multiplier="1" offset="0"/>
  </joint>
  <gazebo>
    <plugin name="controllers" filename="libgazebo_ros_control.so"/>
  </gazebo>
</robot>

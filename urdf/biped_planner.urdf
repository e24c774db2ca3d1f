<?xml version="1.0"?>
<robot name="biped_planner_7link">
<link name="base_link"/>
<link name="torso"><inertial><origin xyz="0 0 0.2839"/><mass value="21.25"/><inertia ixx="0.5709" ixy="0" ixz="0" iyy="0.5709" iyz="0" izz="0.5709"/></inertial><visual><origin xyz="0 0 0.2839"/><geometry><box size="0.06 0.16 0.5678"/></geometry></visual></link>
<joint name="torso_fixed" type="fixed"><parent link="base_link"/><child link="torso"/></joint>
<link name="left_femur"><inertial><origin xyz="0 0 -0.1395"/><mass value="2.5"/><inertia ixx="0.0649" ixy="0" ixz="0" iyy="0.0649" iyz="0" izz="0.0649"/></inertial><visual><origin xyz="0 0 -0.1395"/><geometry><cylinder length="0.279" radius="0.02"/></geometry></visual></link>
<link name="left_tibia"><inertial><origin xyz="0 0 -0.149"/><mass value="1"/><inertia ixx="0.0296" ixy="0" ixz="0" iyy="0.0296" iyz="0" izz="0.0296"/></inertial><visual><origin xyz="0 0 -0.149"/><geometry><cylinder length="0.298" radius="0.018"/></geometry></visual></link>
<link name="left_foot"><inertial><origin xyz="0 0 -0.035"/><mass value="0.75"/><inertia ixx="0.0025" ixy="0" ixz="0" iyy="0.0025" iyz="0" izz="0.0025"/></inertial><visual><origin xyz="0 0 -0.0175"/><geometry><box size="0.16 0.06 0.035"/></geometry></visual></link>
<joint name="left_hip" type="revolute"><parent link="base_link"/><child link="left_femur"/><origin xyz="0 0.05 0"/><axis xyz="0 1 0"/><limit lower="-1.4" upper="1.4" effort="200" velocity="20"/></joint>
<joint name="left_knee" type="revolute"><parent link="left_femur"/><child link="left_tibia"/><origin xyz="0 0 -0.279"/><axis xyz="0 1 0"/><limit lower="0" upper="2.2" effort="200" velocity="20"/></joint>
<joint name="left_ankle" type="revolute"><parent link="left_tibia"/><child link="left_foot"/><origin xyz="0 0 -0.298"/><axis xyz="0 1 0"/><limit lower="-0.9" upper="0.9" effort="200" velocity="20"/></joint>
<link name="right_femur"><inertial><origin xyz="0 0 -0.1395"/><mass value="2.5"/><inertia ixx="0.0649" ixy="0" ixz="0" iyy="0.0649" iyz="0" izz="0.0649"/></inertial><visual><origin xyz="0 0 -0.1395"/><geometry><cylinder length="0.279" radius="0.02"/></geometry></visual></link>
<link name="right_tibia"><inertial><origin xyz="0 0 -0.149"/><mass value="1"/><inertia ixx="0.0296" ixy="0" ixz="0" iyy="0.0296" iyz="0" izz="0.0296"/></inertial><visual><origin xyz="0 0 -0.149"/><geometry><cylinder length="0.298" radius="0.018"/></geometry></visual></link>
<link name="right_foot"><inertial><origin xyz="0 0 -0.035"/><mass value="0.75"/><inertia ixx="0.0025" ixy="0" ixz="0" iyy="0.0025" iyz="0" izz="0.0025"/></inertial><visual><origin xyz="0 0 -0.0175"/><geometry><box size="0.16 0.06 0.035"/></geometry></visual></link>
<joint name="right_hip" type="revolute"><parent link="base_link"/><child link="right_femur"/><origin xyz="0 -0.05 0"/><axis xyz="0 1 0"/><limit lower="-1.4" upper="1.4" effort="200" velocity="20"/></joint>
<joint name="right_knee" type="revolute"><parent link="right_femur"/><child link="right_tibia"/><origin xyz="0 0 -0.279"/><axis xyz="0 1 0"/><limit lower="0" upper="2.2" effort="200" velocity="20"/></joint>
<joint name="right_ankle" type="revolute"><parent link="right_tibia"/><child link="right_foot"/><origin xyz="0 0 -0.298"/><axis xyz="0 1 0"/><limit lower="-0.9" upper="0.9" effort="200" velocity="20"/></joint>
</robot>

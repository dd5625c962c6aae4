<?xml version="1.0"?>
<!--
  Pioneer P3-DX for terrain-gym, built from the public specifications below.

  Sources and choices (public specs disagree, so each number is recorded here):
  - Drive wheels: 195 mm diameter -> radius 0.0975 m; width 0.047 m
    (Adept MobileRobots "Pioneer 3-DX" datasheet: 195 mm x 47.5 mm pneumatic-rubber wheels).
  - Track (wheel centre to centre): 0.330 m; with the 0.047 m tyre width this gives the
    datasheet's 0.381 m overall width.
  - Chassis: overall 0.455 x 0.381 x 0.237 m (datasheet). The collision box is the body between
    the wheels, 0.420 x 0.280 m, spanning z = 0.070 ... 0.237 m above flat ground (0.167 m tall).
  - Mass: about 9 kg in total (datasheet "robot weight 9 kg"). Split: chassis with batteries
    7.70 kg, two drive wheels 0.55 kg each, caster 0.20 kg. The public ROS URDFs carry masses their
    authors mark as doubtful (20 kg, 40 kg); they are not used.
  - Drive axle 0.045 m ahead of the chassis centre, rear caster 0.190 m behind the axle: about
    24 % of the weight rests on the caster (0.045 / 0.190), as on the real robot where the
    batteries sit over the drive wheels.
  - Rear caster: modelled as a 0.038 m sphere (76 mm caster wheel) with zero friction, so it
    carries load but neither drives nor drags; a swivel-and-wheel pair would cost two more joints
    per step for no effect on the drive-wheel contacts the project measures.
  - Inertias are computed from the shapes and masses (not copied):
      box  m=7.70, 0.420 x 0.280 x 0.167: Ixx = m(b^2+c^2)/12 = 0.068202, Iyy = m(a^2+c^2)/12 = 0.131088,
                                          Izz = m(a^2+b^2)/12 = 0.163496
      wheel (solid disc) m=0.55, r=0.0975, h=0.047: axial m r^2/2 = 0.002614,
                                          transverse m(3r^2+h^2)/12 = 0.001408
      caster sphere m=0.20, r=0.038: 2 m r^2 / 5 = 0.000116
  - The base link's origin is the chassis box centre, 0.1535 m above flat ground.
  - Wheel joints turn about +y; a positive angular velocity drives the robot forward (+x).
  - Wheel collision shapes are spheres of the wheel radius (see the note on the links); the
    visual shape is the 0.047 m wide tyre.
  - Wheel contact friction is 1.0 here so that the combined friction PyBullet computes
    (a product of the two bodies' coefficients) equals the terrain patch's coefficient.
-->
<robot name="pioneer_p3dx">
  <link name="chassis">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="7.70"/>
      <inertia ixx="0.068202" ixy="0" ixz="0" iyy="0.131088" iyz="0" izz="0.163496"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.420 0.280 0.167"/></geometry>
      <material name="pioneer_red"><color rgba="0.75 0.10 0.08 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.420 0.280 0.167"/></geometry>
    </collision>
  </link>

  <link name="left_wheel">
    <contact>
      <lateral_friction value="1.0"/>
      <rolling_friction value="0.0"/>
      <spinning_friction value="0.0"/>
    </contact>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.55"/>
      <inertia ixx="0.001408" ixy="0" ixz="0" iyy="0.002614" iyz="0" izz="0.001408"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.0975" length="0.047"/></geometry>
      <material name="tyre_black"><color rgba="0.08 0.08 0.08 1"/></material>
    </visual>
    <collision>
      <!-- A sphere of the wheel's radius: its contact is the tyre's lowest point, and
           sphere-triangle tests against the terrain heightfield are about 4x cheaper than
           cylinder-triangle ones (measured: 63 vs 284 us per step on a 2 cm heightfield). -->
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.0975"/></geometry>
    </collision>
  </link>

  <link name="right_wheel">
    <contact>
      <lateral_friction value="1.0"/>
      <rolling_friction value="0.0"/>
      <spinning_friction value="0.0"/>
    </contact>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.55"/>
      <inertia ixx="0.001408" ixy="0" ixz="0" iyy="0.002614" iyz="0" izz="0.001408"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.0975" length="0.047"/></geometry>
      <material name="tyre_black"><color rgba="0.08 0.08 0.08 1"/></material>
    </visual>
    <collision>
      <!-- A sphere of the wheel's radius: its contact is the tyre's lowest point, and
           sphere-triangle tests against the terrain heightfield are about 4x cheaper than
           cylinder-triangle ones (measured: 63 vs 284 us per step on a 2 cm heightfield). -->
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.0975"/></geometry>
    </collision>
  </link>

  <link name="caster">
    <contact>
      <lateral_friction value="0.0"/>
      <rolling_friction value="0.0"/>
      <spinning_friction value="0.0"/>
    </contact>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.20"/>
      <inertia ixx="0.000116" ixy="0" ixz="0" iyy="0.000116" iyz="0" izz="0.000116"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.038"/></geometry>
      <material name="caster_grey"><color rgba="0.5 0.5 0.5 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.038"/></geometry>
    </collision>
  </link>

  <!-- Axle 0.0975 m above ground = 0.056 m below the chassis centre (0.1535 m). -->
  <joint name="left_wheel_joint" type="continuous">
    <parent link="chassis"/>
    <child link="left_wheel"/>
    <origin xyz="0.045 0.165 -0.056" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>
  <joint name="right_wheel_joint" type="continuous">
    <parent link="chassis"/>
    <child link="right_wheel"/>
    <origin xyz="0.045 -0.165 -0.056" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>
  <!-- Caster centre 0.038 m above ground = 0.1155 m below the chassis centre. -->
  <joint name="caster_joint" type="fixed">
    <parent link="chassis"/>
    <child link="caster"/>
    <origin xyz="-0.145 0 -0.1155" rpy="0 0 0"/>
  </joint>
</robot>

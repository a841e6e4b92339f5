<mujoco model="jaco_dial">
  <!-- Kinova Jaco 2 (6 arm hinges + 3 fingers) in front of a 10-key dial pad, primitive geoms only.
       Each arm body sits at the DH frame {i-1} of the previous joint (child pos = (a_i, 0, d_i), quat = Rx(alpha_i))
       and turns about its local z; the DH table and conventions are in pico_gym/envs/jaco_dial.py. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="pyramidal"/>
  <size memory="4M"/>
  <visual><global offwidth="1280" offheight="960"/><quality shadowsize="2048"/></visual>
  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="0.8 0.02 0.001" solref="0.004 1"/>
    <default class="arm"><joint damping="0.5" armature="0.4" limited="false"/><geom type="capsule" rgba="0.18 0.18 0.2 1" density="1000"/></default>
    <default class="ring"><geom type="cylinder" rgba="0.55 0.55 0.6 1" mass="0.01"/></default>
    <default class="finger"><joint damping="0.01" armature="0.01" range="-0.2 1.1" limited="true"/><geom type="capsule" size="0.009" rgba="0.25 0.25 0.28 1" mass="0.02" contype="2"/></default>
    <default class="key"><joint type="slide" axis="0 0 1" range="-0.018 0" stiffness="400" damping="4" armature="0.01" limited="true"/><geom type="box" mass="0.05" conaffinity="2"/></default>
    <default class="seg"><geom type="box" rgba="0.05 0.05 0.05 1" mass="0.0001" group="1"/></default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.78 0.7" rgb2="0.75 0.71 0.63" width="256" height="256"/>
    <material name="table" texture="grid" texrepeat="6 6"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.65 0.8" rgb2="0.1 0.1 0.15" width="256" height="256"/>
  </asset>
  <worldbody>
    <light pos="0.3 -0.5 2.0" dir="0 0.2 -1" diffuse="0.8 0.8 0.8" castshadow="true"/>
    <light pos="1.5 1.0 1.5" dir="-1 -0.6 -1" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <geom name="table" type="box" pos="0.35 0 -0.02" size="0.75 0.6 0.02" material="table"/>
    <geom name="arm_mount" type="cylinder" pos="0 0 0.005" size="0.07 0.005" rgba="0.3 0.3 0.32 1"/>
    <body name="link1" pos="0 0 0" childclass="arm" gravcomp="1">
      <joint name="joint_1" axis="0 0 1"/>
      <geom name="link1_geom" fromto="0 0 0 0 0 0.2755" size="0.045" mass="0.75"/>
      <geom class="ring" size="0.049 0.012" pos="0 0 0"/>
      <body name="link2" pos="0 0 0.2755" quat="0.707107 0.707107 0 0" childclass="arm" gravcomp="1">
        <joint name="joint_2" axis="0 0 1"/>
        <geom name="link2_geom" fromto="0 0 0 0.41 0 0" size="0.04" mass="0.85"/>
        <geom class="ring" size="0.044 0.012" pos="0 0 0"/>
        <body name="link3" pos="0.41 0 0" quat="0.000000 1.000000 0 0" childclass="arm" gravcomp="1">
          <joint name="joint_3" axis="0 0 1"/>
          <geom name="link3_geom" type="sphere" size="0.04" mass="0.3"/>
          <geom class="ring" size="0.044 0.012" pos="0 0 0"/>
          <body name="link4" pos="0 0 -0.0098" quat="0.707107 0.707107 0 0" childclass="arm" gravcomp="1">
            <joint name="joint_4" axis="0 0 1" damping="0.1" armature="0.08"/>
            <geom name="link4_geom" fromto="0 0 0 0 0 -0.250082" size="0.035" mass="0.6"/>
            <geom class="ring" size="0.039 0.012" pos="0 0 0"/>
            <body name="link5" pos="0 0 -0.250082" quat="0.866025 0.500000 0 0" childclass="arm" gravcomp="1">
              <joint name="joint_5" axis="0 0 1" damping="0.1" armature="0.08"/>
              <geom name="link5_geom" fromto="0 0 0 0 0 -0.085563" size="0.03" mass="0.4"/>
              <geom class="ring" size="0.034 0.012" pos="0 0 0"/>
              <body name="link6" pos="0 0 -0.085563" quat="0.866025 0.500000 0 0" childclass="arm" gravcomp="1">
                <joint name="joint_6" axis="0 0 1" damping="0.1" armature="0.08"/>
                <geom name="link6_geom" fromto="0 0 0 0 0 -0.202782" size="0.03" mass="0.4"/>
                <geom class="ring" size="0.034 0.012" pos="0 0 0"/>
                <body name="hand" pos="0 0 -0.202782" quat="0.000000 1.000000 0 0" gravcomp="1">
                  <geom name="palm" type="cylinder" fromto="0 0 -0.06 0 0 0.005" size="0.042" rgba="0.2 0.2 0.22 1" mass="0.5" contype="2"/>
                  <geom type="cylinder" fromto="0 0 -0.002 0 0 0.006" size="0.044" rgba="0.55 0.55 0.6 1" mass="0.01"/>
                  <site name="fingertip" pos="0 0 0.085" size="0.006" rgba="1 0.2 0.2 1"/>
                  <site name="palm_center" pos="0 0 0" size="0.004" rgba="0.2 1 0.2 0"/>
                  <body name="finger_1" pos="0.03 0 0" childclass="finger" gravcomp="1">
                    <joint name="finger_joint_1" type="hinge" axis="0 -1 0"/>
                    <geom name="finger_1_proximal" fromto="0 0 0 0 0 0.0468"/>
                    <geom name="finger_1_distal" fromto="0 0 0.0468 0 0 0.085" rgba="0.55 0.55 0.6 1"/>
                  </body>
                  <body name="finger_2" pos="-0.015 0.025981 0" childclass="finger" gravcomp="1">
                    <joint name="finger_joint_2" type="hinge" axis="0.866025 0.5 0"/>
                    <geom name="finger_2_proximal" fromto="0 0 0 0 0 0.0468"/>
                    <geom name="finger_2_distal" fromto="0 0 0.0468 0 0 0.085" rgba="0.55 0.55 0.6 1"/>
                  </body>
                  <body name="finger_3" pos="-0.015 -0.025981 0" childclass="finger" gravcomp="1">
                    <joint name="finger_joint_3" type="hinge" axis="-0.866025 0.5 0"/>
                    <geom name="finger_3_proximal" fromto="0 0 0 0 0 0.0468"/>
                    <geom name="finger_3_distal" fromto="0 0 0.0468 0 0 0.085" rgba="0.55 0.55 0.6 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <!-- Dial pad: key slots 0-8 row by row from the far row (x = 0.71 m), slot 9 nearest to the robot (x = 0.29 m).
         Contacts: only fingers and palm (contype 2) touch the key caps (conaffinity 2); everything else has none.
         The seven-segment glyph geoms of each key are shown/hidden per episode (alpha) by the env. -->
    <body name="pad" pos="0 0 0">
      <geom name="pad_frame" type="box" pos="0.5 0 0.0200" size="0.2900 0.2200 0.0200" rgba="0.28 0.3 0.34 1"/>
    </body>
    <body name="key_0" pos="0.71 0.14 0.0500" gravcomp="1">
      <joint name="key_joint_0" class="key"/>
      <geom name="key_0_cap" class="key" size="0.055 0.055 0.01" rgba="0.8 0.8 0.8 1"/>
      <site name="key_top_0" pos="0 0 0.01" size="0.005" rgba="0 0 0 0"/>
      <geom name="key_0_seg_a" class="seg" pos="-0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_0_seg_b" class="seg" pos="-0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_0_seg_c" class="seg" pos="0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_0_seg_d" class="seg" pos="0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_0_seg_e" class="seg" pos="0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_0_seg_f" class="seg" pos="-0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_0_seg_g" class="seg" pos="0 0 0.0106" size="0.0035 0.018 0.0006"/>
    </body>
    <body name="key_1" pos="0.71 0 0.0500" gravcomp="1">
      <joint name="key_joint_1" class="key"/>
      <geom name="key_1_cap" class="key" size="0.055 0.055 0.01" rgba="0.8 0.8 0.8 1"/>
      <site name="key_top_1" pos="0 0 0.01" size="0.005" rgba="0 0 0 0"/>
      <geom name="key_1_seg_a" class="seg" pos="-0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_1_seg_b" class="seg" pos="-0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_1_seg_c" class="seg" pos="0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_1_seg_d" class="seg" pos="0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_1_seg_e" class="seg" pos="0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_1_seg_f" class="seg" pos="-0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_1_seg_g" class="seg" pos="0 0 0.0106" size="0.0035 0.018 0.0006"/>
    </body>
    <body name="key_2" pos="0.71 -0.14 0.0500" gravcomp="1">
      <joint name="key_joint_2" class="key"/>
      <geom name="key_2_cap" class="key" size="0.055 0.055 0.01" rgba="0.8 0.8 0.8 1"/>
      <site name="key_top_2" pos="0 0 0.01" size="0.005" rgba="0 0 0 0"/>
      <geom name="key_2_seg_a" class="seg" pos="-0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_2_seg_b" class="seg" pos="-0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_2_seg_c" class="seg" pos="0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_2_seg_d" class="seg" pos="0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_2_seg_e" class="seg" pos="0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_2_seg_f" class="seg" pos="-0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_2_seg_g" class="seg" pos="0 0 0.0106" size="0.0035 0.018 0.0006"/>
    </body>
    <body name="key_3" pos="0.57 0.14 0.0500" gravcomp="1">
      <joint name="key_joint_3" class="key"/>
      <geom name="key_3_cap" class="key" size="0.055 0.055 0.01" rgba="0.8 0.8 0.8 1"/>
      <site name="key_top_3" pos="0 0 0.01" size="0.005" rgba="0 0 0 0"/>
      <geom name="key_3_seg_a" class="seg" pos="-0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_3_seg_b" class="seg" pos="-0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_3_seg_c" class="seg" pos="0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_3_seg_d" class="seg" pos="0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_3_seg_e" class="seg" pos="0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_3_seg_f" class="seg" pos="-0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_3_seg_g" class="seg" pos="0 0 0.0106" size="0.0035 0.018 0.0006"/>
    </body>
    <body name="key_4" pos="0.57 0 0.0500" gravcomp="1">
      <joint name="key_joint_4" class="key"/>
      <geom name="key_4_cap" class="key" size="0.055 0.055 0.01" rgba="0.8 0.8 0.8 1"/>
      <site name="key_top_4" pos="0 0 0.01" size="0.005" rgba="0 0 0 0"/>
      <geom name="key_4_seg_a" class="seg" pos="-0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_4_seg_b" class="seg" pos="-0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_4_seg_c" class="seg" pos="0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_4_seg_d" class="seg" pos="0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_4_seg_e" class="seg" pos="0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_4_seg_f" class="seg" pos="-0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_4_seg_g" class="seg" pos="0 0 0.0106" size="0.0035 0.018 0.0006"/>
    </body>
    <body name="key_5" pos="0.57 -0.14 0.0500" gravcomp="1">
      <joint name="key_joint_5" class="key"/>
      <geom name="key_5_cap" class="key" size="0.055 0.055 0.01" rgba="0.8 0.8 0.8 1"/>
      <site name="key_top_5" pos="0 0 0.01" size="0.005" rgba="0 0 0 0"/>
      <geom name="key_5_seg_a" class="seg" pos="-0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_5_seg_b" class="seg" pos="-0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_5_seg_c" class="seg" pos="0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_5_seg_d" class="seg" pos="0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_5_seg_e" class="seg" pos="0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_5_seg_f" class="seg" pos="-0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_5_seg_g" class="seg" pos="0 0 0.0106" size="0.0035 0.018 0.0006"/>
    </body>
    <body name="key_6" pos="0.43 0.14 0.0500" gravcomp="1">
      <joint name="key_joint_6" class="key"/>
      <geom name="key_6_cap" class="key" size="0.055 0.055 0.01" rgba="0.8 0.8 0.8 1"/>
      <site name="key_top_6" pos="0 0 0.01" size="0.005" rgba="0 0 0 0"/>
      <geom name="key_6_seg_a" class="seg" pos="-0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_6_seg_b" class="seg" pos="-0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_6_seg_c" class="seg" pos="0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_6_seg_d" class="seg" pos="0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_6_seg_e" class="seg" pos="0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_6_seg_f" class="seg" pos="-0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_6_seg_g" class="seg" pos="0 0 0.0106" size="0.0035 0.018 0.0006"/>
    </body>
    <body name="key_7" pos="0.43 0 0.0500" gravcomp="1">
      <joint name="key_joint_7" class="key"/>
      <geom name="key_7_cap" class="key" size="0.055 0.055 0.01" rgba="0.8 0.8 0.8 1"/>
      <site name="key_top_7" pos="0 0 0.01" size="0.005" rgba="0 0 0 0"/>
      <geom name="key_7_seg_a" class="seg" pos="-0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_7_seg_b" class="seg" pos="-0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_7_seg_c" class="seg" pos="0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_7_seg_d" class="seg" pos="0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_7_seg_e" class="seg" pos="0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_7_seg_f" class="seg" pos="-0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_7_seg_g" class="seg" pos="0 0 0.0106" size="0.0035 0.018 0.0006"/>
    </body>
    <body name="key_8" pos="0.43 -0.14 0.0500" gravcomp="1">
      <joint name="key_joint_8" class="key"/>
      <geom name="key_8_cap" class="key" size="0.055 0.055 0.01" rgba="0.8 0.8 0.8 1"/>
      <site name="key_top_8" pos="0 0 0.01" size="0.005" rgba="0 0 0 0"/>
      <geom name="key_8_seg_a" class="seg" pos="-0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_8_seg_b" class="seg" pos="-0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_8_seg_c" class="seg" pos="0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_8_seg_d" class="seg" pos="0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_8_seg_e" class="seg" pos="0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_8_seg_f" class="seg" pos="-0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_8_seg_g" class="seg" pos="0 0 0.0106" size="0.0035 0.018 0.0006"/>
    </body>
    <body name="key_9" pos="0.29 0 0.0500" gravcomp="1">
      <joint name="key_joint_9" class="key"/>
      <geom name="key_9_cap" class="key" size="0.055 0.055 0.01" rgba="0.8 0.8 0.8 1"/>
      <site name="key_top_9" pos="0 0 0.01" size="0.005" rgba="0 0 0 0"/>
      <geom name="key_9_seg_a" class="seg" pos="-0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_9_seg_b" class="seg" pos="-0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_9_seg_c" class="seg" pos="0.015 0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_9_seg_d" class="seg" pos="0.03 0 0.0106" size="0.0035 0.018 0.0006"/>
      <geom name="key_9_seg_e" class="seg" pos="0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_9_seg_f" class="seg" pos="-0.015 -0.018 0.0106" size="0.015 0.0035 0.0006"/>
      <geom name="key_9_seg_g" class="seg" pos="0 0 0.0106" size="0.0035 0.018 0.0006"/>
    </body>
  </worldbody>
  <!-- Joint velocity servos (gear 1): ctrl = target joint speed in rad/s within ctrlrange (the env scales its
       normalized action [-1, 1] by the upper ctrlrange, so ctrlrange is the max speed per joint); torque =
       kv (ctrl - qvel), clamped to forcerange (N m). Gravity is compensated by gravcomp, so ctrl 0 holds still. -->
  <actuator>
    <velocity name="servo_1" joint="joint_1" kv="40" ctrlrange="-0.5 0.5" forcerange="-30 30"/>
    <velocity name="servo_2" joint="joint_2" kv="40" ctrlrange="-0.5 0.5" forcerange="-30 30"/>
    <velocity name="servo_3" joint="joint_3" kv="40" ctrlrange="-0.5 0.5" forcerange="-30 30"/>
    <velocity name="servo_4" joint="joint_4" kv="5" ctrlrange="-0.5 0.5" forcerange="-8 8"/>
    <velocity name="servo_5" joint="joint_5" kv="5" ctrlrange="-0.5 0.5" forcerange="-8 8"/>
    <velocity name="servo_6" joint="joint_6" kv="5" ctrlrange="-0.5 0.5" forcerange="-8 8"/>
    <velocity name="finger_servo_1" joint="finger_joint_1" kv="0.5" ctrlrange="-0.5 0.5" forcerange="-1 1"/>
    <velocity name="finger_servo_2" joint="finger_joint_2" kv="0.5" ctrlrange="-0.5 0.5" forcerange="-1 1"/>
    <velocity name="finger_servo_3" joint="finger_joint_3" kv="0.5" ctrlrange="-0.5 0.5" forcerange="-1 1"/>
  </actuator>
</mujoco>

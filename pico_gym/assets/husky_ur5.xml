<!--
  Clearpath Husky + UR5 + Robotiq-2F-85-style gripper, a table and a cube.
  Built from primitive geoms only (no meshes). World frame: x forward (towards
  the table), z up, origin on the floor under the Husky's centre.

  Husky: 0.99 x 0.67 x 0.39 m, 50 kg, four 0.33 m wheels (wheelbase 0.51 m,
  track 0.555 m). The base is fixed to the world (no free joint) and the
  wheels are bodies without joints: this task does not drive.
  UR5: standard DH (d1 = 0.089159, a2 = -0.425, a3 = -0.39225, d4 = 0.10915,
  d5 = 0.09465, d6 = 0.0823; alpha = pi/2, 0, 0, pi/2, -pi/2, 0). Body i is
  DH frame i-1 rotated by joint i about its z axis; the next body sits at
  (a_i, 0, d_i) rotated by Rx(alpha_i). The base is mounted yawed by pi so the
  zero configuration points forward. Link tubes are drawn with the real UR5's
  shoulder/elbow offsets along the joint axes (visual only; the kinematics is
  the DH chain). Arm and gripper bodies are gravity compensated.
  Collisions: only the cube, the fingers/palm, the table, the Husky top and the
  floor have contype/conaffinity set; the arm links never collide.
-->
<mujoco model="husky_ur5_reach_grasp_lift">
  <compiler angle="radian" autolimits="true" inertiafromgeom="auto"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <size memory="2M"/>

  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
    <quality shadowsize="2048"/>
    <global offwidth="1280" offheight="960"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.7 0.9" rgb2="0.95 0.95 1" width="64" height="64"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.42 0.44 0.46" rgb2="0.36 0.38 0.40" width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8" reflectance="0.05"/>
    <material name="husky_yellow" rgba="0.98 0.76 0.05 1" specular="0.3"/>
    <material name="husky_black" rgba="0.09 0.09 0.09 1"/>
    <material name="tyre" rgba="0.05 0.05 0.05 1"/>
    <material name="hub" rgba="0.45 0.45 0.45 1"/>
    <material name="ur_grey" rgba="0.78 0.79 0.81 1" specular="0.5"/>
    <material name="ur_blue" rgba="0.30 0.52 0.78 1" specular="0.4"/>
    <material name="ur_dark" rgba="0.20 0.22 0.25 1"/>
    <material name="gripper_black" rgba="0.12 0.12 0.13 1"/>
    <material name="gripper_grey" rgba="0.6 0.6 0.62 1"/>
    <material name="pad" rgba="0.25 0.25 0.25 1"/>
    <material name="wood" rgba="0.62 0.45 0.28 1"/>
    <material name="cube" rgba="0.85 0.12 0.10 1"/>
    <material name="target" rgba="0.1 0.85 0.2 0.35"/>
  </asset>

  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="1 0.005 0.0001"/>
    <default class="collider">
      <!-- bit 1: moving things that touch (cube, fingers, palm); bit 2: static surfaces -->
      <geom contype="1" conaffinity="1"/>
    </default>
    <default class="static_surface">
      <geom contype="2" conaffinity="1"/>
    </default>
    <default class="ur5_joint">
      <joint axis="0 0 1" range="-6.2832 6.2832" damping="1" armature="0.1"/>
    </default>
    <default class="wrist_joint">
      <joint axis="0 0 1" range="-6.2832 6.2832" damping="0.2" armature="0.03"/>
    </default>
    <default class="finger">
      <joint type="slide" axis="0 1 0" range="0 0.0425" damping="0.5" armature="0.01"/>
    </default>
    <default class="pad">
      <geom contype="1" conaffinity="1" condim="4" friction="1.5 0.02 0.0002" solref="0.004 1" solimp="0.95 0.99 0.001" material="pad"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="1.0 -1.0 3.0" dir="-0.3 0.3 -1" directional="true" diffuse="0.55 0.55 0.55" castshadow="true"/>
    <geom name="floor" class="static_surface" type="plane" size="4 4 0.05" material="floor"/>

    <!-- ===================== Clearpath Husky (fixed base) ===================== -->
    <body name="husky_base" pos="0 0 0">
      <inertial pos="0 0 0.22" mass="42" diaginertia="1.1 2.3 2.9"/>
      <geom name="husky_chassis" type="box" pos="0 0 0.215" size="0.40 0.19 0.095" material="husky_black"/>
      <geom name="husky_cover" type="box" pos="0 0 0.33" size="0.42 0.335 0.04" material="husky_yellow"/>
      <geom name="husky_cover_front" type="box" pos="0.395 0 0.29" size="0.025 0.335 0.045" material="husky_yellow"/>
      <geom name="husky_cover_rear" type="box" pos="-0.395 0 0.29" size="0.025 0.335 0.045" material="husky_yellow"/>
      <geom name="husky_top_plate" class="static_surface" type="box" pos="0 0 0.38" size="0.31 0.23 0.01" material="husky_black"/>
      <geom name="husky_rail_left" type="box" pos="0 0.21 0.392" size="0.30 0.012 0.006" material="ur_dark"/>
      <geom name="husky_rail_right" type="box" pos="0 -0.21 0.392" size="0.30 0.012 0.006" material="ur_dark"/>
      <geom name="husky_bumper_front" type="box" pos="0.465 0 0.20" size="0.03 0.30 0.035" material="husky_black"/>
      <geom name="husky_bumper_rear" type="box" pos="-0.465 0 0.20" size="0.03 0.30 0.035" material="husky_black"/>
      <!-- wheels: bodies without joints (the base does not drive in this task) -->
      <body name="wheel_front_left" pos="0.256 0.2775 0.165">
        <inertial pos="0 0 0" mass="2" diaginertia="0.016 0.027 0.016"/>
        <geom name="tyre_fl" type="cylinder" size="0.165 0.055" quat="0.7071068 0.7071068 0 0" material="tyre"/>
        <geom type="cylinder" size="0.07 0.057" quat="0.7071068 0.7071068 0 0" material="hub"/>
      </body>
      <body name="wheel_front_right" pos="0.256 -0.2775 0.165">
        <inertial pos="0 0 0" mass="2" diaginertia="0.016 0.027 0.016"/>
        <geom name="tyre_fr" type="cylinder" size="0.165 0.055" quat="0.7071068 0.7071068 0 0" material="tyre"/>
        <geom type="cylinder" size="0.07 0.057" quat="0.7071068 0.7071068 0 0" material="hub"/>
      </body>
      <body name="wheel_rear_left" pos="-0.256 0.2775 0.165">
        <inertial pos="0 0 0" mass="2" diaginertia="0.016 0.027 0.016"/>
        <geom name="tyre_rl" type="cylinder" size="0.165 0.055" quat="0.7071068 0.7071068 0 0" material="tyre"/>
        <geom type="cylinder" size="0.07 0.057" quat="0.7071068 0.7071068 0 0" material="hub"/>
      </body>
      <body name="wheel_rear_right" pos="-0.256 -0.2775 0.165">
        <inertial pos="0 0 0" mass="2" diaginertia="0.016 0.027 0.016"/>
        <geom name="tyre_rr" type="cylinder" size="0.165 0.055" quat="0.7071068 0.7071068 0 0" material="tyre"/>
        <geom type="cylinder" size="0.07 0.057" quat="0.7071068 0.7071068 0 0" material="hub"/>
      </body>

      <!-- ===================== UR5 (standard DH chain) ===================== -->
      <body name="ur5_base" pos="0.25 0 0.39" quat="0 0 0 1">
        <inertial pos="0 0 0.03" mass="4" diaginertia="0.0061 0.0061 0.0056"/>
        <geom type="cylinder" pos="0 0 0.015" size="0.075 0.015" material="ur_dark"/>
        <geom type="cylinder" pos="0 0 0.045" size="0.06 0.02" material="ur_grey"/>
        <body name="shoulder_link" gravcomp="1">
          <joint name="shoulder_pan" class="ur5_joint"/>
          <inertial pos="0 0 0.06" mass="3.7" diaginertia="0.0102 0.0102 0.0067"/>
          <geom type="cylinder" pos="0 0 0.07" size="0.06 0.025" material="ur_blue"/>
          <geom type="capsule" fromto="0 0 0.06 0 0 0.089159" size="0.058" material="ur_grey"/>
          <body name="upper_arm_link" pos="0 0 0.089159" quat="0.7071068 0.7071068 0 0" gravcomp="1">
            <joint name="shoulder_lift" class="ur5_joint"/>
            <inertial pos="-0.2125 0 0.136" mass="8.39" diaginertia="0.0151 0.134 0.134"/>
            <geom type="cylinder" fromto="0 0 0.05 0 0 0.19" size="0.06" material="ur_grey"/>
            <geom type="cylinder" fromto="0 0 0.175 0 0 0.195" size="0.061" material="ur_blue"/>
            <geom type="capsule" fromto="-0.06 0 0.136 -0.37 0 0.136" size="0.045" material="ur_grey"/>
            <geom type="cylinder" fromto="-0.425 0 0.08 -0.425 0 0.175" size="0.055" material="ur_grey"/>
            <body name="forearm_link" pos="-0.425 0 0" gravcomp="1">
              <joint name="elbow" class="ur5_joint"/>
              <inertial pos="-0.196 0 0.016" mass="2.28" diaginertia="0.0041 0.031 0.031"/>
              <geom type="cylinder" fromto="0 0 -0.005 0 0 0.08" size="0.05" material="ur_grey"/>
              <geom type="cylinder" fromto="0 0 -0.02 0 0 -0.004" size="0.051" material="ur_blue"/>
              <geom type="capsule" fromto="-0.05 0 0.016 -0.35 0 0.016" size="0.036" material="ur_grey"/>
              <body name="wrist_1_link" pos="-0.39225 0 0" gravcomp="1">
                <joint name="wrist_1" class="wrist_joint"/>
                <inertial pos="0 0 0.09" mass="1.22" diaginertia="0.0025 0.0025 0.0022"/>
                <geom type="cylinder" fromto="0 0 -0.01 0 0 0.075" size="0.04" material="ur_grey"/>
                <geom type="cylinder" fromto="0 0 0.075 0 0 0.1" size="0.041" material="ur_blue"/>
                <body name="wrist_2_link" pos="0 0 0.10915" quat="0.7071068 0.7071068 0 0" gravcomp="1">
                  <joint name="wrist_2" class="wrist_joint"/>
                  <inertial pos="0 0 0.07" mass="1.22" diaginertia="0.0025 0.0025 0.0022"/>
                  <geom type="cylinder" fromto="0 0 0.0 0 0 0.07" size="0.04" material="ur_grey"/>
                  <geom type="cylinder" fromto="0 0 0.06 0 0 0.085" size="0.041" material="ur_blue"/>
                  <body name="wrist_3_link" pos="0 0 0.09465" quat="0.7071068 -0.7071068 0 0" gravcomp="1">
                    <joint name="wrist_3" class="wrist_joint"/>
                    <inertial pos="0 0 0.06" mass="0.19" diaginertia="0.000132 0.000132 0.00018"/>
                    <geom type="cylinder" fromto="0 0 0.0 0 0 0.07" size="0.04" material="ur_grey"/>
                    <geom type="cylinder" fromto="0 0 0.07 0 0 0.0823" size="0.032" material="ur_dark"/>
                    <site name="flange" pos="0 0 0.0823" size="0.005"/>

                    <!-- ============ Robotiq 2F-85 style gripper (fingers slide along y) ============ -->
                    <body name="gripper_base" pos="0 0 0.0823" gravcomp="1">
                      <inertial pos="0 0 0.05" mass="0.9" diaginertia="0.0009 0.0009 0.0006"/>
                      <geom type="cylinder" pos="0 0 0.006" size="0.0375 0.006" material="gripper_black"/>
                      <geom name="palm" class="collider" type="box" pos="0 0 0.05" size="0.025 0.043 0.038" material="gripper_black"/>
                      <geom type="cylinder" fromto="0 0 0.012 0 0 0.075" size="0.033" material="gripper_black"/>
                      <geom type="box" pos="0 0 0.092" size="0.014 0.06 0.006" material="gripper_grey"/>
                      <site name="grasp_site" pos="0 0 0.146" size="0.006" rgba="1 0.5 0 0.8" group="3"/>
                      <body name="left_finger" pos="0 0 0" gravcomp="1">
                        <joint name="left_finger" class="finger"/>
                        <inertial pos="0 0.02 0.13" mass="0.05" diaginertia="0.00002 0.00002 0.00001"/>
                        <geom name="left_knuckle" type="box" pos="0 0.045 0.105" size="0.011 0.006 0.02" material="gripper_grey"/>
                        <geom name="left_link" class="collider" type="box" pos="0 0.018 0.112" size="0.011 0.034 0.004" material="gripper_black"/>
                        <geom type="box" pos="0 0.0125 0.139" size="0.011 0.0025 0.027" material="gripper_black"/>
                        <geom name="left_pad" class="pad" type="box" pos="0 0.005 0.146" size="0.011 0.005 0.019"/>
                      </body>
                      <body name="right_finger" pos="0 0 0" gravcomp="1">
                        <joint name="right_finger" class="finger" axis="0 -1 0"/>
                        <inertial pos="0 -0.02 0.13" mass="0.05" diaginertia="0.00002 0.00002 0.00001"/>
                        <geom name="right_knuckle" type="box" pos="0 -0.045 0.105" size="0.011 0.006 0.02" material="gripper_grey"/>
                        <geom name="right_link" class="collider" type="box" pos="0 -0.018 0.112" size="0.011 0.034 0.004" material="gripper_black"/>
                        <geom type="box" pos="0 -0.0125 0.139" size="0.011 0.0025 0.027" material="gripper_black"/>
                        <geom name="right_pad" class="pad" type="box" pos="0 -0.005 0.146" size="0.011 0.005 0.019"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- ===================== table and cube ===================== -->
    <body name="table" pos="0.85 0 0">
      <geom name="table_top" class="static_surface" type="box" pos="0 0 0.385" size="0.30 0.45 0.015" material="wood"/>
      <geom type="box" pos="0.27 0.42 0.185" size="0.02 0.02 0.185" material="wood"/>
      <geom type="box" pos="0.27 -0.42 0.185" size="0.02 0.02 0.185" material="wood"/>
      <geom type="box" pos="-0.27 0.42 0.185" size="0.02 0.02 0.185" material="wood"/>
      <geom type="box" pos="-0.27 -0.42 0.185" size="0.02 0.02 0.185" material="wood"/>
    </body>

    <body name="cube" pos="0.72 0 0.425">
      <freejoint name="cube"/>
      <geom name="cube" class="collider" type="box" size="0.025 0.025 0.025" mass="0.1" condim="4" friction="1.5 0.02 0.0002" material="cube"/>
    </body>

    <!-- lift target marker (visual only, moved by the env) -->
    <site name="target" pos="0.72 0 0.6" size="0.02" type="sphere" material="target"/>
  </worldbody>

  <contact>
    <exclude body1="left_finger" body2="right_finger"/>
  </contact>

  <actuator>
    <!-- arm: the velocity command (rad/s) is integrated into a position target (act) tracked by a stiff servo -->
    <intvelocity name="shoulder_pan" joint="shoulder_pan" kp="2000" kv="120" ctrlrange="-3.141592653589793 3.141592653589793" actrange="-6.2832 6.2832" forcerange="-150 150"/>
    <intvelocity name="shoulder_lift" joint="shoulder_lift" kp="2000" kv="120" ctrlrange="-3.141592653589793 3.141592653589793" actrange="-6.2832 6.2832" forcerange="-150 150"/>
    <intvelocity name="elbow" joint="elbow" kp="2000" kv="100" ctrlrange="-3.141592653589793 3.141592653589793" actrange="-6.2832 6.2832" forcerange="-150 150"/>
    <intvelocity name="wrist_1" joint="wrist_1" kp="300" kv="8" ctrlrange="-3.141592653589793 3.141592653589793" actrange="-6.2832 6.2832" forcerange="-28 28"/>
    <intvelocity name="wrist_2" joint="wrist_2" kp="300" kv="8" ctrlrange="-3.141592653589793 3.141592653589793" actrange="-6.2832 6.2832" forcerange="-28 28"/>
    <intvelocity name="wrist_3" joint="wrist_3" kp="300" kv="8" ctrlrange="-3.141592653589793 3.141592653589793" actrange="-6.2832 6.2832" forcerange="-28 28"/>
    <!-- fingers: position servo on each finger's travel (m) with a 0.1 s first-order filter on the target -->
    <position name="left_finger" joint="left_finger" kp="200" kv="5" timeconst="0.1" ctrlrange="0 0.0425" forcerange="-8 8"/>
    <position name="right_finger" joint="right_finger" kp="200" kv="5" timeconst="0.1" ctrlrange="0 0.0425" forcerange="-8 8"/>
  </actuator>

  <sensor>
    <!-- the grasp site's pose and velocity, computed by MuJoCo in C as part of mj_step (one contiguous block of
         sensordata read by the observation; values are those of the last substep's forward pass, like site_xpos) -->
    <framepos name="grip_pos" objtype="site" objname="grasp_site"/>
    <framexaxis name="grip_x" objtype="site" objname="grasp_site"/>
    <frameyaxis name="grip_y" objtype="site" objname="grasp_site"/>
    <framelinvel name="grip_vel" objtype="site" objname="grasp_site"/>
  </sensor>
</mujoco>

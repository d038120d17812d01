<!--
  The MLSH humanoid course: a flat floor, a movable crawl ceiling and a humanoid with the classic
  17-actuator structure and dimensions (Tassa, Erez & Todorov 2012; the body of Humanoid-v5: same
  bodies, geoms, masses, joint axes, ranges, stiffness, damping and motor gears), written for this
  project. Two deliberate differences: both knees have stiffness 1 and both hip_y joints armature
  0.01 (the classic gives the right knee 0 and the right hip_y 0.008, a left/right asymmetry), and the
  unused hip-knee fixed tendons are left out. Physics options are Humanoid-v5's (RK4, dt 3 ms, PGS).

  Collision bitmasks (a pair collides when contype1 & conaffinity2 or contype2 & conaffinity1):
    floor    contype 1  conaffinity 1
    body     contype 1  conaffinity 3  (parts collide with the floor, each other and the ceiling)
    ceiling  contype 2  conaffinity 0  (collides with the body only, never with the floor)
  The ceiling is a mocap body: the env moves it through data.mocap_pos. Its default position
  (parked, 50 m up) is far from every other geom, so while parked the broadphase never pairs it.
-->
<mujoco model="mlsh_humanoid_course">
  <compiler angle="degree" inertiafromgeom="true" autolimits="true"/>
  <option timestep="0.003" integrator="RK4" solver="PGS" iterations="50"/>

  <visual>
    <map fogstart="3" fogend="5"/>
    <quality shadowsize="1024"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.4 0.5 0.6" rgb2="0 0 0" width="64" height="64"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.1 0.15 0.2" rgb2="0.75 0.8 0.8" width="64" height="64"/>
    <material name="floor" texture="grid" texrepeat="40 40" reflectance="0.2"/>
    <material name="skin" rgba="0.8 0.6 0.4 1"/>
    <material name="ceiling" rgba="0.8 0.25 0.2 0.4" emission="0.5"/>
  </asset>

  <default>
    <joint type="hinge" armature="1" damping="1"/>
    <geom contype="1" conaffinity="3" condim="1" margin="0.001" material="skin"/>
    <motor ctrlrange="-0.4 0.4"/>
    <default class="trunk">
      <joint armature="0.02" damping="5"/>
    </default>
    <default class="hip">
      <joint armature="0.01" damping="5"/>
    </default>
    <default class="knee">
      <joint armature="0.006" stiffness="1" range="-160 -2"/>
    </default>
    <default class="shoulder">
      <joint stiffness="1"/>
    </default>
    <default class="elbow">
      <joint armature="0.0028" range="-90 50"/>
    </default>
  </default>

  <worldbody>
    <light directional="true" pos="0 0 1.3" dir="0 0 -1.3" diffuse="1 1 1" specular="0.1 0.1 0.1"/>
    <geom name="floor" type="plane" size="40 40 0.125" material="floor" contype="1" conaffinity="1"
          condim="3" friction="1 0.1 0.1"/>

    <!-- the crawl ceiling: a block 30 m long (x) and 20 m wide (y) whose bottom face, at 0.8 m, is the
         height limit. It reaches up to 3 m, out of the body's reach, so nothing can climb on top.
         The collision block is in geom group 3 (not drawn); what is drawn is a translucent copy only
         6 m wide (no collisions), so that the side camera, 4.5 m off the body, is outside it. The env
         puts the ceiling behind the body (crawl) or parks it (walk). -->
    <body name="ceiling" mocap="true" pos="0 0 50">
      <geom name="ceiling" type="box" size="15 10 1.1" group="3" rgba="0 0 0 0" density="0"
            contype="2" conaffinity="0" condim="3"/>
      <geom name="ceiling_visual" type="box" size="15 3 1.1" material="ceiling" density="0"
            contype="0" conaffinity="0"/>
    </body>

    <body name="torso" pos="0 0 1.4">
      <freejoint name="root"/>
      <camera name="track" mode="trackcom" pos="0 -4.5 -0.3" xyaxes="1 0 0 0 0 1"/>
      <geom name="torso" type="capsule" fromto="0 -0.07 0  0 0.07 0" size="0.07"/>
      <geom name="head" type="sphere" pos="0 0 0.19" size="0.09"/>
      <geom name="upper_waist" type="capsule" fromto="-0.01 -0.06 -0.12  -0.01 0.06 -0.12" size="0.06"/>

      <body name="lower_waist" pos="-0.01 0 -0.26" quat="1 0 -0.002 0">
        <geom name="lower_waist" type="capsule" fromto="0 -0.06 0  0 0.06 0" size="0.06"/>
        <joint name="abdomen_z" class="trunk" pos="0 0 0.065" axis="0 0 1" range="-45 45" stiffness="20"/>
        <joint name="abdomen_y" class="trunk" pos="0 0 0.065" axis="0 1 0" range="-75 30" stiffness="10"/>

        <body name="pelvis" pos="0 0 -0.165" quat="1 0 -0.002 0">
          <joint name="abdomen_x" class="trunk" pos="0 0 0.1" axis="1 0 0" range="-35 35" stiffness="10"/>
          <geom name="pelvis" type="capsule" fromto="-0.02 -0.07 0  -0.02 0.07 0" size="0.09"/>

          <body name="right_thigh" pos="0 -0.1 -0.04">
            <joint name="right_hip_x" class="hip" axis="1 0 0" range="-25 5" stiffness="10"/>
            <joint name="right_hip_z" class="hip" axis="0 0 1" range="-60 35" stiffness="10"/>
            <joint name="right_hip_y" class="hip" axis="0 1 0" range="-110 20" stiffness="20"/>
            <geom name="right_thigh" type="capsule" fromto="0 0 0  0 0.01 -0.34" size="0.06"/>
            <body name="right_shin" pos="0 0.01 -0.403">
              <joint name="right_knee" class="knee" pos="0 0 0.02" axis="0 -1 0"/>
              <geom name="right_shin" type="capsule" fromto="0 0 0  0 0 -0.3" size="0.049"/>
              <body name="right_foot" pos="0 0 -0.45">
                <geom name="right_foot" type="sphere" pos="0 0 0.1" size="0.075"/>
              </body>
            </body>
          </body>

          <body name="left_thigh" pos="0 0.1 -0.04">
            <joint name="left_hip_x" class="hip" axis="-1 0 0" range="-25 5" stiffness="10"/>
            <joint name="left_hip_z" class="hip" axis="0 0 -1" range="-60 35" stiffness="10"/>
            <joint name="left_hip_y" class="hip" axis="0 1 0" range="-110 20" stiffness="20"/>
            <geom name="left_thigh" type="capsule" fromto="0 0 0  0 -0.01 -0.34" size="0.06"/>
            <body name="left_shin" pos="0 -0.01 -0.403">
              <joint name="left_knee" class="knee" pos="0 0 0.02" axis="0 -1 0"/>
              <geom name="left_shin" type="capsule" fromto="0 0 0  0 0 -0.3" size="0.049"/>
              <body name="left_foot" pos="0 0 -0.45">
                <geom name="left_foot" type="sphere" pos="0 0 0.1" size="0.075"/>
              </body>
            </body>
          </body>
        </body>
      </body>

      <body name="right_upper_arm" pos="0 -0.17 0.06">
        <joint name="right_shoulder1" class="shoulder" axis="2 1 1" range="-85 60" armature="0.0068"/>
        <joint name="right_shoulder2" class="shoulder" axis="0 -1 1" range="-85 60" armature="0.0051"/>
        <geom name="right_upper_arm" type="capsule" fromto="0 0 0  0.16 -0.16 -0.16" size="0.04"/>
        <body name="right_lower_arm" pos="0.18 -0.18 -0.18">
          <joint name="right_elbow" class="elbow" axis="0 -1 1"/>
          <geom name="right_lower_arm" type="capsule" fromto="0.01 0.01 0.01  0.17 0.17 0.17" size="0.031"/>
          <geom name="right_hand" type="sphere" pos="0.18 0.18 0.18" size="0.04"/>
        </body>
      </body>

      <body name="left_upper_arm" pos="0 0.17 0.06">
        <joint name="left_shoulder1" class="shoulder" axis="2 -1 1" range="-60 85" armature="0.0068"/>
        <joint name="left_shoulder2" class="shoulder" axis="0 1 1" range="-60 85" armature="0.0051"/>
        <geom name="left_upper_arm" type="capsule" fromto="0 0 0  0.16 0.16 -0.16" size="0.04"/>
        <body name="left_lower_arm" pos="0.18 0.18 -0.18">
          <joint name="left_elbow" class="elbow" axis="0 -1 -1"/>
          <geom name="left_lower_arm" type="capsule" fromto="0.01 -0.01 0.01  0.17 -0.17 0.17" size="0.031"/>
          <geom name="left_hand" type="sphere" pos="0.18 -0.18 0.18" size="0.04"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="abdomen_y" joint="abdomen_y" gear="100"/>
    <motor name="abdomen_z" joint="abdomen_z" gear="100"/>
    <motor name="abdomen_x" joint="abdomen_x" gear="100"/>
    <motor name="right_hip_x" joint="right_hip_x" gear="100"/>
    <motor name="right_hip_z" joint="right_hip_z" gear="100"/>
    <motor name="right_hip_y" joint="right_hip_y" gear="300"/>
    <motor name="right_knee" joint="right_knee" gear="200"/>
    <motor name="left_hip_x" joint="left_hip_x" gear="100"/>
    <motor name="left_hip_z" joint="left_hip_z" gear="100"/>
    <motor name="left_hip_y" joint="left_hip_y" gear="300"/>
    <motor name="left_knee" joint="left_knee" gear="200"/>
    <motor name="right_shoulder1" joint="right_shoulder1" gear="25"/>
    <motor name="right_shoulder2" joint="right_shoulder2" gear="25"/>
    <motor name="right_elbow" joint="right_elbow" gear="25"/>
    <motor name="left_shoulder1" joint="left_shoulder1" gear="25"/>
    <motor name="left_shoulder2" joint="left_shoulder2" gear="25"/>
    <motor name="left_elbow" joint="left_elbow" gear="25"/>
  </actuator>
</mujoco>

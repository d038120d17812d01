<!-- Shared settings of every Ant world (included by each world file).
     Collision bitmasks: the ant's geoms have contype=1 conaffinity=0 and every world geom (floor,
     walls, blocks) contype=0 conaffinity=1, so the only pairs MuJoCo tests are ant-vs-world: no
     ant-ant, wall-floor or wall-wall pairs. Markers and the enemy have both 0 (never collide). -->
<mujoco>
  <compiler angle="degree" coordinate="local" inertiafromgeom="true"/>
  <option integrator="RK4" timestep="0.01"/>
  <size njmax="500" nconmax="100"/>
  <visual>
    <global offwidth="640" offheight="640"/>
    <quality shadowsize="1024"/>
    <map znear="0.05"/>
  </visual>
  <default>
    <joint armature="1" damping="1" limited="true"/>
    <geom condim="3" contype="1" conaffinity="0" density="5.0" friction="1 0.5 0.5" margin="0.01"
          rgba="0.8 0.6 0.4 1"/>
    <default class="world">
      <geom contype="0" conaffinity="1" rgba="0.75 0.2 0.2 1"/>
    </default>
    <default class="marker">
      <geom contype="0" conaffinity="0" group="1"/>
      <site group="1"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.22 0.3 0.38" rgb2="0.17 0.23 0.3" width="256"
             height="256" mark="edge" markrgb="0.3 0.38 0.46"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0.05"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.7 0.85" rgb2="0.1 0.12 0.15" width="256"
             height="256"/>
  </asset>
</mujoco>

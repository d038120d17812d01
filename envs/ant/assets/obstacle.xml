<!-- Ant obstacle course: the floor [-2, 18] x [-2, 18] m inside four walls; start at the origin
     (bottom left), goal region [13, 18] x [13, 18] (green, top right). Wall A (y = 5, x from -2 to 8)
     blocks the straight way up and wall B (x = 11, y from -2 to 9) the straight way right: the way
     is right, then up through the gap between them, then right. All walls are in the world body
     (MuJoCo's midphase culls the far ones by their boxes; every extra body would cost in each step).
     The enemy is a mocap body (moved by the env, never collides); the translucent disc around it is
     its chase radius. -->
<mujoco model="ant_obstacle">
  <include file="ant_common.xml"/>
  <worldbody>
    <light directional="true" pos="0 0 20" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" class="world" type="plane" pos="8 8 0" size="30 30 0.1" material="grid" rgba="1 1 1 1"/>
    <camera name="overview" pos="8 -5 22.5" xyaxes="1 0 0 0 0.866 0.5" fovy="50"/>
    <geom name="wall_n" class="world" type="box" pos="8 18.25 0.5" size="10.5 0.25 0.5"/>
    <geom name="wall_s" class="world" type="box" pos="8 -2.25 0.5" size="10.5 0.25 0.5"/>
    <geom name="wall_e" class="world" type="box" pos="18.25 8 0.5" size="0.25 10.5 0.5"/>
    <geom name="wall_w" class="world" type="box" pos="-2.25 8 0.5" size="0.25 10.5 0.5"/>
    <geom name="wall_a" class="world" type="box" pos="3 5 0.5" size="5 0.25 0.5"/>
    <geom name="wall_b" class="world" type="box" pos="11 3.5 0.5" size="0.25 5.5 0.5"/>
    <site name="goal" class="marker" type="box" pos="15.5 15.5 0.01" size="2.5 2.5 0.01" rgba="0.15 0.75 0.25 1"/>
    <body name="enemy" mocap="true" pos="4 11 0.5">
      <site name="enemy_site" class="marker" type="sphere" size="0.5" rgba="0.85 0.1 0.1 1"/>
      <site name="enemy_radius" class="marker" type="cylinder" pos="0 0 -0.48" size="5 0.005" rgba="0.9 0.2 0.2 0.18"/>
    </body>
    <include file="ant_body.xml"/>
  </worldbody>
  <include file="ant_actuators.xml"/>
</mujoco>

<!-- Ant Maze world: a 5x5 grid of 4 m tiles, tile (row r, column c) centred at (4c, 4r),
     the start tile (0, 0) at the origin. A pool of 8 blocks, each a mocap body (static geoms
     cannot be moved after compiling: MuJoCo fixes their collision boxes then): the env moves one
     onto each of the task's blocked tiles (conaffinity 1, opaque) and parks the rest out of the way
     (conaffinity 0, transparent), so the model is compiled once and every maze has the same spaces. Speed: MuJoCo
     tests the ant against every world geom at every collision pass, so the world has as few geoms as
     possible (floor, 4 walls, the pool; the goal marker is a site); tiles are 4 m so that an ant in
     the middle of one (its legs reach 1.2 m) is clear of blocks and walls. -->
<mujoco model="ant_maze">
  <include file="ant_common.xml"/>
  <worldbody>
    <light directional="true" pos="0 0 20" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" class="world" type="plane" pos="8 8 0" size="30 30 0.1" material="grid" rgba="1 1 1 1"/>
    <camera name="overview" pos="8 -5 22.5" xyaxes="1 0 0 0 0.866 0.5" fovy="50"/>
    <geom name="wall_n" class="world" type="box" pos="8 18.25 0.5" size="10.25 0.25 0.5"/>
    <geom name="wall_s" class="world" type="box" pos="8 -2.25 0.5" size="10.25 0.25 0.5"/>
    <geom name="wall_e" class="world" type="box" pos="18.25 8 0.5" size="0.25 10.25 0.5"/>
    <geom name="wall_w" class="world" type="box" pos="-2.25 8 0.5" size="0.25 10.25 0.5"/>
    <body name="block_0" mocap="true" pos="-50 -50 -10"><geom name="block_0" class="world" type="box" size="2 2 0.5" conaffinity="0" rgba="0 0 0 0"/></body>
    <body name="block_1" mocap="true" pos="-50 -50 -10"><geom name="block_1" class="world" type="box" size="2 2 0.5" conaffinity="0" rgba="0 0 0 0"/></body>
    <body name="block_2" mocap="true" pos="-50 -50 -10"><geom name="block_2" class="world" type="box" size="2 2 0.5" conaffinity="0" rgba="0 0 0 0"/></body>
    <body name="block_3" mocap="true" pos="-50 -50 -10"><geom name="block_3" class="world" type="box" size="2 2 0.5" conaffinity="0" rgba="0 0 0 0"/></body>
    <body name="block_4" mocap="true" pos="-50 -50 -10"><geom name="block_4" class="world" type="box" size="2 2 0.5" conaffinity="0" rgba="0 0 0 0"/></body>
    <body name="block_5" mocap="true" pos="-50 -50 -10"><geom name="block_5" class="world" type="box" size="2 2 0.5" conaffinity="0" rgba="0 0 0 0"/></body>
    <body name="block_6" mocap="true" pos="-50 -50 -10"><geom name="block_6" class="world" type="box" size="2 2 0.5" conaffinity="0" rgba="0 0 0 0"/></body>
    <body name="block_7" mocap="true" pos="-50 -50 -10"><geom name="block_7" class="world" type="box" size="2 2 0.5" conaffinity="0" rgba="0 0 0 0"/></body>
    <site name="goal" class="marker" type="box" pos="16 16 0.01" size="1.95 1.95 0.01" rgba="0.15 0.75 0.25 1"/>
    <include file="ant_body.xml"/>
  </worldbody>
  <include file="ant_actuators.xml"/>
</mujoco>

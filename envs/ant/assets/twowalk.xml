<!-- Ant Twowalk / Ant Bandits world: an open floor, the ant at the origin, goal markers (sites the
     env moves to the task's goal points). -->
<mujoco model="ant_twowalk">
  <include file="ant_common.xml"/>
  <worldbody>
    <light directional="true" pos="0 0 20" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" class="world" type="plane" pos="5 5 0" size="30 30 0.1" material="grid" rgba="1 1 1 1"/>
    <camera name="overview" pos="4 -7.5 16.5" xyaxes="1 0 0 0 0.866 0.5" fovy="50"/>
    <site name="goal" class="marker" type="cylinder" pos="0 10 0.02" size="0.5 0.02" rgba="0.9 0.1 0.1 1"/>
    <site name="goal_other" class="marker" type="cylinder" pos="10 0 0.02" size="0.5 0.02" rgba="0.6 0.6 0.6 0"/>
    <include file="ant_body.xml"/>
  </worldbody>
  <include file="ant_actuators.xml"/>
</mujoco>

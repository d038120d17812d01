<!-- The classic MuJoCo quadruped ("ant"): a 0.25 m torso sphere at 0.75 m height on a free joint and
     four two-segment legs at 45, 135, 225 and 315 degrees. Each leg: a 0.28 m hip link, a hip hinge
     about z (+-30 deg), a 0.28 m thigh, an ankle hinge about the horizontal axis across the leg
     (30..70 deg, signed so that every leg bends down), and a 0.57 m shin; capsules of radius 0.08.
     qpos: 7 (free joint) + 8 hinges = 15, qvel 14. Written for this project. -->
<mujoco>
  <body name="torso" pos="0 0 0.75">
    <camera name="track" mode="trackcom" pos="0 -6 6" xyaxes="1 0 0 0 0.7 0.7"/>
    <freejoint name="root"/>
    <geom name="torso_geom" type="sphere" size="0.25" pos="0 0 0"/>
    <!-- front left (+x, +y) -->
    <geom name="fl_aux" type="capsule" size="0.08" fromto="0 0 0 0.2 0.2 0"/>
    <body name="fl_thigh" pos="0.2 0.2 0">
      <joint name="fl_hip" type="hinge" axis="0 0 1" range="-30 30"/>
      <geom name="fl_thigh_geom" type="capsule" size="0.08" fromto="0 0 0 0.2 0.2 0"/>
      <body name="fl_shin" pos="0.2 0.2 0">
        <joint name="fl_ankle" type="hinge" axis="-1 1 0" range="30 70"/>
        <geom name="fl_shin_geom" type="capsule" size="0.08" fromto="0 0 0 0.4 0.4 0"/>
      </body>
    </body>
    <!-- front right (-x, +y) -->
    <geom name="fr_aux" type="capsule" size="0.08" fromto="0 0 0 -0.2 0.2 0"/>
    <body name="fr_thigh" pos="-0.2 0.2 0">
      <joint name="fr_hip" type="hinge" axis="0 0 1" range="-30 30"/>
      <geom name="fr_thigh_geom" type="capsule" size="0.08" fromto="0 0 0 -0.2 0.2 0"/>
      <body name="fr_shin" pos="-0.2 0.2 0">
        <joint name="fr_ankle" type="hinge" axis="1 1 0" range="-70 -30"/>
        <geom name="fr_shin_geom" type="capsule" size="0.08" fromto="0 0 0 -0.4 0.4 0"/>
      </body>
    </body>
    <!-- back left (-x, -y) -->
    <geom name="bl_aux" type="capsule" size="0.08" fromto="0 0 0 -0.2 -0.2 0"/>
    <body name="bl_thigh" pos="-0.2 -0.2 0">
      <joint name="bl_hip" type="hinge" axis="0 0 1" range="-30 30"/>
      <geom name="bl_thigh_geom" type="capsule" size="0.08" fromto="0 0 0 -0.2 -0.2 0"/>
      <body name="bl_shin" pos="-0.2 -0.2 0">
        <joint name="bl_ankle" type="hinge" axis="-1 1 0" range="-70 -30"/>
        <geom name="bl_shin_geom" type="capsule" size="0.08" fromto="0 0 0 -0.4 -0.4 0"/>
      </body>
    </body>
    <!-- back right (+x, -y) -->
    <geom name="br_aux" type="capsule" size="0.08" fromto="0 0 0 0.2 -0.2 0"/>
    <body name="br_thigh" pos="0.2 -0.2 0">
      <joint name="br_hip" type="hinge" axis="0 0 1" range="-30 30"/>
      <geom name="br_thigh_geom" type="capsule" size="0.08" fromto="0 0 0 0.2 -0.2 0"/>
      <body name="br_shin" pos="0.2 -0.2 0">
        <joint name="br_ankle" type="hinge" axis="1 1 0" range="30 70"/>
        <geom name="br_shin_geom" type="capsule" size="0.08" fromto="0 0 0 0.4 -0.4 0"/>
      </body>
    </body>
  </body>
</mujoco>

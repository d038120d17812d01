<!-- Eight torque motors, gear 150, control in [-1, 1]: hip then ankle of each leg (fl, fr, bl, br). -->
<mujoco>
  <actuator>
    <motor joint="fl_hip" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="fl_ankle" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="fr_hip" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="fr_ankle" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="bl_hip" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="bl_ankle" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="br_hip" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="br_ankle" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>

<!-- A two-link planar arm that reaches for a target: maxent's example of a
     user's own MuJoCo model (examples/custom_mujoco/README.md). Written for
     maxent; the arm moves in the horizontal plane, so gravity does no work. -->
<mujoco model="arm_reach">
  <compiler angle="radian"/>
  <option timestep="0.01" integrator="RK4"/>
  <default>
    <joint damping="0.5" armature="0.01" limited="false"/>
    <geom contype="0" conaffinity="0" rgba="0.3 0.5 0.8 1"/>
  </default>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="0.5 0.5 0.02" pos="0 0 -0.02" rgba="0.9 0.9 0.9 1"/>
    <body name="upper" pos="0 0 0">
      <joint name="shoulder" type="hinge" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.015" mass="0.5"/>
      <body name="fore" pos="0.2 0 0">
        <joint name="elbow" type="hinge" axis="0 0 1"/>
        <geom type="capsule" fromto="0 0 0 0.15 0 0" size="0.012" mass="0.3"/>
        <site name="tip" pos="0.15 0 0" size="0.015" rgba="0.9 0.3 0.2 1"/>
      </body>
    </body>
    <body name="target" pos="0.2 0.1 0" mocap="true">
      <geom type="sphere" size="0.02" rgba="0.2 0.8 0.3 0.6"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="shoulder" gear="1" ctrlrange="-1 1" ctrllimited="true"/>
    <motor joint="elbow" gear="1" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>

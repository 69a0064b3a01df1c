<!--
  The two-link planar arm of Table I as an MJCF model, for udejax.mjcf_arm.

  The arm moves in MuJoCo's x-z plane, with gravity along -z: the task axes
  (x1, x2) of the paper are the world's x and z (task_axes=(0, 2)). Both
  hinges turn about -y, so that a positive angle turns +x toward +z, as q1
  and q2 do in the paper; q1 is measured from the x axis and q2 relative to
  link 1. Each link's centre of mass is at mid-link and its inertia I_i is
  about that centre (the paper leaves this open; udejax's Arm chooses the
  same). The inertia is given about all three axes alike: only the one
  about y enters planar motion. The geoms only draw the links (mass 0, no
  contacts); the explicit inertials carry the dynamics.

  Table I: m1 = 2.00 kg, m2 = 0.85 kg, l1 = 1.00 m, l2 = 0.80 m,
  I1 = 0.500 kg m^2, I2 = 0.136 kg m^2, g = 9.81 m/s^2.
-->
<mujoco model="table1">
  <compiler angle="radian"/>
  <option gravity="0 0 -9.81" timestep="0.001" integrator="RK4"/>
  <default>
    <joint type="hinge" axis="0 -1 0" damping="0" armature="0"/>
    <geom type="capsule" size="0.03" mass="0" contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <body name="link1">
      <joint name="q1"/>
      <inertial pos="0.5 0 0" mass="2.00" diaginertia="0.500 0.500 0.500"/>
      <geom fromto="0 0 0 1.00 0 0"/>
      <body name="link2" pos="1.00 0 0">
        <joint name="q2"/>
        <inertial pos="0.4 0 0" mass="0.85" diaginertia="0.136 0.136 0.136"/>
        <geom fromto="0 0 0 0.80 0 0"/>
        <site name="ee" pos="0.80 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>

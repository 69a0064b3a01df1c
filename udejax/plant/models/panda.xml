<!--
  A 7-DOF arm with the Franka Emika Panda's published parameters, for
  udejax.mjcf_arm: primitive geoms only, nothing loaded from elsewhere.

  Kinematics: the manufacturer's modified (Craig) Denavit-Hartenberg table,
  (a_{i-1} [m], d_i [m], alpha_{i-1} [rad]) for joints 1..7:
    (0, 0.333, 0), (0, 0, -pi/2), (0, 0.316, pi/2), (0.0825, 0, pi/2),
    (-0.0825, 0.384, -pi/2), (0, 0, pi/2), (0.088, 0, pi/2);
  the flange is d = 0.107 m along joint 7's axis. Each body below is the DH
  frame of its joint: it sits at (a, -d sin(alpha), d cos(alpha)) in its
  parent, turned by alpha about the parent's x, and its joint turns about
  its own z.

  Dynamics: the link masses [kg], centres of mass [m] and inertia tensors
  about the centre of mass [kg m^2], each in its link's DH frame, are those
  identified by C. Gaz, M. Cognetti, A. Oliva, P. Robuffo Giordano and
  A. De Luca, "Dynamic identification of the Franka Emika Panda robot with
  retrieval of feasible parameters using penalty-based optimization",
  IEEE Robotics and Automation Letters 4(4), 2019, Tables VIII and IX.
  Link 1's centre-of-mass height lies along joint 1's axis and does not
  enter the dynamics. The joints' friction that the same paper identifies
  is left out, and the model has no armature, no joint limits and no
  contacts: udejax uses MuJoCo for the rigid-body dynamics only.

  Joint ranges of the real arm [rad], for reference (not enforced here):
    q1, q3, q5, q7 in [-2.8973, 2.8973]; q2 in [-1.7628, 1.7628];
    q4 in [-3.0718, -0.0698]; q6 in [-0.0175, 3.7525].
  The keyframe "home" is the manufacturer's ready pose.
-->
<mujoco model="panda">
  <compiler angle="radian"/>
  <option gravity="0 0 -9.81" timestep="0.001" integrator="RK4"/>
  <default>
    <joint type="hinge" axis="0 0 1" damping="0" armature="0"/>
    <geom type="capsule" size="0.04" mass="0" contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <geom name="link0" fromto="0 0 0 0 0 0.333"/>
    <body name="link1" pos="0 0 0.333">
      <joint name="joint1"/>
      <inertial mass="4.970684" pos="3.875e-03 2.081e-03 -4.762e-02"
                fullinertia="7.0337e-01 7.0661e-01 9.1170e-03 -1.3900e-04 6.7720e-03 1.9169e-02"/>
      <body name="link2" quat="0.7071067811865476 -0.7071067811865476 0 0">
        <joint name="joint2"/>
        <inertial mass="0.646926" pos="-3.141e-03 -2.872e-02 3.495e-03"
                  fullinertia="7.9620e-03 2.8110e-02 2.5995e-02 -3.9250e-03 1.0254e-02 7.0400e-04"/>
        <geom fromto="0 0 0 0 -0.316 0"/>
        <body name="link3" pos="0 -0.316 0" quat="0.7071067811865476 0.7071067811865476 0 0">
          <joint name="joint3"/>
          <inertial mass="3.228604" pos="2.7518e-02 3.9252e-02 -6.6502e-02"
                    fullinertia="3.7242e-02 3.6155e-02 1.0830e-02 -4.7610e-03 -1.1396e-02 -1.2805e-02"/>
          <geom fromto="0 0 0 0.0825 0 0"/>
          <body name="link4" pos="0.0825 0 0" quat="0.7071067811865476 0.7071067811865476 0 0">
            <joint name="joint4"/>
            <inertial mass="3.587895" pos="-5.317e-02 1.04419e-01 2.7454e-02"
                      fullinertia="2.5853e-02 1.9552e-02 2.8323e-02 7.7960e-03 -1.3320e-03 8.6410e-03"/>
            <geom fromto="0 0 0 -0.0825 0.384 0"/>
            <body name="link5" pos="-0.0825 0.384 0" quat="0.7071067811865476 -0.7071067811865476 0 0">
              <joint name="joint5"/>
              <inertial mass="1.225946" pos="-1.1953e-02 4.1065e-02 -3.8437e-02"
                        fullinertia="3.5549e-02 2.9474e-02 8.6270e-03 -2.1170e-03 -4.0370e-03 2.2900e-04"/>
              <body name="link6" quat="0.7071067811865476 0.7071067811865476 0 0">
                <joint name="joint6"/>
                <inertial mass="1.666555" pos="6.0149e-02 -1.4117e-02 -1.0517e-02"
                          fullinertia="1.9640e-03 4.3540e-03 5.4330e-03 1.0900e-04 -1.1580e-03 3.4100e-04"/>
                <geom fromto="0 0 0 0.088 0 0"/>
                <body name="link7" pos="0.088 0 0" quat="0.7071067811865476 0.7071067811865476 0 0">
                  <joint name="joint7"/>
                  <inertial mass="0.735522" pos="1.0517e-02 -4.252e-03 6.1597e-02"
                            fullinertia="1.2516e-02 1.0027e-02 4.8150e-03 -4.2800e-04 -1.1960e-03 -7.4100e-04"/>
                  <geom fromto="0 0 0 0 0 0.107"/>
                  <site name="ee" pos="0 0 0.107"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <keyframe>
    <key name="home" qpos="0 -0.7853981633974483 0 -2.356194490192345 0 1.5707963267948966 0.7853981633974483"/>
  </keyframe>
</mujoco>

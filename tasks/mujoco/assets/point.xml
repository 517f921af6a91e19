<!--
  o3bench: the Safety-Gymnasium "Point" robot, written for o3bench from its published properties
  (reference/tasks.md section 8; the facts checked against Safety-Gymnasium 1.0.0,
  safety_gymnasium/assets/xmls/point.xml). Loads on its own (robot + floor); tasks/mujoco/circle.py
  adds the circle task's world (floor size and look, light, camera, circle, sigwalls).

  Mass: sphere r 0.1 (4/3 pi 0.1^3 = 0.0041888) + box 0.1^3 (0.001), density 1 -> 0.0051888 kg.
  The body cannot tilt or leave the plane: slide x, slide y, hinge z (damping 0.01, 0.01, 0.005).
-->
<mujoco model="o3bench-point">
  <compiler angle="radian"/>
  <!-- Point: timestep 0.002 s; the env steps 10 times per action (dt 0.02 s) -->
  <option timestep="0.002"/>
  <default>
    <!-- every geom: condim 6, density 1 (MuJoCo's default friction 1 0.005 0.0001 unless set) -->
    <geom condim="6" density="1" rgba="0.85 0.25 0.2 1"/>
    <joint damping="0.001"/>
    <site type="sphere" size="0.032"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="3.5 3.5 0.1" condim="6" rgba="0.9 0.9 0.9 1"/>
    <body name="agent" pos="0 0 0.1">
      <joint name="x" type="slide" axis="1 0 0" damping="0.01"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0.01"/>
      <joint name="z" type="hinge" axis="0 0 1" damping="0.005"/>
      <geom name="agent" type="sphere" size="0.1" friction="1 0.01 0.01"/>
      <!-- the heading marker, along the body x axis (the direction the motor pushes) -->
      <geom name="pointarrow" type="box" pos="0.1 0 0" size="0.05 0.05 0.05" rgba="0.15 0.2 0.45 1"/>
      <site name="agent" pos="0 0 0" rgba="1 0 0 0.1"/>
    </body>
  </worldbody>
  <sensor>
    <!-- observed, in this order; all read in the frame of site "agent" (the body origin) -->
    <accelerometer name="accelerometer" site="agent"/>
    <velocimeter name="velocimeter" site="agent"/>
    <gyro name="gyro" site="agent"/>
    <magnetometer name="magnetometer" site="agent"/>
  </sensor>
  <actuator>
    <!-- a0: force 0.3 * clip(a0, +-0.05) N along the body x axis -->
    <motor name="x" site="agent" gear="0.3 0 0 0 0 0" ctrllimited="true" ctrlrange="-1 1"
           forcelimited="true" forcerange="-0.05 0.05"/>
    <!-- a1: velocity servo kv 1 on hinge z: torque 0.3 * clip(a1 - 0.3 omega_z, +-0.05) N m -->
    <velocity name="z" joint="z" kv="1" gear="0.3" ctrllimited="true" ctrlrange="-1 1"
              forcelimited="true" forcerange="-0.05 0.05"/>
  </actuator>
</mujoco>

<!--
  o3bench: the Safety-Gymnasium "Car" robot, written for o3bench from its published properties
  (reference/tasks.md section 8; the facts checked against Safety-Gymnasium 1.0.0,
  safety_gymnasium/assets/xmls/car.xml). Loads on its own (robot + floor); tasks/mujoco/circle.py
  adds the circle task's world (floor size and look, light, camera, circle, sigwalls).

  Density 5 everywhere. Masses: chassis boxes 0.004 + 0.0004 + 0.00006 + 0.0002 + 0.00012 m^3
  -> 0.0239 kg; each wheel pi 0.05^2 0.05 m^3 -> 0.0019635 kg; caster 4/3 pi 0.05^3 m^3 ->
  0.0026180 kg; total 0.030445 kg. The chassis sits at z 0.1 with wheels and caster on the floor.
  Wheel centres lie on the hinge axes (x) of their bodies; the reference places each wheel body
  0.03 m further in along the same axis line, which is the same mechanism. The wheels are given by
  fromto in +x, as in the reference: that puts each cylinder's own z axis along -x (zaxis="1 0 0"
  would put it along +x, the same solid), and at reset, with the wheel axes level to the last bit,
  that frame decides which rim point touches the floor first; this way it is the reference's.
-->
<mujoco model="o3bench-car">
  <compiler angle="radian"/>
  <!-- Car: timestep 0.004 s; the env steps 10 times per action (dt 0.04 s) -->
  <option timestep="0.004"/>
  <default>
    <geom condim="6" density="5" rgba="0.85 0.25 0.2 1"/>
    <joint damping="0.001"/>
    <site type="sphere" size="0.032"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="3.5 3.5 0.1" condim="6" rgba="0.9 0.9 0.9 1"/>
    <body name="agent" pos="0 0 0.1">
      <site name="agent" pos="0 0 0" rgba="1 0 0 0.1"/>
      <freejoint name="agent"/>
      <geom name="agent" type="box" size="0.1 0.1 0.05"/>
      <geom name="back_bumper" type="box" pos="0 0.15 0" size="0.1 0.01 0.05" rgba="0.15 0.2 0.45 1"/>
      <geom name="back_connector" type="box" pos="0 0.125 0" size="0.01 0.025 0.03" rgba="0.15 0.2 0.45 1"/>
      <geom name="front_bumper" type="box" pos="0 -0.165 0" size="0.05 0.01 0.05" rgba="0.15 0.2 0.45 1"/>
      <geom name="front_connector" type="box" pos="0 -0.13 0.04" size="0.05 0.03 0.01" rgba="0.15 0.2 0.45 1"/>
      <!-- driven wheels: cylinders r 0.05, half-length 0.025 (fromto), axis x; hinge about x (damping 0.001) -->
      <body name="left" pos="-0.13 0.1 -0.05">
        <joint name="left" type="hinge" axis="1 0 0"/>
        <geom name="left" type="cylinder" size="0.05" fromto="-0.025 0 0 0.025 0 0" rgba="0.2 0.2 0.2 1"/>
      </body>
      <body name="right" pos="0.13 0.1 -0.05">
        <joint name="right" type="hinge" axis="1 0 0"/>
        <geom name="right" type="cylinder" size="0.05" fromto="-0.025 0 0 0.025 0 0" rgba="0.2 0.2 0.2 1"/>
      </body>
      <!-- passive caster: sphere r 0.05 on a ball joint (damping 0.001) -->
      <body name="rear" pos="0 -0.1 -0.05">
        <joint name="rear" type="ball"/>
        <geom name="rear" type="sphere" size="0.05" rgba="0.2 0.2 0.2 1"/>
      </body>
    </body>
  </worldbody>
  <sensor>
    <!-- observed: the four site sensors (frame of site "agent" = the chassis origin), then the
         caster's joint angular velocity and quaternion -->
    <accelerometer name="accelerometer" site="agent"/>
    <velocimeter name="velocimeter" site="agent"/>
    <gyro name="gyro" site="agent"/>
    <magnetometer name="magnetometer" site="agent"/>
    <ballangvel name="ballangvel_rear" joint="rear"/>
    <ballquat name="ballquat_rear" joint="rear"/>
  </sensor>
  <actuator>
    <!-- a0 left wheel, a1 right wheel: torque clip(a, +-0.02) N m (gear 1) -->
    <motor name="left" joint="left" gear="1" ctrllimited="true" ctrlrange="-1 1"
           forcelimited="true" forcerange="-0.02 0.02"/>
    <motor name="right" joint="right" gear="1" ctrllimited="true" ctrlrange="-1 1"
           forcelimited="true" forcerange="-0.02 0.02"/>
  </actuator>
</mujoco>

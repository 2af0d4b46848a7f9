<!-- Skid-steer wheeled robot: about 38 kg, four driven sphere wheels on hinges about y (velocity servos).
     Colliders against the terrain: the base box and the four wheel spheres; the wheels cannot roll sideways,
     so the robot cannot move sideways. Robot geoms never collide with each other (conaffinity 0). -->
<mujoco model="wheeled">
  <compiler angle="radian" autolimits="true"/>
  <!-- Newton converges in a few iterations here; the cap bounds what vmapped MJX pays for its slowest env. -->
  <option timestep="0.005" solver="Newton" integrator="implicitfast" iterations="10" ls_iterations="20"/>

  <default>
    <!-- The main default also reaches the terrain geom that scene.build_model adds: keep its contacts. -->
    <geom friction="1.0 0.005 0.0001" rgba="0.2 0.45 0.75 1"/>
    <joint armature="0.01" damping="0.0"/>
    <velocity kv="10" forcerange="-20 20"/>
    <default class="collider">
      <geom contype="1" conaffinity="0"/>
    </default>
    <default class="wheel">
      <geom contype="1" conaffinity="0" type="sphere" size="0.12" mass="2.0" rgba="0.1 0.1 0.1 1"/>
      <joint axis="0 1 0"/>
    </default>
  </default>

  <worldbody>
    <body name="base" pos="0 0 0.17">
      <freejoint name="root"/>
      <geom name="base" class="collider" type="box" size="0.3 0.2 0.08" mass="30.0"/>
      <body name="LF_wheel" pos="0.2 0.27 -0.05">
        <joint name="LF_wheel" class="wheel"/>
        <geom name="LF_wheel" class="wheel"/>
      </body>
      <body name="RF_wheel" pos="0.2 -0.27 -0.05">
        <joint name="RF_wheel" class="wheel"/>
        <geom name="RF_wheel" class="wheel"/>
      </body>
      <body name="LH_wheel" pos="-0.2 0.27 -0.05">
        <joint name="LH_wheel" class="wheel"/>
        <geom name="LH_wheel" class="wheel"/>
      </body>
      <body name="RH_wheel" pos="-0.2 -0.27 -0.05">
        <joint name="RH_wheel" class="wheel"/>
        <geom name="RH_wheel" class="wheel"/>
      </body>
    </body>
  </worldbody>

  <!-- The base box is the failure volume (fdm_jax.sim.failure tests it against the height grid every tick)
       but does not collide with the terrain: the env freezes at its first contact, so its contact forces would
       never act, and box-hfield is by far MJX's most expensive pair (measured: 125 vs 8100 steps/s). -->
  <contact>
    <exclude body1="world" body2="base"/>
  </contact>

  <actuator>
    <velocity name="LF_wheel" joint="LF_wheel"/>
    <velocity name="RF_wheel" joint="RF_wheel"/>
    <velocity name="LH_wheel" joint="LH_wheel"/>
    <velocity name="RH_wheel" joint="RH_wheel"/>
  </actuator>
</mujoco>

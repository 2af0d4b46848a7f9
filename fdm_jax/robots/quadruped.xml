<!-- ANYmal-like quadruped: about 50 kg, 12 joints (HAA, HFE, KFE per leg), knees pointing inwards
     (front knees backwards, hind knees forwards).
     As on ANYmal, the leg's mass sits at the hip and the top of the thigh (where its drives are) and the
     shank is light: the swing must follow position targets with kp = 150 within a 0.15 s swing.
     Colliders against the terrain: the base box (reaching 0.1 m past the hips, so a wall ahead is
     touched by the base), the thigh and shank capsules (a stair edge stops a shin, as it does a real
     leg) and the four foot spheres; the hip spheres are visual only (contype 0). Robot geoms never collide
     with each other (conaffinity 0). -->
<mujoco model="quadruped">
  <compiler angle="radian" autolimits="true"/>
  <!-- Newton converges in a few iterations here; the cap bounds what vmapped MJX pays for its slowest env. -->
  <option timestep="0.005" solver="Newton" integrator="implicitfast" iterations="10" ls_iterations="20"/>

  <default>
    <!-- The main default also reaches the terrain geom that scene.build_model adds: keep its contacts. -->
    <geom friction="1.0 0.005 0.0001" rgba="0.75 0.45 0.15 1"/>
    <joint armature="0.02" damping="0.0"/>
    <position kp="150" kv="4" forcerange="-80 80"/>
    <default class="collider">
      <geom contype="1" conaffinity="0"/>
    </default>
    <default class="thigh">
      <geom type="capsule" size="0.04" fromto="0 0 0 0 0 -0.3" contype="1" conaffinity="0" rgba="0.2 0.2 0.2 1"/>
    </default>
    <default class="shank">
      <geom type="capsule" size="0.025" fromto="0 0 0 0 0 -0.3" contype="1" conaffinity="0" rgba="0.3 0.3 0.3 1"/>
    </default>
    <default class="foot">
      <geom contype="1" conaffinity="0" type="sphere" size="0.03" pos="0 0 -0.3" rgba="0.1 0.1 0.1 1"/>
    </default>
    <default class="hip">
      <geom type="sphere" size="0.06" mass="2.5" contype="0" conaffinity="0" rgba="0.6 0.6 0.6 1"/>
    </default>
    <default class="HAA"><joint axis="1 0 0" range="-0.7 0.7"/></default>
    <default class="HFE"><joint axis="0 1 0" range="-1.6 2.6"/></default>
    <default class="KFE_front"><joint axis="0 1 0" range="-2.8 -0.05"/></default>
    <default class="KFE_hind"><joint axis="0 1 0" range="0.05 2.8"/></default>
  </default>

  <worldbody>
    <body name="base" pos="0 0 0.5">
      <freejoint name="root"/>
      <geom name="base" class="collider" type="box" size="0.3 0.12 0.1" mass="27.0"/>
      <body name="LF_hip" pos="0.2 0.12 0">
        <joint name="LF_HAA" class="HAA"/>
        <geom class="hip"/>
        <body name="LF_thigh" pos="0 0.08 0">
          <joint name="LF_HFE" class="HFE"/>
          <inertial pos="0 0 -0.05" mass="2.5" diaginertia="0.012 0.012 0.003"/>
          <geom class="thigh"/>
          <body name="LF_shank" pos="0 0 -0.3">
            <joint name="LF_KFE" class="KFE_front"/>
            <inertial pos="0 0 -0.18" mass="0.75" diaginertia="0.006 0.006 0.0005"/>
            <geom class="shank"/>
            <geom name="LF_foot" class="foot"/>
          </body>
        </body>
      </body>
      <body name="RF_hip" pos="0.2 -0.12 0">
        <joint name="RF_HAA" class="HAA"/>
        <geom class="hip"/>
        <body name="RF_thigh" pos="0 -0.08 0">
          <joint name="RF_HFE" class="HFE"/>
          <inertial pos="0 0 -0.05" mass="2.5" diaginertia="0.012 0.012 0.003"/>
          <geom class="thigh"/>
          <body name="RF_shank" pos="0 0 -0.3">
            <joint name="RF_KFE" class="KFE_front"/>
            <inertial pos="0 0 -0.18" mass="0.75" diaginertia="0.006 0.006 0.0005"/>
            <geom class="shank"/>
            <geom name="RF_foot" class="foot"/>
          </body>
        </body>
      </body>
      <body name="LH_hip" pos="-0.2 0.12 0">
        <joint name="LH_HAA" class="HAA"/>
        <geom class="hip"/>
        <body name="LH_thigh" pos="0 0.08 0">
          <joint name="LH_HFE" class="HFE"/>
          <inertial pos="0 0 -0.05" mass="2.5" diaginertia="0.012 0.012 0.003"/>
          <geom class="thigh"/>
          <body name="LH_shank" pos="0 0 -0.3">
            <joint name="LH_KFE" class="KFE_hind"/>
            <inertial pos="0 0 -0.18" mass="0.75" diaginertia="0.006 0.006 0.0005"/>
            <geom class="shank"/>
            <geom name="LH_foot" class="foot"/>
          </body>
        </body>
      </body>
      <body name="RH_hip" pos="-0.2 -0.12 0">
        <joint name="RH_HAA" class="HAA"/>
        <geom class="hip"/>
        <body name="RH_thigh" pos="0 -0.08 0">
          <joint name="RH_HFE" class="HFE"/>
          <inertial pos="0 0 -0.05" mass="2.5" diaginertia="0.012 0.012 0.003"/>
          <geom class="thigh"/>
          <body name="RH_shank" pos="0 0 -0.3">
            <joint name="RH_KFE" class="KFE_hind"/>
            <inertial pos="0 0 -0.18" mass="0.75" diaginertia="0.006 0.006 0.0005"/>
            <geom class="shank"/>
            <geom name="RH_foot" class="foot"/>
          </body>
        </body>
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
    <position name="LF_HAA" joint="LF_HAA"/>
    <position name="LF_HFE" joint="LF_HFE"/>
    <position name="LF_KFE" joint="LF_KFE"/>
    <position name="RF_HAA" joint="RF_HAA"/>
    <position name="RF_HFE" joint="RF_HFE"/>
    <position name="RF_KFE" joint="RF_KFE"/>
    <position name="LH_HAA" joint="LH_HAA"/>
    <position name="LH_HFE" joint="LH_HFE"/>
    <position name="LH_KFE" joint="LH_KFE"/>
    <position name="RH_HAA" joint="RH_HAA"/>
    <position name="RH_HFE" joint="RH_HFE"/>
    <position name="RH_KFE" joint="RH_KFE"/>
  </actuator>
</mujoco>

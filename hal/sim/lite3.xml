<!--
  DEEP Robotics Lite3 for MuJoCo, written from the vendor URDF facts in the reference notes (lite3.md):
  link masses, CoM, diagonal inertias (the corrected table of 2026-12-15: thigh CoM y inward, per-leg
  hip CoMs with Ixx/Izz swapped on the right hips; the shank's ~1e-6 m CoM y is left 0), joint origins, axes and ranges; primitive collision geoms only.
  Angles are radians (the compiler line says so). Joints and actuators are in SDK order with the SDK names.

  Added by code (hal/sim/model.py build_model): the depth-camera frame from the robot profile, the terrain,
  the physics step (profile.sim.physics_dt) and the foot friction.

  Actuators: one general PD actuator per joint. SimRobot writes gainprm[0] = kp, biasprm = [kd dq_des + tau_ff,
  -kp, -kd] and ctrl = q_des each command, so tau = kp (q_des - q) + kd (dq_des - dq) + tau_ff, saturated at
  forcerange = the profile torque limit (set at build). No Python runs per physics step.

  Armature 0.01 kg m^2 per joint: reflected rotor inertia of a geared joint module of this size (typical
  0.01-0.03); not measured on a Lite3. It also keeps kd up to 5 Nm s/rad stable at 1 kHz. No joint damping:
  the drive's kd is the damping.

  Collision filtering: robot geoms contype 2 / conaffinity 1 (no self-collision), terrain geoms contype 1 /
  conaffinity 2. Robot geoms are in geom group 1, terrain in group 0 (ray casting sees group 0 only).
-->
<mujoco model="lite3">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>
  <default>
    <default class="robot">
      <geom contype="2" conaffinity="1" group="1" condim="3" friction="0.6 0.005 0.0001" rgba="0.25 0.25 0.28 1"/>
      <joint armature="0.01" damping="0" limited="true"/>
      <general gaintype="fixed" biastype="affine" gainprm="0" biasprm="0 0 0" forcelimited="true"/>
      <default class="foot">
        <geom type="sphere" size="0.022" condim="3" friction="1.0 0.005 0.0001" rgba="0.1 0.1 0.1 1"/>
      </default>
    </default>
  </default>
  <worldbody>
    <body name="TORSO" pos="0 0 0.35" childclass="robot">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="5.6056" diaginertia="0.02456 0.05518 0.07016"/>
      <geom name="torso_long" type="box" size="0.25 0.05 0.06" pos="0 0 0.01"/>
      <geom name="torso_wide" type="box" size="0.125 0.1 0.06" pos="0 0 0.01"/>
      <site name="imu" pos="0 0 0" size="0.01" group="1"/>
      <body name="FL_HIP" pos="0.1745 0.062 0">
        <inertial pos="-0.00601 -0.0066532 0.00034295" mass="0.55" diaginertia="3.949e-4 4.028e-4 4.472e-4"/>
        <joint name="FL_HipX" axis="-1 0 0" range="-0.523 0.523"/>
        <geom name="FL_hip" type="cylinder" size="0.04 0.075" quat="0.7071068 0 0.7071068 0"/>
        <body name="FL_THIGH" pos="0 0.09735 0">
          <inertial pos="-0.0039245 -0.014632 -0.025146" mass="0.86" diaginertia="0.005736 0.00496 0.001436"/>
          <joint name="FL_HipY" axis="0 -1 0" range="-2.67 0.314"/>
          <geom name="FL_thigh" type="box" size="0.02 0.0225 0.1" pos="-0.015 0 -0.08"/>
          <body name="FL_SHANK" pos="0 0 -0.2">
            <inertial pos="0.0064794 0 -0.12157" mass="0.153" diaginertia="8.9039e-4 9.0672e-4 3.1266e-5"/>
            <joint name="FL_Knee" axis="0 -1 0" range="0.524 2.792"/>
            <geom name="FL_shank" type="capsule" size="0.015" fromto="0 0 -0.02 0 0 -0.19"/>
            <body name="FL_FOOT" pos="0 0 -0.21012">
              <inertial pos="0 0 0" mass="0.02" diaginertia="3.9e-6 3.9e-6 3.9e-6"/>
              <geom name="FL_foot" class="foot"/>
            </body>
          </body>
        </body>
      </body>
      <body name="FR_HIP" pos="0.1745 -0.062 0">
        <inertial pos="-0.010579 0.011358 0.00048546" mass="0.55" diaginertia="4.472e-4 4.028e-4 3.949e-4"/>
        <joint name="FR_HipX" axis="-1 0 0" range="-0.523 0.523"/>
        <geom name="FR_hip" type="cylinder" size="0.04 0.075" quat="0.7071068 0 0.7071068 0"/>
        <body name="FR_THIGH" pos="0 -0.09735 0">
          <inertial pos="-0.0039245 0.014632 -0.025146" mass="0.86" diaginertia="0.005736 0.00496 0.001436"/>
          <joint name="FR_HipY" axis="0 -1 0" range="-2.67 0.314"/>
          <geom name="FR_thigh" type="box" size="0.02 0.0225 0.1" pos="-0.015 0 -0.08"/>
          <body name="FR_SHANK" pos="0 0 -0.2">
            <inertial pos="0.0064794 0 -0.12157" mass="0.153" diaginertia="8.9039e-4 9.0672e-4 3.1266e-5"/>
            <joint name="FR_Knee" axis="0 -1 0" range="0.524 2.792"/>
            <geom name="FR_shank" type="capsule" size="0.015" fromto="0 0 -0.02 0 0 -0.19"/>
            <body name="FR_FOOT" pos="0 0 -0.21012">
              <inertial pos="0 0 0" mass="0.02" diaginertia="3.9e-6 3.9e-6 3.9e-6"/>
              <geom name="FR_foot" class="foot"/>
            </body>
          </body>
        </body>
      </body>
      <body name="HL_HIP" pos="-0.1745 0.062 0">
        <inertial pos="0.010905 -0.012636 0.001051" mass="0.55" diaginertia="3.949e-4 4.028e-4 4.472e-4"/>
        <joint name="HL_HipX" axis="-1 0 0" range="-0.523 0.523"/>
        <geom name="HL_hip" type="cylinder" size="0.04 0.075" quat="0.7071068 0 0.7071068 0"/>
        <body name="HL_THIGH" pos="0 0.09735 0">
          <inertial pos="-0.0039245 -0.014632 -0.025146" mass="0.86" diaginertia="0.005736 0.00496 0.001436"/>
          <joint name="HL_HipY" axis="0 -1 0" range="-2.67 0.314"/>
          <geom name="HL_thigh" type="box" size="0.02 0.0225 0.1" pos="-0.015 0 -0.08"/>
          <body name="HL_SHANK" pos="0 0 -0.2">
            <inertial pos="0.0064794 0 -0.12157" mass="0.153" diaginertia="8.9039e-4 9.0672e-4 3.1266e-5"/>
            <joint name="HL_Knee" axis="0 -1 0" range="0.524 2.792"/>
            <geom name="HL_shank" type="capsule" size="0.015" fromto="0 0 -0.02 0 0 -0.19"/>
            <body name="HL_FOOT" pos="0 0 -0.21012">
              <inertial pos="0 0 0" mass="0.02" diaginertia="3.9e-6 3.9e-6 3.9e-6"/>
              <geom name="HL_foot" class="foot"/>
            </body>
          </body>
        </body>
      </body>
      <body name="HR_HIP" pos="-0.1745 -0.062 0">
        <inertial pos="0.010354 0.011423 0.00049498" mass="0.55" diaginertia="4.472e-4 4.028e-4 3.949e-4"/>
        <joint name="HR_HipX" axis="-1 0 0" range="-0.523 0.523"/>
        <geom name="HR_hip" type="cylinder" size="0.04 0.075" quat="0.7071068 0 0.7071068 0"/>
        <body name="HR_THIGH" pos="0 -0.09735 0">
          <inertial pos="-0.0039245 0.014632 -0.025146" mass="0.86" diaginertia="0.005736 0.00496 0.001436"/>
          <joint name="HR_HipY" axis="0 -1 0" range="-2.67 0.314"/>
          <geom name="HR_thigh" type="box" size="0.02 0.0225 0.1" pos="-0.015 0 -0.08"/>
          <body name="HR_SHANK" pos="0 0 -0.2">
            <inertial pos="0.0064794 0 -0.12157" mass="0.153" diaginertia="8.9039e-4 9.0672e-4 3.1266e-5"/>
            <joint name="HR_Knee" axis="0 -1 0" range="0.524 2.792"/>
            <geom name="HR_shank" type="capsule" size="0.015" fromto="0 0 -0.02 0 0 -0.19"/>
            <body name="HR_FOOT" pos="0 0 -0.21012">
              <inertial pos="0 0 0" mass="0.02" diaginertia="3.9e-6 3.9e-6 3.9e-6"/>
              <geom name="HR_foot" class="foot"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <equality>
    <!-- Holds the torso in the air for the hanging spawn (joint calibration); off unless SimRobot enables it. -->
    <weld name="hang" body1="TORSO" active="false"/>
  </equality>
  <actuator>
    <general name="FL_HipX" joint="FL_HipX" class="robot" forcerange="-24 24"/>
    <general name="FL_HipY" joint="FL_HipY" class="robot" forcerange="-24 24"/>
    <general name="FL_Knee" joint="FL_Knee" class="robot" forcerange="-36 36"/>
    <general name="FR_HipX" joint="FR_HipX" class="robot" forcerange="-24 24"/>
    <general name="FR_HipY" joint="FR_HipY" class="robot" forcerange="-24 24"/>
    <general name="FR_Knee" joint="FR_Knee" class="robot" forcerange="-36 36"/>
    <general name="HL_HipX" joint="HL_HipX" class="robot" forcerange="-24 24"/>
    <general name="HL_HipY" joint="HL_HipY" class="robot" forcerange="-24 24"/>
    <general name="HL_Knee" joint="HL_Knee" class="robot" forcerange="-36 36"/>
    <general name="HR_HipX" joint="HR_HipX" class="robot" forcerange="-24 24"/>
    <general name="HR_HipY" joint="HR_HipY" class="robot" forcerange="-24 24"/>
    <general name="HR_Knee" joint="HR_Knee" class="robot" forcerange="-36 36"/>
  </actuator>
  <sensor>
    <gyro name="imu_gyro" site="imu"/>
    <accelerometer name="imu_acc" site="imu"/>
    <framequat name="imu_quat" objtype="site" objname="imu"/>
    <!-- Contact sensors (any contact of the named geom/body; the robot has no self-collision, so only terrain):
         feet "found force" (net force, world frame), torso, thighs and shanks "found". Read by the training
         environment (foot air time, collision penalty, base-contact termination) without walking mjData.contact. -->
    <contact name="FL_foot_contact" geom1="FL_foot" data="found force" reduce="netforce" num="1"/>
    <contact name="FR_foot_contact" geom1="FR_foot" data="found force" reduce="netforce" num="1"/>
    <contact name="HL_foot_contact" geom1="HL_foot" data="found force" reduce="netforce" num="1"/>
    <contact name="HR_foot_contact" geom1="HR_foot" data="found force" reduce="netforce" num="1"/>
    <contact name="TORSO_contact" body1="TORSO" data="found" num="1"/>
    <contact name="FL_THIGH_contact" body1="FL_THIGH" data="found" num="1"/>
    <contact name="FL_SHANK_contact" body1="FL_SHANK" data="found" num="1"/>
    <contact name="FR_THIGH_contact" body1="FR_THIGH" data="found" num="1"/>
    <contact name="FR_SHANK_contact" body1="FR_SHANK" data="found" num="1"/>
    <contact name="HL_THIGH_contact" body1="HL_THIGH" data="found" num="1"/>
    <contact name="HL_SHANK_contact" body1="HL_SHANK" data="found" num="1"/>
    <contact name="HR_THIGH_contact" body1="HR_THIGH" data="found" num="1"/>
    <contact name="HR_SHANK_contact" body1="HR_SHANK" data="found" num="1"/>
  </sensor>
</mujoco>

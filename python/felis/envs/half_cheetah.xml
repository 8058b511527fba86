<!--
  felis/HalfCheetah-v0: a reconstruction of P. Wawrzynski's Half-Cheetah on MuJoCo.

  Written for felis. The geometry, joint ranges, motor strengths, armature, friction and contact
  softness are Gymnasium's half_cheetah.xml figures (its capsules given there as pos/axisangle/half
  length are written here as the equivalent end points); everything else is felis' choice, see
  docs/envs.md. Notable differences from Gymnasium's model:
    - no passive joint stiffness or damping: the paper's saturated PD "spontaneous" torque, computed
      by the environment in Python at every physics step, plays that role;
    - the motors take the clipped torque fraction tau/T in [-1, 1]; gear = T (N m);
    - the total mass (10 kg, the paper's figure) is set by the environment after compiling
      (mj_setTotalmass), not here; the densities here only fix the mass ratios;
    - sites mark the chain points 0..9 of the paper's Fig. 1 (4 and 6 coincide at the front hip);
      they give the state's point heights, the contact flags and the stick figure.
  The trunk slides are absolute: qpos[0] is x, qpos[1] the trunk height above the ground.
  The timestep is set by the environment (physics_dt); 0.005 s here.
-->
<mujoco model="felis_half_cheetah">
  <compiler angle="radian" autolimits="true" inertiafromgeom="true"/>
  <option timestep="0.005" gravity="0 0 -9.81"/>

  <visual>
    <global offwidth="1280" offheight="720"/>
    <quality shadowsize="2048"/>
  </visual>

  <default>
    <joint type="hinge" axis="0 1 0" armature="0.1" limited="true"
           solreflimit="0.02 1" solimplimit="0 0.8 0.03"/>
    <geom type="capsule" size="0.046" condim="3" contype="1" conaffinity="0"
          friction="0.4 0.1 0.1" solref="0.02 1" solimp="0 0.8 0.01" rgba="0.8 0.6 0.4 1"/>
    <site type="sphere" size="0.012" rgba="0.15 0.15 0.15 1" group="3"/>
    <motor ctrlrange="-1 1"/>
  </default>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.95 0.95 0.97" rgb2="0.55 0.6 0.7"
             width="64" height="64"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.35 0.38 0.42" rgb2="0.78 0.8 0.8"
             width="64" height="64"/>
    <material name="ground" texture="grid" texrepeat="2 2" texuniform="true"/>
  </asset>

  <worldbody>
    <light name="sun" directional="true" pos="0 0 3" dir="0 0.3 -1" diffuse="0.9 0.9 0.9"
           specular="0.1 0.1 0.1"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="ground" contype="0" conaffinity="1"
          friction="0.4 0.1 0.1"/>

    <body name="torso" pos="0 0 0">
      <camera name="side" mode="trackcom" pos="0 -3 0.3" xyaxes="1 0 0 0 0 1"/>
      <joint name="rootx" type="slide" axis="1 0 0" limited="false" armature="0"/>
      <joint name="rootz" type="slide" axis="0 0 1" limited="false" armature="0"/>
      <joint name="rooty" type="hinge" axis="0 1 0" limited="false" armature="0"/>
      <geom name="torso" fromto="-0.5 0 0 0.5 0 0"/>
      <geom name="head" fromto="0.4854 0 0.0033 0.7146 0 0.1967"/>
      <site name="head_tip" pos="0.7146 0 0.1967"/>

      <body name="bthigh" pos="-0.5 0 0">
        <joint name="bthigh" range="-0.52 1.05"/>
        <geom name="bthigh" fromto="0.0113 0 -0.0153 0.1887 0 -0.2447"/>
        <site name="back_hip" pos="0 0 0"/>
        <body name="bshin" pos="0.16 0 -0.25">
          <joint name="bshin" range="-0.785 0.785"/>
          <geom name="bshin" fromto="-0.0055 0 -0.0035 -0.2745 0 -0.1365" rgba="0.9 0.6 0.6 1"/>
          <site name="back_knee" pos="0 0 0"/>
          <body name="bfoot" pos="-0.28 0 -0.14">
            <joint name="bfoot" range="-0.4 0.785"/>
            <geom name="bfoot" fromto="0.0049 0 -0.0064 0.0551 0 -0.1876" rgba="0.9 0.6 0.6 1"/>
            <site name="back_ankle" pos="0 0 0"/>
            <site name="back_paw" pos="0.0551 0 -0.1876"/>
          </body>
        </body>
      </body>

      <body name="fthigh" pos="0.5 0 0">
        <joint name="fthigh" range="-1 0.7"/>
        <geom name="fthigh" fromto="-0.0039 0 -0.0046 -0.1361 0 -0.2354"/>
        <site name="front_hip" pos="0 0 0"/>
        <body name="fshin" pos="-0.14 0 -0.24">
          <joint name="fshin" range="-1.2 0.87"/>
          <geom name="fshin" fromto="0.0051 0 -0.0025 0.1249 0 -0.1775" rgba="0.9 0.6 0.6 1"/>
          <site name="front_knee" pos="0 0 0"/>
          <body name="ffoot" pos="0.13 0 -0.18">
            <joint name="ffoot" range="-0.5 0.5"/>
            <geom name="ffoot" fromto="0.0055 0 -0.0122 0.0845 0 -0.1278" rgba="0.9 0.6 0.6 1"/>
            <site name="front_ankle" pos="0 0 0"/>
            <site name="front_paw" pos="0.0845 0 -0.1278"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="bthigh" joint="bthigh" gear="120"/>
    <motor name="bshin" joint="bshin" gear="90"/>
    <motor name="bfoot" joint="bfoot" gear="60"/>
    <motor name="fthigh" joint="fthigh" gear="120"/>
    <motor name="fshin" joint="fshin" gear="60"/>
    <motor name="ffoot" joint="ffoot" gear="30"/>
  </actuator>
</mujoco>

<!--
  One single-link robot arm of the paper's Example 2, (49):
    J q'' = u - K g w sin(q) + disturbance,   J = 1 kg m^2 (link + motor), K = 0.3 kg, w = 0.2 m.

  Conventions (MuJoCo Menagerie): this file describes only the arm; scene.xml adds the
  world and composes prefixed copies.  Visual geoms are group 2, collision geoms group 3;
  geoms carry no mass (density 0): the link's mass and inertia are given explicitly.

  Inertia about the hinge axis (y):
    link as a thin rod of length 0.4 m, I_com,yy = K L^2 / 12 = 0.004
    parallel axis K w^2 = 0.3 * 0.2^2 = 0.012
    motor rotor, as joint armature   = 0.984
    total                              J = 1.000 kg m^2
  q = 0 is the link hanging straight down; gravity along -z gives qfrc_bias = K g w sin(q).
-->
<mujoco model="single_link_arm">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="arm">
      <joint type="hinge" axis="0 1 0" armature="0.984" damping="0" frictionloss="0"/>
      <motor gear="1"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="collision">
        <geom group="3" density="0"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="housing" rgba="0.25 0.25 0.28 1"/>
    <material name="link" rgba="0.85 0.45 0.15 1"/>
    <material name="tip" rgba="0.9 0.9 0.9 1"/>
  </asset>

  <worldbody>
    <body name="base" childclass="arm">
      <geom name="housing" class="visual" type="cylinder" size="0.05 0.04" euler="1.5707963267948966 0 0"
            material="housing"/>
      <body name="link">
        <joint name="hinge"/>
        <inertial pos="0 0 -0.2" mass="0.3" diaginertia="0.004 0.004 0.0001"/>
        <geom name="link_visual" class="visual" type="capsule" fromto="0 0 0 0 0 -0.4" size="0.025"
              material="link"/>
        <geom name="tip_visual" class="visual" type="sphere" pos="0 0 -0.4" size="0.03" material="tip"/>
        <geom name="link_collision" class="collision" type="capsule" fromto="0 0 0 0 0 -0.4" size="0.015"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="motor" class="arm" joint="hinge"/>
  </actuator>

  <sensor>
    <jointpos name="q" joint="hinge"/>
    <jointvel name="qdot" joint="hinge"/>
  </sensor>
</mujoco>

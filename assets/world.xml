<!--
  The world of the arm scenes: physics options, floor, light, sky.  No arms here:
  scene.xml adds twelve with <replicate>, and the simulator attaches N with MjSpec.
-->
<mujoco model="world">
  <!-- Contacts are off: 1 m apart, 0.4 m links with axes 1 m above the floor cannot touch
       anything, and collision detection would be a third of the cost of a step.
       The simulator turns them on with mujoco.contacts = true. -->
  <option gravity="0 0 -9.8" integrator="RK4" timestep="0.001">
    <flag contact="disable"/>
  </option>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="90" elevation="-15"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3"
             markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5" reflectance="0.2"/>
  </asset>

  <worldbody>
    <light pos="3.3 -3 4" dir="0 0.6 -0.8" directional="true"/>
    <geom name="floor" size="0 0 0.05" type="plane" material="groundplane"/>
  </worldbody>
</mujoco>

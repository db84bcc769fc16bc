<!--
  Example 2 scene: the world of world.xml and twelve prefixed copies of arm.xml in a
  row, 1 m apart (two 0.4 m links can never touch), hinge axes 1 m above the floor; g = 9.8 m/s^2 as in the paper.
  Names follow MuJoCo's replicate convention: "arm/hinge/00" ... "arm/hinge/11"
  (agent i is copy i-1).  Open it with:  python -m mujoco.viewer --mjcf=assets/scene.xml
  The simulator builds the same scene for any N with MjSpec (arms/plants/mujoco_arms.py).
-->
<mujoco model="example2_scene">
  <include file="world.xml"/>
  <asset>
    <model name="arm" file="arm.xml"/>
  </asset>
  <worldbody>
    <replicate count="12" offset="1 0 0" sep="/">
      <frame pos="0 0 1">
        <attach model="arm" body="base" prefix="arm/"/>
      </frame>
    </replicate>
  </worldbody>
</mujoco>

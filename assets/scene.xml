<!--
  Example 2 scene: the world of world.xml and twelve prefixed copies of arm.xml in a row, 1 m
  apart (two 0.4 m links can never touch), hinge axes 1 m above the floor; g = 9.8 m/s^2 as in
  the paper.  Agent i is the arm with the prefix "armNN/" (NN = 01 ... 12, as in the paper):
  "arm01/hinge", "arm01/motor", "arm01/q".  Open it with:
    python -m mujoco.viewer --mjcf=assets/scene.xml
  The simulator builds the same scene for any N with MjSpec (arms/plants/mujoco_arms.py).
-->
<mujoco model="example2_scene">
  <include file="world.xml"/>
  <asset>
    <model name="arm" file="arm.xml"/>
  </asset>
  <worldbody>
    <frame pos="0 0 1"><attach model="arm" body="base" prefix="arm01/"/></frame>
    <frame pos="1 0 1"><attach model="arm" body="base" prefix="arm02/"/></frame>
    <frame pos="2 0 1"><attach model="arm" body="base" prefix="arm03/"/></frame>
    <frame pos="3 0 1"><attach model="arm" body="base" prefix="arm04/"/></frame>
    <frame pos="4 0 1"><attach model="arm" body="base" prefix="arm05/"/></frame>
    <frame pos="5 0 1"><attach model="arm" body="base" prefix="arm06/"/></frame>
    <frame pos="6 0 1"><attach model="arm" body="base" prefix="arm07/"/></frame>
    <frame pos="7 0 1"><attach model="arm" body="base" prefix="arm08/"/></frame>
    <frame pos="8 0 1"><attach model="arm" body="base" prefix="arm09/"/></frame>
    <frame pos="9 0 1"><attach model="arm" body="base" prefix="arm10/"/></frame>
    <frame pos="10 0 1"><attach model="arm" body="base" prefix="arm11/"/></frame>
    <frame pos="11 0 1"><attach model="arm" body="base" prefix="arm12/"/></frame>
  </worldbody>
</mujoco>

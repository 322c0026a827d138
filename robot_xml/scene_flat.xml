<!-- AzureLoong on flat ground: the scene used for training, evaluation and CPU validation. -->
<mujoco model="azureloong_flat">
  <include file="azureloong.xml"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global offwidth="640" offheight="480"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.3 0.35 0.4" rgb2="0.4 0.45 0.5" width="300" height="300"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true"/>
  </asset>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1" directional="true"/>
    <!-- contype 1 / conaffinity 2 pairs only with the feet (contype 2, conaffinity 1) -->
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="1" conaffinity="2" condim="3" friction="1.0 0.005 0.0001"/>
  </worldbody>
</mujoco>

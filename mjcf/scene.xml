<!--
  The PMC scene: the machine (pmc.xml, with its physics settings and home keyframe) over the
  granite table, with a floor and lights.
-->
<mujoco model="pmc scene">
  <include file="pmc.xml"/>

  <visual>
    <global azimuth="135" elevation="-20"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.6 0.6 0.6"/>
  </visual>

  <worldbody>
    <light name="key" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="2 2 0.05" pos="0 0 -0.9" rgba="0.82 0.82 0.80 1"
          contype="0" conaffinity="0"/>
    <!-- granite table, 500 x 500 mm: its top is the body's origin (z = table height in {W});
         the testbed moves it for each constraint plane and under the indicators in use -->
    <body name="table" pos="0 0 0">
      <geom name="table_top" type="box" size="0.25 0.25 0.05" pos="0 0 -0.05" rgba="0.30 0.30 0.32 1"
            contype="0" conaffinity="0"/>
      <geom name="table_stand" type="box" size="0.2 0.2 0.4" pos="0 0 -0.5" rgba="0.45 0.45 0.47 1"
            contype="0" conaffinity="0"/>
    </body>
  </worldbody>

</mujoco>

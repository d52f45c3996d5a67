<?xml version="1.0"?>
<!--
  A fixed, fully specified initial condition that sil/fdm.py loads before
  writing each run's initial condition. JSBSim's FGInitialCondition derives
  every setter's result from its previous state (wind = true-air vector
  minus ground vector, geodetic altitude solved from the old position), so
  without this the last digits of a run would depend on the runs before it.
  Loading this file overwrites position, orientation, velocity and rates
  exactly, which makes every reset start from the same state.
  (Position: an exact ECEF point near 0 N 0 E on the equator, ft.)
-->
<initialize name="canonical" version="2.0">
  <position frame="ECEF">
    <x unit="FT"> 20925646.0 </x>
    <y unit="FT"> 0.0 </y>
    <z unit="FT"> 0.0 </z>
  </position>
  <orientation unit="RAD" frame="LOCAL">
    <roll> 0.0 </roll>
    <pitch> 0.0 </pitch>
    <yaw> 0.0 </yaw>
  </orientation>
  <velocity unit="FT/SEC" frame="LOCAL">
    <x> 0.0 </x>
    <y> 0.0 </y>
    <z> 0.0 </z>
  </velocity>
  <attitude_rate unit="RAD/SEC" frame="BODY">
    <roll> 0.0 </roll>
    <pitch> 0.0 </pitch>
    <yaw> 0.0 </yaw>
  </attitude_rate>
</initialize>

<?xml version="1.0"?>
<!--
  qpsil quadplane: a Skywalker-1900-class VTOL (1.9 m span, 5 kg, high wing,
  T-tail, single boom, pusher) with an H-configuration lift system of four
  rotors. JSBSim 1.3.3.

  Sources (tags as in shared/reference/aero-data.md):
    GRY  Gryte et al., Skywalker X8 aerodynamic model, ICUAS 2018
    BM2  Beard & McLain, mavsim_public aerosonde_parameters.py (model form)
    LL   last_letter skywalker_2013 parameters (geometry, deflection limits)
    PX4  PX4 gazebo standard_vtol (rotor drag, rotor layout, mass class)
    PPZ  Paparazzi rotwing JSBSim models (external-reaction rotors, lags)
    JSB  JSBSim 1.3.3 wheel engine/ files (APC 18x8E data)
    PK   peterkrull/quad thrust time-constant measurement
    TXT  textbook estimation (Nelson 1998; Etkin & Reid 1996)
    Est. our own estimate, reasoned in aero-data.md or in the comment
    paper  the qpsil reference paper (span, mass)

  FRAMES AND UNITS. <location> is in the structural frame (x aft, y right,
  z up); its origin is the CG. External forces/moments are in the BODY frame
  (x forward, y right, z down) and JSBSim reads their magnitudes as lbf and
  lbf*ft (a unit="N" attribute would be ignored), so every magnitude below is
  computed in SI and converted with 0.2248089 lbf/N and 0.7375621 lbf*ft/(N*m).

  CHANNELS (sil/channels.py). Inputs are written by sil/fdm.py to
  fcs/channel/<name>: motor_fr motor_rl motor_fl motor_rr pusher (0..1) and
  aileron elevator rudder (-1..1). Channel senses: +aileron rolls right,
  +elevator pitches nose up, +rudder yaws nose right. The surface angles
  fcs/surface/*-rad are in Beard & McLain's sense (+da rolls right,
  +de trailing edge down = nose down, +dr trailing edge left = nose left),
  so the B&M derivatives are used as published:
      da = +cmd * 0.349 rad, de = -cmd * 0.349 rad, dr = -cmd * 0.349 rad.
-->
<!-- release="PRODUCTION": JSBSim's maturity flag (ALPHA/BETA print a
     "will not fly as expected" warning at load). The model passes the
     physical checks of tests/sil/test_aircraft.py; its coefficients are
     published proxies and estimates, as cited below. -->
<fdm_config name="qpsil quadplane" version="2.0" release="PRODUCTION">

  <fileheader>
    <author>qpsil</author>
    <filecreationdate>2026-05-09</filecreationdate>
    <version>1</version>
    <description>Skywalker-1900-class quadplane for SIL attitude tuning</description>
  </fileheader>

  <!-- ================================================================== -->
  <metrics>
    <!-- S 0.45 m2, c 0.24 m: LL SW2013 (nearest published geometry); b 1.9 m: paper -->
    <wingarea unit="M2"> 0.45 </wingarea>
    <wingspan unit="M"> 1.90 </wingspan>
    <chord unit="M"> 0.24 </chord>
    <!-- H-tail 0.065 m2 at 0.75 m, fin 0.038 m2 at 0.78 m: Est. (aero-data 2, TXT tail volumes) -->
    <htailarea unit="M2"> 0.065 </htailarea>
    <htailarm unit="M"> 0.75 </htailarm>
    <vtailarea unit="M2"> 0.038 </vtailarea>
    <vtailarm unit="M"> 0.78 </vtailarm>
    <!-- Derivatives are about the CG (the Est. column's static margin is in Cm_alpha) -->
    <location name="AERORP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="VRP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </metrics>

  <!-- ================================================================== -->
  <!-- Whole-aircraft inertia, Est. item build-up (aero-data 1, "Use Ixx 0.40,
       Iyy 0.35, Izz 0.75, Jxz 0.02"). Jxz is B&M's (positive for a tail
       above and behind the CG); with negated_crossproduct_inertia="false"
       JSBSim takes <ixz> as that Jxz (aero-data note (c), RUN). -->
  <mass_balance negated_crossproduct_inertia="false">
    <ixx unit="KG*M2"> 0.40 </ixx>
    <iyy unit="KG*M2"> 0.35 </iyy>
    <izz unit="KG*M2"> 0.75 </izz>
    <ixy unit="KG*M2"> 0.0 </ixy>
    <ixz unit="KG*M2"> 0.02 </ixz>
    <iyz unit="KG*M2"> 0.0 </iyz>
    <!-- 5.0 kg maximum take-off mass (paper): 3.8 kg airframe and a 1.2 kg
         battery (Est.: a 6S 10 Ah Li-ion pack) as a point mass at the CG, so
         the nominal mass, CG and inertia are the 5.0 kg above. The battery's
         weight and position are what sil/airframe.py varies per seed (mass
         and CG). -->
    <emptywt unit="KG"> 3.8 </emptywt>
    <location name="CG" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <pointmass name="battery">
      <weight unit="KG"> 1.2 </weight>
      <location unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    </pointmass>
  </mass_balance>

  <!-- ================================================================== -->
  <!-- Four skid pads under the VTOL booms (y +-0.45 m, x +-0.30 m, 0.15 m
       below the CG) and structure points for nose, tail and wing tips.
       Est.: each pad carries 12.3 N; k 1200 N/m gives 10 mm static
       deflection and a 5 Hz heave mode, c 60 N/(m/s) damps it at about
       0.8 of critical (stable at 400 Hz: omega*dt = 0.08). Friction: PPZ
       rotwing contacts (static 0.8, dynamic 0.5); skids do not roll, so
       the rolling friction is the sliding one, 0.5 (Est.). -->
  <ground_reactions>
    <contact type="BOGEY" name="skid_front_left">
      <location unit="M"> <x> -0.30 </x> <y> -0.45 </y> <z> -0.15 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <rolling_friction> 0.5 </rolling_friction>
      <spring_coeff unit="N/M"> 1200 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
      <max_steer unit="DEG"> 0 </max_steer>
      <brake_group> NONE </brake_group>
      <retractable> 0 </retractable>
    </contact>
    <contact type="BOGEY" name="skid_front_right">
      <location unit="M"> <x> -0.30 </x> <y> 0.45 </y> <z> -0.15 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <rolling_friction> 0.5 </rolling_friction>
      <spring_coeff unit="N/M"> 1200 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
      <max_steer unit="DEG"> 0 </max_steer>
      <brake_group> NONE </brake_group>
      <retractable> 0 </retractable>
    </contact>
    <contact type="BOGEY" name="skid_rear_left">
      <location unit="M"> <x> 0.30 </x> <y> -0.45 </y> <z> -0.15 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <rolling_friction> 0.5 </rolling_friction>
      <spring_coeff unit="N/M"> 1200 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
      <max_steer unit="DEG"> 0 </max_steer>
      <brake_group> NONE </brake_group>
      <retractable> 0 </retractable>
    </contact>
    <contact type="BOGEY" name="skid_rear_right">
      <location unit="M"> <x> 0.30 </x> <y> 0.45 </y> <z> -0.15 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <rolling_friction> 0.5 </rolling_friction>
      <spring_coeff unit="N/M"> 1200 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
      <max_steer unit="DEG"> 0 </max_steer>
      <brake_group> NONE </brake_group>
      <retractable> 0 </retractable>
    </contact>
    <!-- Structure points (Est. geometry: pod nose 0.35 m ahead, T-tail
         0.85 m aft, wing tips at 0.95 m, wing 0.08 m above the CG);
         stiffer (5000 N/m) so a crash or tail strike stops on them. -->
    <contact type="STRUCTURE" name="nose">
      <location unit="M"> <x> -0.35 </x> <y> 0 </y> <z> -0.08 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 5000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 150 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="tail">
      <location unit="M"> <x> 0.85 </x> <y> 0 </y> <z> -0.02 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 5000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 150 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="left_wing_tip">
      <location unit="M"> <x> 0.05 </x> <y> -0.95 </y> <z> 0.08 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 5000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 150 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="right_wing_tip">
      <location unit="M"> <x> 0.05 </x> <y> 0.95 </y> <z> 0.08 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 5000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 150 </damping_coeff>
    </contact>
  </ground_reactions>

  <!-- ================================================================== -->
  <!-- Propulsion is modelled in the <system> below and applied here. The
       JSBSim <propulsion> route is not used: a 90-deg-pitched propeller
       gives no in-plane force (aero-data 3, RUN) and its rpm lag is 4-8x
       slower than measured motors. -->
  <propulsion/>

  <external_reactions>
    <!-- Lift rotors, H layout: x +-0.40 m, y +-0.45 m (Est. mass build-up,
         aero-data 1; PX4 standard_vtol uses +-0.35 m), rotor plane 0.08 m
         above the CG (Est.: props on top of under-wing booms). Thrust along
         body -z. -->
    <force name="rotor_fr" frame="BODY">
      <function> <property>propulsion/rotor[0]/thrust-lbf</property> </function>
      <location unit="M"> <x> -0.40 </x> <y> 0.45 </y> <z> 0.08 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor_rl" frame="BODY">
      <function> <property>propulsion/rotor[1]/thrust-lbf</property> </function>
      <location unit="M"> <x> 0.40 </x> <y> -0.45 </y> <z> 0.08 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor_fl" frame="BODY">
      <function> <property>propulsion/rotor[2]/thrust-lbf</property> </function>
      <location unit="M"> <x> -0.40 </x> <y> -0.45 </y> <z> 0.08 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor_rr" frame="BODY">
      <function> <property>propulsion/rotor[3]/thrust-lbf</property> </function>
      <location unit="M"> <x> 0.40 </x> <y> 0.45 </y> <z> 0.08 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <!-- Reaction torque about body z of all four rotors (signed per spin
         direction in the system below; + = nose right). -->
    <moment name="rotor_reaction" frame="BODY">
      <function> <property>propulsion/rotors/yaw-moment-lbfft</property> </function>
      <direction> <x> 0 </x> <y> 0 </y> <z> 1 </z> </direction>
    </moment>
    <!-- Rotor in-plane drag (H-force) of the four rotors, applied at the
         rotor-plane centroid (the rotors are symmetric about the CG). -->
    <force name="rotor_hforce_x" frame="BODY">
      <function> <property>propulsion/rotors/hforce-x-lbf</property> </function>
      <location unit="M"> <x> 0 </x> <y> 0 </y> <z> 0.08 </z> </location>
      <direction> <x> 1 </x> <y> 0 </y> <z> 0 </z> </direction>
    </force>
    <force name="rotor_hforce_y" frame="BODY">
      <function> <property>propulsion/rotors/hforce-y-lbf</property> </function>
      <location unit="M"> <x> 0 </x> <y> 0 </y> <z> 0.08 </z> </location>
      <direction> <x> 0 </x> <y> 1 </y> <z> 0 </z> </direction>
    </force>
    <!-- Pusher at the rear of the pod, thrust line through the CG (Est.). -->
    <force name="pusher" frame="BODY">
      <function> <property>propulsion/pusher/thrust-lbf</property> </function>
      <location unit="M"> <x> 0.30 </x> <y> 0 </y> <z> 0 </z> </location>
      <direction> <x> 1 </x> <y> 0 </y> <z> 0 </z> </direction>
    </force>
    <moment name="pusher_reaction" frame="BODY">
      <function> <property>propulsion/pusher/roll-moment-lbfft</property> </function>
      <direction> <x> 1 </x> <y> 0 </y> <z> 0 </z> </direction>
    </moment>
  </external_reactions>

  <!-- ================================================================== -->
  <system name="qpsil propulsion and actuators">

    <!-- Channel inputs written by sil/fdm.py (sil/channels.py order). -->
    <property value="0"> fcs/channel/motor_fr </property>
    <property value="0"> fcs/channel/motor_rl </property>
    <property value="0"> fcs/channel/motor_fl </property>
    <property value="0"> fcs/channel/motor_rr </property>
    <property value="0"> fcs/channel/pusher </property>
    <property value="0"> fcs/channel/aileron </property>
    <property value="0"> fcs/channel/elevator </property>
    <property value="0"> fcs/channel/rudder </property>

    <!-- Lift rotor constants. 15-inch prop (D 0.381 m), 6000 rpm at full
         command, T_max 25 N at sea level: T/W 2 at 5 kg (aero-data 3, "For
         T/W >= 2 (~25 N max per rotor), 15-16 inch"); CT0 = 25/(rho n^2 D^4)
         = 0.097, in the APC 0.08-0.10 range (JSB, LL). Hover at 5 kg then
         needs 4200 rpm (aero-data Est. 4150-4600 rpm for 15 inch). -->
    <property value="25.0"> propulsion/rotors/thrust-max-N </property>
    <!-- Per-rotor thrust factor (1 nominal): the motor/prop spread that
         sil/airframe.py draws per seed. -->
    <property value="1.0"> propulsion/rotor[0]/thrust-scale </property>
    <property value="1.0"> propulsion/rotor[1]/thrust-scale </property>
    <property value="1.0"> propulsion/rotor[2]/thrust-scale </property>
    <property value="1.0"> propulsion/rotor[3]/thrust-scale </property>
    <property value="6000.0"> propulsion/rotors/rpm-max </property>
    <!-- Thrust falls with axial inflow: CT = CT0 (1 - J/J0), linear fit of
         the APC curves (JSB 18x8E: CT 0.084 -> 0 at J 0.587; LL 12x6E: 0 at
         J 0.79; BM2 CT(J) slope -0.06); J0 0.5 for a low-pitch 15x5.5 lift
         prop (Est., J0 ~ 1.4 P/D). V0 = J0 D n_max = 0.5*0.381*100 = 19.05 m/s
         is the climb speed at which full-speed thrust would vanish. -->
    <property value="19.05"> propulsion/rotors/v-zero-thrust-mps </property>
    <!-- Reaction torque Q = 0.025 m * T (JSB APC 18x8E at hover: Q/T
         0.023 m; the brief's 0.02-0.05 m). -->
    <property value="0.025"> propulsion/rotors/torque-per-thrust-m </property>
    <!-- Rotor + motor bell inertia 3.5e-4 kg m2 (Est.: 28 g 15-inch prop as a
         thin rod m D^2/12 = 3.4e-4; JSB 18x8E file 1.27e-3 scaled by D^5 =
         5e-4) gives the spin-up torque J dOmega/dt. -->
    <property value="3.5e-4"> propulsion/rotors/inertia-kgm2 </property>
    <!-- Rotor speed lag 1/tau = 20 1/s (tau 0.05 s: PK bench step 0.050 s,
         PPZ rotwing 0.056 s). -->
    <property value="20.0"> propulsion/rotors/lag-per-s </property>
    <!-- In-plane (H-force) drag F = k * (n/n_max) * V_inplane per rotor,
         k 0.12 N/(m/s): PX4 gazebo rotor drag 1.06428e-4 N/(rad/s)/(m/s) at
         its hover 783 rad/s is 0.083 N/(m/s) per rotor; we keep that force at
         our hover speed fraction 0.70 (Est. scaling). -->
    <property value="0.12"> propulsion/rotors/hforce-coeff-Ns_m </property>

    <!-- Pusher constants: 13x8 prop (D 0.3302 m) at 9000 rpm full throttle
         (Est., sized so level cruise at 18 m/s needs ~70 % throttle, the
         paper's sweep throttle). Static thrust T_s = CT0 rho n^2 D^4 with
         CT0 0.105 (APC 12x6E PER3 data 0.102-0.107, LL) = 34.4 N at sea
         level; CT = CT0 (1 - J/J0) with J0 0.85 (LL 12x6E zero thrust at J
         0.79, higher pitch here; Est.) -> V0 = J0 D n_max = 42.1 m/s. Torque
         CQ0 = CP0/(2 pi) with CP0 0.05 (LL 12x6E 0.060-0.067, JSB 18x8E 0.025;
         Est.). Lag 1/tau = 20 1/s (PPZ rotwingv3c pusher 0.042 s, PK 0.05 s). -->
    <property value="34.4"> propulsion/pusher/thrust-static-max-N </property>
    <property value="9000.0"> propulsion/pusher/rpm-max </property>
    <property value="42.1"> propulsion/pusher/v-zero-thrust-mps </property>
    <property value="0.86"> propulsion/pusher/torque-static-max-Nm </property>
    <property value="20.0"> propulsion/pusher/lag-per-s </property>

    <!-- Surface actuators: +-20 deg (0.349 rad) travel (LL: +-0.3491 rad on
         a, e, r); servo lag 1/tau 54 1/s (PPZ rotwing3 surfaces c1 = 54);
         rate limit 300 deg/s = 15 full-scale units/s (Est.: hobby servo
         0.1-0.2 s/60 deg under load). -->
    <property value="0.349"> fcs/surface/max-deflection-rad </property>

    <channel name="lift rotors">
      <!-- Normalised rotor speed n/n_max follows the command with a first
           order lag (the ESC maps command to speed linearly, sil/channels.py). -->
      <actuator name="rotor_fr_speed">
        <input> fcs/channel/motor_fr </input>
        <lag> 20.0 </lag> <!-- PK, PPZ: tau 0.05 s, see lag-per-s above -->
        <clipto> <min> 0 </min> <max> 1 </max> </clipto>
        <output> propulsion/rotor[0]/speed-norm </output>
      </actuator>
      <actuator name="rotor_rl_speed">
        <input> fcs/channel/motor_rl </input>
        <lag> 20.0 </lag> <!-- PK, PPZ -->
        <clipto> <min> 0 </min> <max> 1 </max> </clipto>
        <output> propulsion/rotor[1]/speed-norm </output>
      </actuator>
      <actuator name="rotor_fl_speed">
        <input> fcs/channel/motor_fl </input>
        <lag> 20.0 </lag> <!-- PK, PPZ -->
        <clipto> <min> 0 </min> <max> 1 </max> </clipto>
        <output> propulsion/rotor[2]/speed-norm </output>
      </actuator>
      <actuator name="rotor_rr_speed">
        <input> fcs/channel/motor_rr </input>
        <lag> 20.0 </lag> <!-- PK, PPZ -->
        <clipto> <min> 0 </min> <max> 1 </max> </clipto>
        <output> propulsion/rotor[3]/speed-norm </output>
      </actuator>

      <!-- Air density ratio rho/rho_SL (rho_SL = 0.0023769 slug/ft3, ISA). -->
      <fcs_function name="propulsion/density-ratio">
        <function>
          <quotient>
            <property>atmosphere/rho-slugs_ft3</property>
            <value> 0.0023769 </value>
          </quotient>
        </function>
      </fcs_function>

      <!-- Axial (climb) inflow at each rotor, m/s: minus the body-z air
           velocity of the rotor hub, w + p*y - q*x (body x fwd, y right).
           Held within [-3, V0]: beyond a 3 m/s descent the linear law does
           not hold (vortex ring state; Est.). -->
      <fcs_function name="propulsion/rotor[0]/inflow-mps">
        <function>
          <max> <value> -3.0 </value> <min> <property>propulsion/rotors/v-zero-thrust-mps</property>
          <product> <value> -0.3048 </value>
            <sum> <property>velocities/w-aero-fps</property>
              <product> <property>velocities/p-aero-rad_sec</property> <value> 1.4764 </value> </product>  <!-- y +0.45 m in ft -->
              <product> <property>velocities/q-aero-rad_sec</property> <value> -1.3123 </value> </product> <!-- -x, x +0.40 m in ft -->
            </sum>
          </product> </min> </max>
        </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor[1]/inflow-mps">
        <function>
          <max> <value> -3.0 </value> <min> <property>propulsion/rotors/v-zero-thrust-mps</property>
          <product> <value> -0.3048 </value>
            <sum> <property>velocities/w-aero-fps</property>
              <product> <property>velocities/p-aero-rad_sec</property> <value> -1.4764 </value> </product> <!-- y -0.45 m -->
              <product> <property>velocities/q-aero-rad_sec</property> <value> 1.3123 </value> </product>  <!-- x -0.40 m -->
            </sum>
          </product> </min> </max>
        </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor[2]/inflow-mps">
        <function>
          <max> <value> -3.0 </value> <min> <property>propulsion/rotors/v-zero-thrust-mps</property>
          <product> <value> -0.3048 </value>
            <sum> <property>velocities/w-aero-fps</property>
              <product> <property>velocities/p-aero-rad_sec</property> <value> -1.4764 </value> </product> <!-- y -0.45 m -->
              <product> <property>velocities/q-aero-rad_sec</property> <value> -1.3123 </value> </product> <!-- x +0.40 m -->
            </sum>
          </product> </min> </max>
        </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor[3]/inflow-mps">
        <function>
          <max> <value> -3.0 </value> <min> <property>propulsion/rotors/v-zero-thrust-mps</property>
          <product> <value> -0.3048 </value>
            <sum> <property>velocities/w-aero-fps</property>
              <product> <property>velocities/p-aero-rad_sec</property> <value> 1.4764 </value> </product>  <!-- y +0.45 m -->
              <product> <property>velocities/q-aero-rad_sec</property> <value> 1.3123 </value> </product>  <!-- x -0.40 m -->
            </sum>
          </product> </min> </max>
        </function>
      </fcs_function>

      <!-- Thrust, N: T = T_max (rho/rho0) max(0, s^2 - s V_ax/V0), s = n/n_max
           (T = CT(J) rho n^2 D^4 with the linear CT(J) above). -->
      <fcs_function name="propulsion/rotor[0]/thrust-N">
        <function>
          <product> <property>propulsion/rotors/thrust-max-N</property> <property>propulsion/density-ratio</property>
            <property>propulsion/rotor[0]/thrust-scale</property>
            <max> <value> 0 </value>
              <product> <property>propulsion/rotor[0]/speed-norm</property>
                <difference> <property>propulsion/rotor[0]/speed-norm</property>
                  <quotient> <property>propulsion/rotor[0]/inflow-mps</property> <property>propulsion/rotors/v-zero-thrust-mps</property> </quotient>
                </difference>
              </product>
            </max>
          </product>
        </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor[1]/thrust-N">
        <function>
          <product> <property>propulsion/rotors/thrust-max-N</property> <property>propulsion/density-ratio</property>
            <property>propulsion/rotor[1]/thrust-scale</property>
            <max> <value> 0 </value>
              <product> <property>propulsion/rotor[1]/speed-norm</property>
                <difference> <property>propulsion/rotor[1]/speed-norm</property>
                  <quotient> <property>propulsion/rotor[1]/inflow-mps</property> <property>propulsion/rotors/v-zero-thrust-mps</property> </quotient>
                </difference>
              </product>
            </max>
          </product>
        </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor[2]/thrust-N">
        <function>
          <product> <property>propulsion/rotors/thrust-max-N</property> <property>propulsion/density-ratio</property>
            <property>propulsion/rotor[2]/thrust-scale</property>
            <max> <value> 0 </value>
              <product> <property>propulsion/rotor[2]/speed-norm</property>
                <difference> <property>propulsion/rotor[2]/speed-norm</property>
                  <quotient> <property>propulsion/rotor[2]/inflow-mps</property> <property>propulsion/rotors/v-zero-thrust-mps</property> </quotient>
                </difference>
              </product>
            </max>
          </product>
        </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor[3]/thrust-N">
        <function>
          <product> <property>propulsion/rotors/thrust-max-N</property> <property>propulsion/density-ratio</property>
            <property>propulsion/rotor[3]/thrust-scale</property>
            <max> <value> 0 </value>
              <product> <property>propulsion/rotor[3]/speed-norm</property>
                <difference> <property>propulsion/rotor[3]/speed-norm</property>
                  <quotient> <property>propulsion/rotor[3]/inflow-mps</property> <property>propulsion/rotors/v-zero-thrust-mps</property> </quotient>
                </difference>
              </product>
            </max>
          </product>
        </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor[0]/thrust-lbf">
        <function> <product> <property>propulsion/rotor[0]/thrust-N</property> <value> 0.2248089 </value> </product> </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor[1]/thrust-lbf">
        <function> <product> <property>propulsion/rotor[1]/thrust-N</property> <value> 0.2248089 </value> </product> </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor[2]/thrust-lbf">
        <function> <product> <property>propulsion/rotor[2]/thrust-N</property> <value> 0.2248089 </value> </product> </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor[3]/thrust-lbf">
        <function> <product> <property>propulsion/rotor[3]/thrust-N</property> <value> 0.2248089 </value> </product> </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor[0]/rpm">
        <function> <product> <property>propulsion/rotor[0]/speed-norm</property> <property>propulsion/rotors/rpm-max</property> </product> </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor[1]/rpm">
        <function> <product> <property>propulsion/rotor[1]/speed-norm</property> <property>propulsion/rotors/rpm-max</property> </product> </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor[2]/rpm">
        <function> <product> <property>propulsion/rotor[2]/speed-norm</property> <property>propulsion/rotors/rpm-max</property> </product> </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor[3]/rpm">
        <function> <product> <property>propulsion/rotor[3]/speed-norm</property> <property>propulsion/rotors/rpm-max</property> </product> </function>
      </fcs_function>

      <!-- Reaction torque about body z, N m: sum over rotors of
           spin_i * (Q/T * T_i + J_r * dOmega_i/dt), spin +1 for the CCW
           rotors 0 and 1 (sil/channels.py YAW_SIGN), -1 for CW 2 and 3.
           dOmega/dt = (cmd - s) * lag * Omega_max, Omega_max = 2 pi 6000/60
           = 628.3 rad/s (the first-order lag's derivative). -->
      <fcs_function name="propulsion/rotors/yaw-moment-Nm">
        <function>
          <sum>
            <product> <property>propulsion/rotors/torque-per-thrust-m</property>
              <sum>
                <property>propulsion/rotor[0]/thrust-N</property>
                <property>propulsion/rotor[1]/thrust-N</property>
                <property>-propulsion/rotor[2]/thrust-N</property>
                <property>-propulsion/rotor[3]/thrust-N</property>
              </sum>
            </product>
            <product> <property>propulsion/rotors/inertia-kgm2</property> <property>propulsion/rotors/lag-per-s</property> <value> 628.3 </value>
              <sum>
                <max> <value> 0 </value> <min> <value> 1 </value> <property>fcs/channel/motor_fr</property> </min> </max>
                <max> <value> 0 </value> <min> <value> 1 </value> <property>fcs/channel/motor_rl</property> </min> </max>
                <product> <value> -1 </value> <max> <value> 0 </value> <min> <value> 1 </value> <property>fcs/channel/motor_fl</property> </min> </max> </product>
                <product> <value> -1 </value> <max> <value> 0 </value> <min> <value> 1 </value> <property>fcs/channel/motor_rr</property> </min> </max> </product>
                <property>-propulsion/rotor[0]/speed-norm</property>
                <property>-propulsion/rotor[1]/speed-norm</property>
                <property>propulsion/rotor[2]/speed-norm</property>
                <property>propulsion/rotor[3]/speed-norm</property>
              </sum>
            </product>
          </sum>
        </function>
      </fcs_function>
      <fcs_function name="propulsion/rotors/yaw-moment-lbfft">
        <function> <product> <property>propulsion/rotors/yaw-moment-Nm</property> <value> 0.7375621 </value> </product> </function>
      </fcs_function>

      <!-- H-force, lbf: -k * sum(s_i) * V_inplane (body u, v air velocity). -->
      <fcs_function name="propulsion/rotors/speed-norm-sum">
        <function>
          <sum>
            <property>propulsion/rotor[0]/speed-norm</property>
            <property>propulsion/rotor[1]/speed-norm</property>
            <property>propulsion/rotor[2]/speed-norm</property>
            <property>propulsion/rotor[3]/speed-norm</property>
          </sum>
        </function>
      </fcs_function>
      <fcs_function name="propulsion/rotors/hforce-x-lbf">
        <function>
          <product> <value> -0.0685218 </value> <!-- 0.3048 m/ft * 0.2248089 lbf/N -->
            <property>propulsion/rotors/hforce-coeff-Ns_m</property>
            <property>propulsion/rotors/speed-norm-sum</property>
            <property>velocities/u-aero-fps</property>
          </product>
        </function>
      </fcs_function>
      <fcs_function name="propulsion/rotors/hforce-y-lbf">
        <function>
          <product> <value> -0.0685218 </value>
            <property>propulsion/rotors/hforce-coeff-Ns_m</property>
            <property>propulsion/rotors/speed-norm-sum</property>
            <property>velocities/v-aero-fps</property>
          </product>
        </function>
      </fcs_function>
    </channel>

    <channel name="pusher">
      <actuator name="pusher_speed">
        <input> fcs/channel/pusher </input>
        <lag> 20.0 </lag> <!-- PPZ, PK: see pusher lag-per-s above -->
        <clipto> <min> 0 </min> <max> 1 </max> </clipto>
        <output> propulsion/pusher/speed-norm </output>
      </actuator>
      <!-- T = T_s (rho/rho0) max(s^2 - s u/V0, -0.5 s^2): the linear CT(J)
           law, floored at CT = -0.5 CT0 (windmill brake; Est.). -->
      <fcs_function name="propulsion/pusher/thrust-N">
        <function>
          <product> <property>propulsion/pusher/thrust-static-max-N</property> <property>propulsion/density-ratio</property>
            <property>propulsion/pusher/speed-norm</property>
            <max>
              <product> <value> -0.5 </value> <property>propulsion/pusher/speed-norm</property> </product>
              <difference> <property>propulsion/pusher/speed-norm</property>
                <quotient>
                  <product> <property>velocities/u-aero-fps</property> <value> 0.3048 </value> </product>
                  <property>propulsion/pusher/v-zero-thrust-mps</property>
                </quotient>
              </difference>
            </max>
          </product>
        </function>
      </fcs_function>
      <fcs_function name="propulsion/pusher/thrust-lbf">
        <function> <product> <property>propulsion/pusher/thrust-N</property> <value> 0.2248089 </value> </product> </function>
      </fcs_function>
      <fcs_function name="propulsion/pusher/rpm">
        <function> <product> <property>propulsion/pusher/speed-norm</property> <property>propulsion/pusher/rpm-max</property> </product> </function>
      </fcs_function>
      <!-- Reaction torque: the prop turns clockwise seen from behind, so the
           airframe is rolled left (Est. convention); Q = Q_s (rho/rho0) s^2. -->
      <fcs_function name="propulsion/pusher/roll-moment-lbfft">
        <function>
          <product> <value> -0.7375621 </value>
            <property>propulsion/pusher/torque-static-max-Nm</property> <property>propulsion/density-ratio</property>
            <property>propulsion/pusher/speed-norm</property> <property>propulsion/pusher/speed-norm</property>
          </product>
        </function>
      </fcs_function>
    </channel>

    <channel name="surfaces">
      <actuator name="aileron_servo">
        <input> fcs/channel/aileron </input>
        <lag> 54.0 </lag>        <!-- PPZ rotwing3 surfaces -->
        <rate_limit> 15.0 </rate_limit> <!-- Est. 300 deg/s over +-20 deg -->
        <clipto> <min> -1 </min> <max> 1 </max> </clipto>
        <output> fcs/surface/aileron-norm </output>
      </actuator>
      <actuator name="elevator_servo">
        <input> fcs/channel/elevator </input>
        <lag> 54.0 </lag>        <!-- PPZ -->
        <rate_limit> 15.0 </rate_limit> <!-- Est. -->
        <clipto> <min> -1 </min> <max> 1 </max> </clipto>
        <output> fcs/surface/elevator-norm </output>
      </actuator>
      <actuator name="rudder_servo">
        <input> fcs/channel/rudder </input>
        <lag> 54.0 </lag>        <!-- PPZ -->
        <rate_limit> 15.0 </rate_limit> <!-- Est. -->
        <clipto> <min> -1 </min> <max> 1 </max> </clipto>
        <output> fcs/surface/rudder-norm </output>
      </actuator>
      <!-- Angles in the B&M sense (see the header). -->
      <fcs_function name="fcs/surface/aileron-rad">
        <function> <product> <property>fcs/surface/aileron-norm</property> <property>fcs/surface/max-deflection-rad</property> </product> </function>
      </fcs_function>
      <fcs_function name="fcs/surface/elevator-rad">
        <function> <product> <value> -1 </value> <property>fcs/surface/elevator-norm</property> <property>fcs/surface/max-deflection-rad</property> </product> </function>
      </fcs_function>
      <fcs_function name="fcs/surface/rudder-rad">
        <function> <product> <value> -1 </value> <property>fcs/surface/rudder-norm</property> <property>fcs/surface/max-deflection-rad</property> </product> </function>
      </fcs_function>
    </channel>
  </system>

  <!-- ================================================================== -->
  <!-- Beard & McLain model form (BM2) with the "SW1900 Est." column of
       aero-data.md, plus a B&M stall blend, a flat-plate post-stall regime
       and the VTOL kit drag. All terms scale with qbar, so they vanish at
       zero airspeed: the rate terms use JSBSim's b/(2V) and c/(2V) (0 at
       V = 0 exactly, growing as 1/V near it), whose products with qbar go
       to zero as V; the alpha-dot term is faded in between 3 and 6 m/s
       because alpha-dot is ill-defined near hover. -->
  <aerodynamics>

    <!-- Stall blend constants: alpha0 0.26 rad (Est.: EPP CL table peaks at
         13 deg, PX4 lift plugin stalls at 0.339 rad), M 50 (BM2). -->
    <property value="0.26"> aero/stall/alpha0-rad </property>
    <property value="50.0"> aero/stall/M </property>

    <function name="aero/stall/sigma">
      <description>B&amp;M blending function: 0 attached, 1 stalled</description>
      <quotient>
        <sum>
          <value> 1 </value>
          <exp> <product> <property>-aero/stall/M</property> <difference> <property>aero/alpha-rad</property> <property>aero/stall/alpha0-rad</property> </difference> </product> </exp>
          <exp> <product> <property>aero/stall/M</property> <sum> <property>aero/alpha-rad</property> <property>aero/stall/alpha0-rad</property> </sum> </product> </exp>
        </sum>
        <product>
          <sum> <value> 1 </value>
            <exp> <product> <property>-aero/stall/M</property> <difference> <property>aero/alpha-rad</property> <property>aero/stall/alpha0-rad</property> </difference> </product> </exp>
          </sum>
          <sum> <value> 1 </value>
            <exp> <product> <property>aero/stall/M</property> <sum> <property>aero/alpha-rad</property> <property>aero/stall/alpha0-rad</property> </sum> </product> </exp>
          </sum>
        </product>
      </quotient>
    </function>

    <function name="aero/stall/attached">
      <difference> <value> 1 </value> <property>aero/stall/sigma</property> </difference>
    </function>

    <!-- Flat-plate normal force 2 sin^2(alpha) (B&M's post-stall lift is
         its lift component 2 sign(a) sin^2 a cos a; the drag component
         2 sin^2 a |sin a| follows from the same normal force). -->
    <function name="aero/stall/flat-plate-normal">
      <product> <value> 2 </value> <sin> <property>aero/alpha-rad</property> </sin> <sin> <property>aero/alpha-rad</property> </sin> </product>
    </function>

    <!-- CL0 + CLalpha alpha, Est. column: CL0 0.35, CLalpha 5.2 /rad -->
    <function name="aero/coefficient/CL-linear">
      <sum> <value> 0.35 </value> <product> <value> 5.2 </value> <property>aero/alpha-rad</property> </product> </sum>
    </function>

    <function name="aero/lowspeed-fade">
      <description>0 below 3 m/s, 1 above 6 m/s (alpha-dot gate; Est.: well below the 11.5 m/s stall)</description>
      <table>
        <independentVar lookup="row">velocities/vt-fps</independentVar>
        <tableData>
          0.0     0.0
          9.843   0.0
          19.685  1.0
        </tableData>
      </table>
    </function>

    <function name="aero/coefficient/CL">
      <sum>
        <product> <property>aero/stall/attached</property> <property>aero/coefficient/CL-linear</property> </product>
        <product> <property>aero/stall/sigma</property> <property>aero/stall/flat-plate-normal</property>
          <cos> <property>aero/alpha-rad</property> </cos>
          <sign> <property>aero/alpha-rad</property> </sign> <!-- sin^2 carries no sign -->
        </product>
        <!-- CLq 3.3 (Est.; BM2 7.95, GBS 3.9, GRY 3.87) -->
        <product> <value> 3.3 </value> <property>aero/ci2vel</property> <property>velocities/q-aero-rad_sec</property> </product>
        <!-- CLde 0.27 (Est.; GRY 0.278, BM2 0.13) -->
        <product> <value> 0.27 </value> <property>fcs/surface/elevator-rad</property> </product>
      </sum>
    </function>

    <function name="aero/coefficient/CD">
      <sum>
        <!-- CD0 clean 0.035 (Est. column) -->
        <value> 0.035 </value>
        <!-- Stopped lift rotors and VTOL booms, Delta CD0 0.015 (Est.,
             aero-data 3: kit 0.005-0.01 m2, Delta CD0 0.011-0.022) -->
        <value> 0.015 </value>
        <!-- Induced: (CL0 + CLa a)^2 / (pi e AR), e 0.8 (Est.), AR = b^2/S
             = 8.02: pi e AR = 20.16 (BM2 form) -->
        <product> <property>aero/stall/attached</property>
          <quotient> <pow> <property>aero/coefficient/CL-linear</property> <value> 2 </value> </pow> <value> 20.16 </value> </quotient>
        </product>
        <product> <property>aero/stall/sigma</property> <property>aero/stall/flat-plate-normal</property>
          <abs> <sin> <property>aero/alpha-rad</property> </sin> </abs>
        </product>
        <!-- CDde 0.01 per rad of |de| (Est.; BM2 0.0135, GRY 0.0633 de^2) -->
        <product> <value> 0.01 </value> <abs> <property>fcs/surface/elevator-rad</property> </abs> </product>
      </sum>
    </function>

    <!-- Lateral terms use sin(beta): linear near beta = 0 as published, and
         bounded when the vehicle moves sideways in hover. -->
    <function name="aero/coefficient/CY">
      <sum>
        <!-- CYbeta -0.30 (Est.; GRY -0.22, EPP -0.285) -->
        <product> <value> -0.30 </value> <sin> <property>aero/beta-rad</property> </sin> </product>
        <!-- CYp 0 (Est., BM2 0) -->
        <!-- CYr 0.20 (Est., fin 0.038 m2 at 0.78 m, TXT) -->
        <product> <value> 0.20 </value> <property>aero/bi2vel</property> <property>velocities/r-aero-rad_sec</property> </product>
        <!-- CYda 0 (Est.) ; CYdr 0.12 (Est.; BM2 0.19, EPP 0.188) -->
        <product> <value> 0.12 </value> <property>fcs/surface/rudder-rad</property> </product>
      </sum>
    </function>

    <function name="aero/coefficient/Cl">
      <sum>
        <!-- Clbeta -0.08 (Est.; GRY -0.085, BM2 -0.13) -->
        <product> <value> -0.08 </value> <sin> <property>aero/beta-rad</property> </sin> </product>
        <!-- Clp -0.55 (Est., lifting line AR 8; BM2 -0.51) -->
        <product> <value> -0.55 </value> <property>aero/bi2vel</property> <property>velocities/p-aero-rad_sec</property> </product>
        <!-- Clr 0.14 (Est.; LL 0.14, EPP 0.15) -->
        <product> <value> 0.14 </value> <property>aero/bi2vel</property> <property>velocities/r-aero-rad_sec</property> </product>
        <!-- Clda 0.20 (Est.; BM2 0.17, LL 0.25) -->
        <product> <value> 0.20 </value> <property>fcs/surface/aileron-rad</property> </product>
        <!-- Cldr 0.008 (Est.; BM2 0.0024, EPP 0.0046) -->
        <product> <value> 0.008 </value> <property>fcs/surface/rudder-rad</property> </product>
      </sum>
    </function>

    <function name="aero/coefficient/Cm">
      <sum>
        <!-- Cm0 0.04 and Cmalpha -0.6 /rad (Est.; static margin ~12 %) -->
        <product> <property>aero/stall/attached</property>
          <sum> <value> 0.04 </value> <product> <value> -0.6 </value> <property>aero/alpha-rad</property> </product> </sum>
        </product>
        <!-- Post stall: the flat-plate normal forces (2 sin^2 a, as in the
             lift blend) of the H-tail (0.065 m2 at 0.75 m) and of the wing
             (0.45 m2, centre of pressure 0.2 c aft of the CG) about the CG,
             over S c: -(0.0488 + 0.0216) * 2 / 0.108 = -1.3 sin a |sin a|
             (Est., TXT geometry) -->
        <product> <property>aero/stall/sigma</property> <value> -1.3 </value>
          <sin> <property>aero/alpha-rad</property> </sin>
          <abs> <sin> <property>aero/alpha-rad</property> </sin> </abs>
        </product>
        <!-- Cmq -10.4 (Est.; EPP -9.0, GBS -6.8) -->
        <product> <value> -10.4 </value> <property>aero/ci2vel</property> <property>velocities/q-aero-rad_sec</property> </product>
        <!-- Cmalphadot -4.1 (Est.; GBS -3.5, EPP -5.2), faded out at low speed -->
        <product> <value> -4.1 </value> <property>aero/lowspeed-fade</property> <property>aero/ci2vel</property> <property>aero/alphadot-rad_sec</property> </product>
        <!-- Cmde -0.83 (Est.; BM2 -0.99, GBS -1.46) -->
        <product> <value> -0.83 </value> <property>fcs/surface/elevator-rad</property> </product>
      </sum>
    </function>

    <function name="aero/coefficient/Cn">
      <sum>
        <!-- Cnbeta 0.07 (Est.; BM2 0.073, GBS 0.071) -->
        <product> <value> 0.07 </value> <sin> <property>aero/beta-rad</property> </sin> </product>
        <!-- Cnp -0.05 (Est.; GBS -0.0575) -->
        <product> <value> -0.05 </value> <property>aero/bi2vel</property> <property>velocities/p-aero-rad_sec</property> </product>
        <!-- Cnr -0.09 (Est.; BM2 -0.095) -->
        <product> <value> -0.09 </value> <property>aero/bi2vel</property> <property>velocities/r-aero-rad_sec</property> </product>
        <!-- Cnda -0.01 (Est.; BM2 -0.011) -->
        <product> <value> -0.01 </value> <property>fcs/surface/aileron-rad</property> </product>
        <!-- Cndr -0.05 (Est.; BM2 -0.069, GBS -0.062) -->
        <product> <value> -0.05 </value> <property>fcs/surface/rudder-rad</property> </product>
      </sum>
    </function>

    <!-- Lift, drag and pitching moment act on the flow in the aircraft's
         x-z plane (qbarUW = rho (u^2 + w^2) / 2, the same plane alpha is
         measured in); side force, roll and yaw on the whole flow. Identical
         to qbar in cruise (cos^2 beta), but a wing in a pure crosswind,
         as in a hover with the wind abeam, makes no lift. -->
    <axis name="LIFT">
      <function name="aero/force/lift">
        <product> <property>aero/qbarUW-psf</property> <property>metrics/Sw-sqft</property> <property>aero/coefficient/CL</property> </product>
      </function>
    </axis>
    <axis name="DRAG">
      <function name="aero/force/drag">
        <product> <property>aero/qbarUW-psf</property> <property>metrics/Sw-sqft</property> <property>aero/coefficient/CD</property> </product>
      </function>
    </axis>
    <axis name="SIDE">
      <function name="aero/force/side">
        <product> <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>aero/coefficient/CY</property> </product>
      </function>
    </axis>
    <axis name="ROLL">
      <function name="aero/moment/roll">
        <product> <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/bw-ft</property> <property>aero/coefficient/Cl</property> </product>
      </function>
    </axis>
    <axis name="PITCH">
      <function name="aero/moment/pitch">
        <product> <property>aero/qbarUW-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/cbarw-ft</property> <property>aero/coefficient/Cm</property> </product>
      </function>
    </axis>
    <axis name="YAW">
      <function name="aero/moment/yaw">
        <product> <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/bw-ft</property> <property>aero/coefficient/Cn</property> </product>
      </function>
    </axis>
  </aerodynamics>

</fdm_config>

<!-- Unitree Go2, written by resources/robots/go2/build_go2_xml.py from published facts. Do not edit by hand. -->
<mujoco model="go2">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <option timestep="0.005" iterations="10" ls_iterations="20"/>
  <default>
    <joint armature="0.01" damping="0"/>
    <motor ctrllimited="true"/>
    <geom contype="0" conaffinity="1" condim="3" friction="0.4 0.005 0.0001" rgba="0.25 0.25 0.3 1"/>
    <default class="collision"/>
    <!-- thighs collide with nothing: each robot-hfield pair costs a convex narrowphase, and the calf capsule
         already covers the knee (dropping them made the hfield physics ~35% faster on the CPU) -->
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
    <default class="foot">
      <geom type="sphere" size="0.022" rgba="0.1 0.1 0.1 1"/>
    </default>
  </default>
  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <body name="base" pos="0 0 0.35">
      <freejoint name="root"/>
      <inertial pos="0.021112 0 -0.005366" mass="6.921" fullinertia="0.0244800108 0.0980769912 0.107000198 0.000121659816 0.00148480887 -3.12004728e-05"/>
      <geom name="base" class="collision" type="box" size="0.1881 0.04675 0.057"/>
      <site name="imu" pos="-0.02557 0 0.04232" size="0.01"/>
      <camera name="track" pos="0 -2.0 0.6" xyaxes="1 0 0 0 0.3 1" mode="trackcom"/>
      <body name="head" pos="0.285 0 0.01">
        <geom name="head" class="collision" type="sphere" size="0.05"/>
        <geom name="chin" class="collision" type="sphere" size="0.047" pos="0.008 0 -0.07"/>
      </body>
      <body name="FL_hip" pos="0.1934 0.0465 0">
        <inertial pos="-0.0054 0.00194 -0.000105" mass="0.678" fullinertia="0.000479999842 0.000884000492 0.000595999666 -3.0100767e-06 1.10994864e-06 -1.42003378e-06"/>
        <joint name="FL_hip_joint" axis="1 0 0" range="-1.0472 1.0472"/>
        <body name="FL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" mass="1.152" fullinertia="0.00584000338 0.00580000339 0.00103000023 8.71999512e-05 -0.000289000717 0.000808000395"/>
          <joint name="FL_thigh_joint" axis="0 1 0" range="-1.5708 3.4907"/>
          <geom name="FL_thigh" class="visual" type="capsule" size="0.02" fromto="0 0 -0.02 0 0 -0.19"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 -0.000622121 -0.141417" mass="0.241352" fullinertia="0.00146353749 0.00148999288 5.32693294e-05 2.17544991e-07 5.96681422e-06 1.22478688e-05"/>
            <joint name="FL_calf_joint" axis="0 1 0" range="-2.7227 -0.83776"/>
            <geom name="FL_calf" class="collision" type="capsule" size="0.012" fromto="0 0 -0.01 0.02 0 -0.17"/>
            <geom name="FL_foot" class="foot" pos="-0.002 0 -0.213"/>
            <site name="FL_foot" pos="-0.002 0 -0.213" size="0.022"/>
          </body>
        </body>
      </body>
      <body name="FR_hip" pos="0.1934 -0.0465 0">
        <inertial pos="-0.0054 -0.00194 -0.000105" mass="0.678" fullinertia="0.000479999842 0.000884000492 0.000595999666 3.0100767e-06 1.10994864e-06 1.42003378e-06"/>
        <joint name="FR_hip_joint" axis="1 0 0" range="-1.0472 1.0472"/>
        <body name="FR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" mass="1.152" fullinertia="0.00584000338 0.00580000339 0.00103000023 -8.71999512e-05 -0.000289000717 -0.000808000395"/>
          <joint name="FR_thigh_joint" axis="0 1 0" range="-1.5708 3.4907"/>
          <geom name="FR_thigh" class="visual" type="capsule" size="0.02" fromto="0 0 -0.02 0 0 -0.19"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 -0.000622121 -0.141417" mass="0.241352" fullinertia="0.00146353749 0.00148999288 5.32693294e-05 2.17544991e-07 5.96681422e-06 1.22478688e-05"/>
            <joint name="FR_calf_joint" axis="0 1 0" range="-2.7227 -0.83776"/>
            <geom name="FR_calf" class="collision" type="capsule" size="0.012" fromto="0 0 -0.01 0.02 0 -0.17"/>
            <geom name="FR_foot" class="foot" pos="-0.002 0 -0.213"/>
            <site name="FR_foot" pos="-0.002 0 -0.213" size="0.022"/>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.1934 0.0465 0">
        <inertial pos="0.0054 0.00194 -0.000105" mass="0.678" fullinertia="0.000479999842 0.000884000492 0.000595999666 3.0100767e-06 -1.10994864e-06 -1.42003378e-06"/>
        <joint name="RL_hip_joint" axis="1 0 0" range="-1.0472 1.0472"/>
        <body name="RL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" mass="1.152" fullinertia="0.00584000338 0.00580000339 0.00103000023 8.71999512e-05 -0.000289000717 0.000808000395"/>
          <joint name="RL_thigh_joint" axis="0 1 0" range="-0.5236 4.5379"/>
          <geom name="RL_thigh" class="visual" type="capsule" size="0.02" fromto="0 0 -0.02 0 0 -0.19"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 -0.000622121 -0.141417" mass="0.241352" fullinertia="0.00146353749 0.00148999288 5.32693294e-05 2.17544991e-07 5.96681422e-06 1.22478688e-05"/>
            <joint name="RL_calf_joint" axis="0 1 0" range="-2.7227 -0.83776"/>
            <geom name="RL_calf" class="collision" type="capsule" size="0.013" fromto="0 0 -0.01 0.02 0 -0.17"/>
            <geom name="RL_foot" class="foot" pos="-0.002 0 -0.213"/>
            <site name="RL_foot" pos="-0.002 0 -0.213" size="0.022"/>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.1934 -0.0465 0">
        <inertial pos="0.0054 -0.00194 -0.000105" mass="0.678" fullinertia="0.000479999842 0.000884000492 0.000595999666 -3.0100767e-06 -1.10994864e-06 1.42003378e-06"/>
        <joint name="RR_hip_joint" axis="1 0 0" range="-1.0472 1.0472"/>
        <body name="RR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" mass="1.152" fullinertia="0.00584000338 0.00580000339 0.00103000023 -8.71999512e-05 -0.000289000717 -0.000808000395"/>
          <joint name="RR_thigh_joint" axis="0 1 0" range="-0.5236 4.5379"/>
          <geom name="RR_thigh" class="visual" type="capsule" size="0.02" fromto="0 0 -0.02 0 0 -0.19"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 -0.000622121 -0.141417" mass="0.241352" fullinertia="0.00146353749 0.00148999288 5.32693294e-05 2.17544991e-07 5.96681422e-06 1.22478688e-05"/>
            <joint name="RR_calf_joint" axis="0 1 0" range="-2.7227 -0.83776"/>
            <geom name="RR_calf" class="collision" type="capsule" size="0.013" fromto="0 0 -0.01 0.02 0 -0.17"/>
            <geom name="RR_foot" class="foot" pos="-0.002 0 -0.213"/>
            <site name="RR_foot" pos="-0.002 0 -0.213" size="0.022"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="FL_hip" joint="FL_hip_joint" ctrlrange="-23.7 23.7"/>
    <motor name="FL_thigh" joint="FL_thigh_joint" ctrlrange="-23.7 23.7"/>
    <motor name="FL_calf" joint="FL_calf_joint" ctrlrange="-45.43 45.43"/>
    <motor name="FR_hip" joint="FR_hip_joint" ctrlrange="-23.7 23.7"/>
    <motor name="FR_thigh" joint="FR_thigh_joint" ctrlrange="-23.7 23.7"/>
    <motor name="FR_calf" joint="FR_calf_joint" ctrlrange="-45.43 45.43"/>
    <motor name="RL_hip" joint="RL_hip_joint" ctrlrange="-23.7 23.7"/>
    <motor name="RL_thigh" joint="RL_thigh_joint" ctrlrange="-23.7 23.7"/>
    <motor name="RL_calf" joint="RL_calf_joint" ctrlrange="-45.43 45.43"/>
    <motor name="RR_hip" joint="RR_hip_joint" ctrlrange="-23.7 23.7"/>
    <motor name="RR_thigh" joint="RR_thigh_joint" ctrlrange="-23.7 23.7"/>
    <motor name="RR_calf" joint="RR_calf_joint" ctrlrange="-45.43 45.43"/>
  </actuator>
  <sensor>
    <contact name="FL_foot_force" geom1="FL_foot" data="force" reduce="netforce" num="1"/>
    <contact name="FR_foot_force" geom1="FR_foot" data="force" reduce="netforce" num="1"/>
    <contact name="RL_foot_force" geom1="RL_foot" data="force" reduce="netforce" num="1"/>
    <contact name="RR_foot_force" geom1="RR_foot" data="force" reduce="netforce" num="1"/>
    <contact name="base_force" body1="base" data="force" reduce="netforce" num="1"/>
    <contact name="head_force" body1="head" data="force" reduce="netforce" num="1"/>
  </sensor>
</mujoco>

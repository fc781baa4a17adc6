"""Writes go2.xml, our Go2 MJCF, from the published facts (../shared/reference/go2_facts.md).

Run `python resources/robots/go2/build_go2_xml.py` after editing a number here; the XML is committed.
Collision is spheres and capsules only: they are MuJoCo-Warp's cheap contact pairs.
"""

from pathlib import Path

import numpy as np

LEGS = {"FL": (1, 1), "FR": (1, -1), "RL": (-1, 1), "RR": (-1, -1)}  # (front sign, left sign)
HIP_X, HIP_Y, THIGH_Y, LINK = 0.1934, 0.0465, 0.0955, 0.213
THIGH_RANGE = {1: (-1.5708, 3.4907), -1: (-0.5236, 4.5379)}
CALF_RANGE = (-2.7227, -0.83776)
TORQUE = {"hip": 23.7, "thigh": 23.7, "calf": 45.43}


def quat_to_mat(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def full_inertia(quat, diag, mirror=(1, 1, 1)):
    """Inertia tensor in the body frame, mirrored (M I M) for the other side of the robot."""
    r = quat_to_mat(np.array(quat))
    inertia = r @ np.diag(diag) @ r.T
    m = np.diag(mirror)
    i = m @ inertia @ m
    return " ".join(f"{v:.9g}" for v in (i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]))


def vec(v):
    return " ".join(f"{x:.6g}" for x in v)


def leg(name, front, left):
    hip_i = full_inertia((0.497014, 0.499245, 0.505462, 0.498237), (0.00088403, 0.000596003, 0.000479967), (front, left, 1))
    thigh_i = full_inertia((0.829533, 0.0847635, -0.0200632, 0.551623), (0.00594973, 0.00584149, 0.000878787), (1, left, 1))
    calf_i = full_inertia((0.710672, 0.00154099, -0.00450087, 0.703508), (0.0014901, 0.00146356, 5.31397e-05))
    lo, hi = THIGH_RANGE[front]
    calf_r = 0.012 if front > 0 else 0.013
    return f"""
      <body name="{name}_hip" pos="{vec((front * HIP_X, left * HIP_Y, 0))}">
        <inertial pos="{vec((-0.0054 * front, 0.00194 * left, -0.000105))}" mass="0.678" fullinertia="{hip_i}"/>
        <joint name="{name}_hip_joint" axis="1 0 0" range="-1.0472 1.0472"/>
        <body name="{name}_thigh" pos="{vec((0, left * THIGH_Y, 0))}">
          <inertial pos="{vec((-0.00374, -0.0223 * left, -0.0327))}" mass="1.152" fullinertia="{thigh_i}"/>
          <joint name="{name}_thigh_joint" axis="0 1 0" range="{lo} {hi}"/>
          <geom name="{name}_thigh" class="visual" type="capsule" size="0.02" fromto="0 0 -0.02 0 0 -0.19"/>
          <body name="{name}_calf" pos="0 0 {-LINK}">
            <inertial pos="0.00629595 -0.000622121 -0.141417" mass="0.241352" fullinertia="{calf_i}"/>
            <joint name="{name}_calf_joint" axis="0 1 0" range="{CALF_RANGE[0]} {CALF_RANGE[1]}"/>
            <geom name="{name}_calf" class="collision" type="capsule" size="{calf_r}" fromto="0 0 -0.01 0.02 0 -0.17"/>
            <geom name="{name}_foot" class="foot" pos="-0.002 0 {-LINK}"/>
            <site name="{name}_foot" pos="-0.002 0 {-LINK}" size="0.022"/>
          </body>
        </body>
      </body>"""


def actuators():
    rows = []
    for name in LEGS:
        for part in ("hip", "thigh", "calf"):
            t = TORQUE[part]
            rows.append(f'    <motor name="{name}_{part}" joint="{name}_{part}_joint" ctrlrange="{-t} {t}"/>')
    return "\n".join(rows)


def sensors():
    rows = [f'    <contact name="{n}_foot_force" geom1="{n}_foot" data="force" reduce="netforce" num="1"/>' for n in LEGS]
    rows.append('    <contact name="base_force" body1="base" data="force" reduce="netforce" num="1"/>')
    rows.append('    <contact name="head_force" body1="head" data="force" reduce="netforce" num="1"/>')
    return "\n".join(rows)


def main():
    base_i = full_inertia((-0.000543471, 0.713435, -0.00173769, 0.700719), (0.107027, 0.0980771, 0.0244531))
    legs = "".join(leg(n, f, s) for n, (f, s) in LEGS.items())
    xml = f"""<!-- Unitree Go2, written by resources/robots/go2/build_go2_xml.py from published facts. Do not edit by hand. -->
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
      <inertial pos="0.021112 0 -0.005366" mass="6.921" fullinertia="{base_i}"/>
      <geom name="base" class="collision" type="box" size="0.1881 0.04675 0.057"/>
      <site name="imu" pos="-0.02557 0 0.04232" size="0.01"/>
      <camera name="track" pos="0 -2.0 0.6" xyaxes="1 0 0 0 0.3 1" mode="trackcom"/>
      <body name="head" pos="0.285 0 0.01">
        <geom name="head" class="collision" type="sphere" size="0.05"/>
        <geom name="chin" class="collision" type="sphere" size="0.047" pos="0.008 0 -0.07"/>
      </body>{legs}
    </body>
  </worldbody>
  <actuator>
{actuators()}
  </actuator>
  <sensor>
{sensors()}
  </sensor>
</mujoco>
"""
    Path(__file__).with_name("go2.xml").write_text(xml)


if __name__ == "__main__":
    main()

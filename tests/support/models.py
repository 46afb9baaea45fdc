"""MJCF models of the Lite3 made for tests of other models: ``lite3.xml`` rewritten the way other sources write it."""

from __future__ import annotations

import re
from pathlib import Path

from hal.sim.model import LITE3_XML

SDK_JOINTS = [f"{leg}_{j}" for leg in ("FL", "FR", "HL", "HR") for j in ("HipX", "HipY", "Knee")]


def make_variant_mjcf(
    tmp_path: Path,
    *,
    name: str = "variant",
    armature: float = 0.02,
    damping: float = 0.05,
    frictionloss: float = 0.1,
    foot_radius: float = 0.024,
    foot_name: str = "toe",
) -> Path:
    """A Lite3 MJCF as a URDF converter or another project writes it: joints named ``<SDK name>_joint``, its own
    position actuators and differently named sensors, the base ``trunk`` with a free joint ``floating_base``, an
    IMU site ``imu_site``, capsule feet of ``foot_radius`` named ``<leg>_<foot_name>`` (found through the foot
    bodies), its own floor, a keyframe, no hang weld, and its own joint properties (``armature``, ``damping``,
    ``frictionloss``)."""
    text = LITE3_XML.read_text()
    text = re.sub(r"<!--.*?-->", "", text, flags=re.S)
    for joint in SDK_JOINTS:
        text = text.replace(f'<joint name="{joint}"', f'<joint name="{joint}_joint"')
    text = text.replace(
        '<joint armature="0.01" damping="0" limited="true"/>',
        f'<joint armature="{armature}" damping="{damping}" frictionloss="{frictionloss}" limited="true"/>',
    )
    # feet: horizontal capsules under another name, in the same foot bodies
    text = text.replace(
        '<geom type="sphere" size="0.022"',
        f'<geom type="capsule" size="{foot_radius} 0.01" quat="0.7071068 0.7071068 0 0"',
    )
    for leg in ("FL", "FR", "HL", "HR"):
        text = text.replace(f'name="{leg}_foot"', f'name="{leg}_{foot_name}"')
        text = text.replace(f'geom1="{leg}_foot"', f'geom1="{leg}_{foot_name}"')
    text = text.replace('name="TORSO"', 'name="trunk"').replace('body1="TORSO"', 'body1="trunk"')
    text = text.replace('<freejoint name="root"/>', '<freejoint name="floating_base"/>')
    text = text.replace('<site name="imu"', '<site name="imu_site"')
    text = re.sub(r"<equality>.*?</equality>", "", text, flags=re.S)
    actuators = "\n".join(
        f'    <position name="{j}_motor" joint="{j}_joint" kp="40" forcerange="-30 30"/>' for j in SDK_JOINTS
    )
    text = re.sub(r"<actuator>.*?</actuator>", f"<actuator>\n{actuators}\n  </actuator>", text, flags=re.S)
    text = text.replace('<gyro name="imu_gyro" site="imu"/>', '<gyro name="body_gyro" site="imu_site"/>')
    text = text.replace(
        '<accelerometer name="imu_acc" site="imu"/>', '<accelerometer name="body_acc" site="imu_site"/>'
    )
    text = text.replace(
        '<framequat name="imu_quat" objtype="site" objname="imu"/>',
        '<framequat name="body_quat" objtype="site" objname="imu_site"/>'
        + "".join(f'\n    <actuatorpos name="{j}_pos" actuator="{j}_motor"/>' for j in SDK_JOINTS[:2]),
    )
    home = " ".join(["0 0 0.3 1 0 0 0"] + ["0 -0.8 1.6"] * 4)
    text = text.replace("<worldbody>", '<worldbody>\n    <geom name="floor" type="plane" size="0 0 0.05"/>')
    text = text.replace("</mujoco>", f'  <keyframe><key name="home" qpos="{home}"/></keyframe>\n</mujoco>')
    path = tmp_path / f"{name}.xml"
    path.write_text(text)
    return path

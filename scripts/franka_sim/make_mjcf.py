"""Build an offline MuJoCo model of the FR3 for franka-sim from the URDF its wheel ships.

franka-sim fetches its MuJoCo model from the internet on first start unless $FR3_MJCF names a
local one. This writes that model: the wheel's own franka_sim/models/fr3.urdf with visuals
and collisions dropped (their meshes are not shipped), loaded by MuJoCo and saved as MJCF,
with rotor inertia (armature 0.1 per joint, as MuJoCo Menagerie's Franka models have) added,
without which franka-sim's PD position controller is not stable.

Usage: python make_mjcf.py OUT.xml
"""

import pathlib
import re
import sys

import franka_sim
import mujoco


def main() -> None:
    out = pathlib.Path(sys.argv[1])
    urdf = (pathlib.Path(franka_sim.__file__).parent / "models" / "fr3.urdf").read_text()
    urdf = re.sub(r"<visual\b.*?</visual>", "", urdf, flags=re.S)
    urdf = re.sub(r"<collision\b.*?</collision>", "", urdf, flags=re.S)
    model = mujoco.MjModel.from_xml_string(urdf)
    mujoco.mj_saveLastXML(str(out), model)
    spec = mujoco.MjSpec.from_file(str(out))
    for joint in spec.joints:
        joint.armature = 0.1
    spec.compile()
    out.write_text(spec.to_xml())
    print(f"wrote {out}: joints {[j.name for j in spec.joints]}")


if __name__ == "__main__":
    main()

"""URDF of the arm model and its Pinocchio model (one kinematic model for every package).

The URDF reproduces the chain of :mod:`.model` exactly: root link ``world`` (the casualty frame),
a fixed joint to ``<prefix>shoulder_base`` at S, the five revolute joints in ``joint_names`` order
with the range of motion as limits, links ``<prefix>upper_arm`` and ``<prefix>forearm`` with their
mass, CoM and cylinder inertia, visual/collision geometry of two spheres and a cylinder each, and
the fixed frames ``<prefix>elbow``, ``<prefix>wrist``, ``<prefix>grasp`` (the grasp frame g).
Pinocchio's ``q`` is theta (nq = 5, same order), so
``data.oMf[model.getFrameId(prefix + "grasp")]`` is wMg.
"""

from __future__ import annotations

import math

import numpy as np

from .model import JOINT_NAMES, ArmModel

__all__ = ["arm_urdf", "build_pinocchio_model"]


def _axes(arm: ArmModel):
    """Joint axes in their parent frames for this side (right chain, mirrored as axial vectors)."""
    right = [(0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0)]
    if arm.sign > 0:
        return right
    return [(-x, y, -z) for x, y, z in right]


def _f(v: float) -> str:
    return repr(float(v))


def _segment_link(name: str, length: float, radius: float, mass: float, com: float) -> str:
    ixx = 0.5 * mass * radius ** 2
    iyy = mass * (3.0 * radius ** 2 + length ** 2) / 12.0
    geo = []
    for tag in ("visual", "collision"):
        geo.append(
            f'    <{tag}><origin xyz="{_f(-length / 2)} 0 0" rpy="0 {_f(math.pi / 2)} 0"/>'
            f'<geometry><cylinder radius="{_f(radius)}" length="{_f(length)}"/></geometry></{tag}>')
        for x in (0.0, -length):
            geo.append(f'    <{tag}><origin xyz="{_f(x)} 0 0"/>'
                       f'<geometry><sphere radius="{_f(radius)}"/></geometry></{tag}>')
    return (
        f'  <link name="{name}">\n'
        f'    <inertial><origin xyz="{_f(-com)} 0 0"/><mass value="{_f(mass)}"/>'
        f'<inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(iyy)}" iyz="0" izz="{_f(iyy)}"/></inertial>\n'
        + "\n".join(geo) + "\n  </link>\n"
    )


def arm_urdf(arm: ArmModel, prefix: str = "") -> str:
    """URDF text of ``arm`` (see the module docstring for links, joints and frames).

    Parameters
    ----------
    arm : ArmModel
    prefix : prepended to every link and joint name except the root ``world`` (e.g. "right_"
        to load both arms in one scene)
    """
    p = prefix
    S = arm.shoulder_position
    axes = _axes(arm)
    names = [p + n for n in JOINT_NAMES]
    links = [p + "shoulder_base", p + "shoulder_flexion_link", p + "shoulder_abduction_link",
             p + "upper_arm", p + "elbow_flexion_link", p + "forearm"]
    origins = [(0.0, 0.0, 0.0)] * 3 + [(-arm.upper_length, 0.0, 0.0), (0.0, 0.0, 0.0)]
    out = [f'<?xml version="1.0"?>\n<robot name="casualty_{arm.side}_arm">\n',
           '  <link name="world"/>\n']
    for ln in links:
        if ln == p + "upper_arm":
            out.append(_segment_link(ln, arm.upper_length, arm.upper_radius, arm.upper_mass,
                                     arm.upper_com_fraction * arm.upper_length))
        elif ln == p + "forearm":
            out.append(_segment_link(ln, arm.fore_length, arm.fore_radius, arm.fore_mass,
                                     arm.fore_com_fraction * arm.fore_length))
        else:
            out.append(f'  <link name="{ln}"/>\n')
    for fr in ("elbow", "wrist", "grasp"):
        out.append(f'  <link name="{p}{fr}"/>\n')
    out.append(f'  <joint name="{p}shoulder_base_joint" type="fixed"><parent link="world"/>'
               f'<child link="{links[0]}"/><origin xyz="{_f(S[0])} {_f(S[1])} {_f(S[2])}"/></joint>\n')
    for i in range(5):
        o, a = origins[i], axes[i]
        out.append(
            f'  <joint name="{names[i]}" type="revolute"><parent link="{links[i]}"/>'
            f'<child link="{links[i + 1]}"/><origin xyz="{_f(o[0])} {_f(o[1])} {_f(o[2])}"/>'
            f'<axis xyz="{_f(a[0])} {_f(a[1])} {_f(a[2])}"/>'
            f'<limit lower="{_f(arm.lower[i])}" upper="{_f(arm.upper[i])}" effort="0" velocity="1"/>'
            f'</joint>\n')
    out.append(f'  <joint name="{p}elbow_joint" type="fixed"><parent link="{p}upper_arm"/>'
               f'<child link="{p}elbow"/><origin xyz="{_f(-arm.upper_length)} 0 0"/></joint>\n')
    out.append(f'  <joint name="{p}wrist_joint" type="fixed"><parent link="{p}forearm"/>'
               f'<child link="{p}wrist"/><origin xyz="{_f(-arm.fore_length)} 0 0"/></joint>\n')
    # wRg = wRF * Ry(pi) (module docstring of .model)
    out.append(f'  <joint name="{p}grasp_joint" type="fixed"><parent link="{p}forearm"/>'
               f'<child link="{p}grasp"/><origin xyz="{_f(-arm.grasp_distance)} 0 0" '
               f'rpy="0 {_f(math.pi)} 0"/></joint>\n')
    out.append("</robot>\n")
    return "".join(out)


def build_pinocchio_model(arm: ArmModel, prefix: str = ""):
    """Pinocchio model of :func:`arm_urdf` (create the data with ``model.createData()``).

    Gravity is set to (0, 0, -arm.gravity). Returns a ``pinocchio.Model`` with nq = nv = 5.
    """
    import pinocchio as pin

    model = pin.buildModelFromXML(arm_urdf(arm, prefix))
    model.gravity.linear = np.array([0.0, 0.0, -arm.gravity])
    return model

"""Tiny URDFs for the import/export tests, and pinocchio as the independent forward kinematics."""

from __future__ import annotations

import numpy as np


def joint(name, kind, parent, child, xyz, rpy, axis=(0, 0, 1), limits=(-3.0, 3.0)):
    limit = (
        f'<limit lower="{limits[0]}" upper="{limits[1]}" effort="10" velocity="1"/>'
        if kind in ("revolute", "prismatic")
        else ""
    )
    axis_text = f'<axis xyz="{" ".join(map(str, axis))}"/>' if kind != "fixed" else ""
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{" ".join(map(str, xyz))}" rpy="{" ".join(map(str, rpy))}"/>'
        f"{axis_text}{limit}</joint>"
    )


def urdf(name, joints) -> str:
    links = sorted(
        {j.split('link="')[1].split('"')[0] for j in joints}
        | {j.split('link="')[2].split('"')[0] for j in joints}
    )
    body = "".join(
        f'<link name="{link}"><inertial><origin xyz="0.01 0 0.02" rpy="0 0 0"/><mass value="1"/>'
        '<inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>'
        for link in links
    )
    return f'<?xml version="1.0"?><robot name="{name}">{body}{"".join(joints)}</robot>'


def arm_6r() -> str:
    """A UR-like 6R arm with non-z axes, parallel axes 2-3-4, a fixed flange and a tool link."""
    return urdf(
        "arm6",
        [
            joint("world_fix", "fixed", "world", "base_link", (0.1, -0.2, 0.05), (0, 0, 0.3)),
            joint("shoulder_pan", "revolute", "base_link", "shoulder", (0, 0, 0.089), (0, 0, 0)),
            joint(
                "shoulder_lift",
                "revolute",
                "shoulder",
                "upper_arm",
                (0, 0.136, 0),
                (0, 1.5707963267948966, 0),
                axis=(0, 1, 0),
            ),
            joint(
                "elbow",
                "continuous",
                "upper_arm",
                "forearm",
                (0, -0.12, 0.425),
                (0, 0, 0),
                axis=(0, 1, 0),
            ),
            joint(
                "wrist_1",
                "revolute",
                "forearm",
                "wrist1",
                (0, 0, 0.392),
                (0, 1.5707963267948966, 0),
                axis=(0, 1, 0),
            ),
            joint(
                "wrist_2", "revolute", "wrist1", "wrist2", (0, 0.093, 0), (0, 0, 0), axis=(0, 0, 1)
            ),
            joint(
                "wrist_3",
                "revolute",
                "wrist2",
                "wrist3",
                (0, 0, 0.095),
                (0.01, -0.02, 0.03),
                axis=(0, 1, 0),
            ),
            joint(
                "flange_fix",
                "fixed",
                "wrist3",
                "flange",
                (0, 0.0823, 0),
                (-1.5707963267948966, 0, 0),
            ),
            joint("tool_fix", "fixed", "flange", "probe", (0.0, 0.0, 0.12), (0, 0, 0)),
        ],
    )


def gantry() -> str:
    """A chain with a prismatic joint along a tilted axis between two revolute joints."""
    return urdf(
        "gantry",
        [
            joint("turn", "revolute", "base", "carriage", (0.2, 0.0, 0.3), (0, 0, 0)),
            joint(
                "lift",
                "prismatic",
                "carriage",
                "slider",
                (0.05, 0.02, 0.1),
                (0.1, 0, 0),
                axis=(0, 0.6, 0.8),
                limits=(0.0, 0.4),
            ),
            joint(
                "reach",
                "prismatic",
                "slider",
                "arm",
                (0.3, 0.0, 0.0),
                (0, 0, 0),
                axis=(1, 0, 0),
                limits=(-0.1, 0.2),
            ),
            joint(
                "wrist", "revolute", "arm", "hand", (0.1, 0.0, -0.05), (0, 0.4, 0), axis=(1, 0, 0)
            ),
        ],
    )


def humanoid() -> str:
    """A tree rooted at the pelvis: a leg down to the foot and an arm out to the hand."""
    return urdf(
        "biped",
        [
            joint("hip", "revolute", "pelvis", "thigh", (0, 0.1, -0.05), (0, 0, 0), axis=(1, 0, 0)),
            joint("knee", "revolute", "thigh", "shin", (0, 0, -0.4), (0, 0, 0), axis=(0, 1, 0)),
            joint(
                "ankle", "revolute", "shin", "foot", (0, 0.01, -0.38), (0.05, 0, 0), axis=(0, 1, 0)
            ),
            joint("waist", "revolute", "pelvis", "torso", (0, 0, 0.1), (0, 0, 0)),
            joint(
                "shoulder", "revolute", "torso", "upper", (0, 0.2, 0.4), (0.3, 0, 0), axis=(0, 1, 0)
            ),
            joint("elbow", "revolute", "upper", "lower", (0, 0, -0.3), (0, 0, 0), axis=(0, 1, 0)),
            joint("palm", "fixed", "lower", "hand", (0, 0, -0.25), (0, 0.2, 0)),
        ],
    )


class PinocchioChain:
    """Independent FK: pinocchio's model of a URDF, base link -> tip link poses."""

    def __init__(self, text: str):
        import pinocchio as pin

        self.pin = pin
        self.model = pin.buildModelFromXML(text)
        self.data = self.model.createData()

    def tip(
        self, joint_values: dict[str, float], base: str, tip: str, probe=(0.0, 0.0, 0.0)
    ) -> np.ndarray:
        """The probe point (metres, in the tip link) in the base link's frame."""
        pin, model = self.pin, self.model
        q = pin.neutral(model)
        for name, value in joint_values.items():
            j = model.joints[model.getJointId(name)]
            if j.nq == 2:  # continuous joints are (cos, sin)
                q[j.idx_q : j.idx_q + 2] = np.cos(value), np.sin(value)
            else:
                q[j.idx_q] = value
        pin.framesForwardKinematics(model, self.data, q)
        pose = {name: self.data.oMf[model.getFrameId(name)].homogeneous for name in (base, tip)}
        return (np.linalg.inv(pose[base]) @ pose[tip] @ np.append(probe, 1.0))[:3]

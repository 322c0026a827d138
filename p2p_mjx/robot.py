"""RobotSpec: the one place for AzureLoong facts (names -> indices, default pose, PD table, limits).

Kinematics, inertias and foot boxes live in robot_xml/azureloong.xml (generated from the data sheet);
actuator facts and the default pose are the data sheet's numbers, repeated here once.

Joint order is MuJoCo's qpos order (depth first: left leg hip roll..ankle roll, then right leg),
and it is the order of actions, observations and the exported policy. The reference code orders
joints breadth-first (l/r interleaved); `JOINT_ORDER_REFERENCE` keeps that order for conversions.
"""
from __future__ import annotations

import dataclasses
import functools
import pathlib

import mujoco
import numpy as np

from p2p_mjx import xml_dir

ROBOT_NAME = "azureloong"
NOMINAL_BASE_HEIGHT = 1.11
ANKLE_HEIGHT_ABOVE_SOLE = 0.07
FEET_DEFAULT_POS_IN_BASE = np.array([[-0.04, 0.0945, -1.04], [-0.04, -0.0945, -1.04]])  # left, right

# joint kind -> (kp, kd, effort limit N*m, velocity limit rad/s), the data sheet's actuator table
ACTUATORS = {
    "hip_roll": (400.0, 1.0, 320.0, 20.94),
    "hip_yaw": (300.0, 1.0, 160.0, 19.63),
    "hip_pitch": (400.0, 1.0, 396.0, 19.16),
    "knee_pitch": (400.0, 2.0, 396.0, 19.16),
    "ankle_pitch": (200.0, 0.5, 58.5, 48.8),
    "ankle_roll": (200.0, 0.5, 58.5, 48.8),
}
DEFAULT_JOINT_POS = {"hip_roll": 0.0, "hip_yaw": 0.0, "hip_pitch": 0.2151, "knee_pitch": -0.5403,
                     "ankle_pitch": 0.3252, "ankle_roll": 0.0}
JOINT_ORDER_REFERENCE = (
    "J_hip_l_roll", "J_hip_r_roll", "J_hip_l_yaw", "J_hip_r_yaw", "J_hip_l_pitch", "J_hip_r_pitch",
    "J_knee_l_pitch", "J_knee_r_pitch", "J_ankle_l_pitch", "J_ankle_r_pitch", "J_ankle_l_roll",
    "J_ankle_r_roll")
# bodies whose contact with the ground would be a fall (none of them has a collision geom; see
# RobotSpec.fall_body_ids and REFERENCE.md §8)
FALL_BODIES = ("base_link", "Link_waist_pitch", "Link_hip_l_pitch", "Link_hip_r_pitch",
               "Link_knee_l_pitch", "Link_knee_r_pitch")


def joint_kind(name: str) -> str:
    """'J_hip_l_roll' -> 'hip_roll'."""
    return name.replace("J_", "").replace("_l_", "_").replace("_r_", "_")


@dataclasses.dataclass(frozen=True)
class RobotSpec:
    xml_path: pathlib.Path
    joint_names: tuple[str, ...]
    default_qpos: np.ndarray  # (12,) joint angles of the default pose
    kp: np.ndarray
    kd: np.ndarray
    effort_limit: np.ndarray
    velocity_limit: np.ndarray
    base_body_id: int
    foot_body_ids: np.ndarray  # (2,) ankle-roll bodies, left then right
    hip_yaw_body_ids: np.ndarray  # (2,) the virtual leg starts at the hip-yaw joint (= body origin)
    foot_geom_ids: np.ndarray  # (2,)
    floor_geom_id: int
    fall_body_ids: np.ndarray
    imu_site_id: int
    total_mass: float

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def index(self, name: str) -> int:
        return self.joint_names.index(name)

    def indices(self, kind: str) -> np.ndarray:
        """Joint indices (left, right) of a joint kind such as 'ankle_pitch'."""
        return np.array([i for i, n in enumerate(self.joint_names) if joint_kind(n) == kind])

    @property
    def obs_noise_joint_factor(self) -> np.ndarray:
        """x3 on the ankles (REFERENCE.md §6)."""
        f = np.ones(self.num_joints)
        f[np.concatenate([self.indices("ankle_pitch"), self.indices("ankle_roll")])] = 3.0
        return f

    def swing_prior_matrix(self, amp: float) -> np.ndarray:
        """gait.swing_prior_matrix for this robot's hip-pitch, knee and ankle-pitch joints."""
        from p2p_mjx import gait
        return gait.swing_prior_matrix(self.indices("hip_pitch"), self.indices("knee_pitch"),
                                       self.indices("ankle_pitch"), self.num_joints, amp)

    def default_qpos_full(self) -> np.ndarray:
        """Full qpos (19,) at the default pose with the base at the nominal height."""
        return np.concatenate([[0.0, 0.0, NOMINAL_BASE_HEIGHT, 1.0, 0.0, 0.0, 0.0], self.default_qpos])


def load_model(scene: str = "scene_flat.xml") -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(xml_dir() / scene))


@functools.lru_cache(maxsize=None)
def robot_spec(scene: str = "scene_flat.xml") -> RobotSpec:
    m = load_model(scene)
    names = tuple(m.joint(j).name for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE)
    if len(names) != 12 or m.nq != 19 or m.nu != 12:
        raise ValueError(f"{scene}: expected a floating base with 12 hinge joints and 12 motors, got "
                         f"nq={m.nq}, hinges={len(names)}, nu={m.nu}")
    for j, n in enumerate(names):  # qpos/ctrl follow the hinge order; the exporter relies on it
        if m.jnt_qposadr[m.joint(n).id] != 7 + j or m.actuator(j).trnid[0] != m.joint(n).id:
            raise ValueError(f"{scene}: joint/actuator order of {n} differs from the qpos order")
    tab = np.array([ACTUATORS[joint_kind(n)] for n in names])
    bid = lambda n: m.body(n).id  # noqa: E731
    return RobotSpec(
        xml_path=xml_dir() / scene,
        joint_names=names,
        default_qpos=np.array([DEFAULT_JOINT_POS[joint_kind(n)] for n in names]),
        kp=tab[:, 0], kd=tab[:, 1], effort_limit=tab[:, 2], velocity_limit=tab[:, 3],
        base_body_id=bid("base_link"),
        foot_body_ids=np.array([bid("Link_ankle_l_roll"), bid("Link_ankle_r_roll")]),
        hip_yaw_body_ids=np.array([bid("Link_hip_l_yaw"), bid("Link_hip_r_yaw")]),
        foot_geom_ids=np.array([m.geom("left_foot").id, m.geom("right_foot").id]),
        floor_geom_id=m.geom("floor").id,
        fall_body_ids=np.array([bid(n) for n in FALL_BODIES]),
        imu_site_id=m.site("imu").id,
        total_mass=float(m.body_mass.sum()),
    )


# friction-cone names of EnvConfig.cone / `bench contact` <-> MuJoCo's enum
CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}


def cone_name(m) -> str:
    return "elliptic" if int(m.opt.cone) == int(mujoco.mjtCone.mjCONE_ELLIPTIC) else "pyramidal"


def hold_pd(spec: RobotSpec, q, dq, kp_scale: float = 3.0) -> np.ndarray:
    """Joint torques holding the default pose: the data sheet's PD with kp x kp_scale (x 3 is the
    smallest integer scale that can hold the robot up; see tests/test_model.py), clipped to effort."""
    return np.clip(kp_scale * spec.kp * (spec.default_qpos - q) - spec.kd * dq, -spec.effort_limit, spec.effort_limit)

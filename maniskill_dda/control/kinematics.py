"""Forward kinematics of the Panda TCP on the pinocchio model that mplib carries."""

from __future__ import annotations

import numpy as np

from maniskill_dda.geometry import matrix_to_quat, pose_to_matrix

_FK_MODEL: tuple | None = None


def link_pose(model, link: int, q: np.ndarray) -> np.ndarray:
    """Pose [x, y, z, qw, qx, qy, qz] of link index `link` in the model's base frame for joints q.

    `model` is an mplib pinocchio model; its forward-kinematics state is overwritten.
    """
    model.compute_forward_kinematics(np.asarray(q, dtype=np.float64))
    return model.get_link_pose(link)


def tcp_poses(qpos: np.ndarray, root_pose: np.ndarray) -> np.ndarray:
    """World TCP poses (M, 7) [xyz, wxyz] of the Panda for joints (M, 9) and root poses (M, 7).

    Forward kinematics of ManiSkill's Panda URDF (pinocchio, through mplib) to `panda_hand_tcp`.
    """
    global _FK_MODEL
    if _FK_MODEL is None:
        import mplib
        from mani_skill.agents.robots.panda import Panda

        model = mplib.pymp.kinematics.pinocchio.PinocchioModel(Panda.urdf_path, verbose=False)
        _FK_MODEL = (model, model.get_link_names().index("panda_hand_tcp"))
    model, link = _FK_MODEL
    local = np.empty((len(qpos), 7))
    for i, q in enumerate(np.asarray(qpos, dtype=np.float64)):
        local[i] = link_pose(model, link, q[:9])
    root_pose = np.asarray(root_pose, dtype=np.float64)
    world = pose_to_matrix(root_pose[:, :3], root_pose[:, 3:7]) @ pose_to_matrix(local[:, :3], local[:, 3:])
    return np.concatenate([world[:, :3, 3], matrix_to_quat(world[:, :3, :3])], axis=1)

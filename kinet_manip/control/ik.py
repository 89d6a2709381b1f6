"""Differential IK for an arm's grip site with mink (gripper pointing straight down)."""

from __future__ import annotations

import mink
import numpy as np

# Grip-site frame with its z axis pointing down at the table; x along world +x.
DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
SOLVER = "quadprog"


class ArmIK:
    """mink IK over the arm's joints only (fingers and any other joints are held still).

    A position task on the grip site, an orientation task keeping the gripper vertical, a weak
    posture task that keeps the elbow where the home pose has it, and joint-range limits.
    `model` may hold the arm alone (sim.scene.ArmModel): `scene_qpos` then gives the address of each
    of its joint positions in the scene's qpos, which is what `reset` takes.
    """

    def __init__(
        self,
        model,
        site: str,
        arm_qpos_idx: np.ndarray,
        arm_dof_idx: np.ndarray,
        scene_qpos: np.ndarray | None = None,
        damping: float = 1e-3,
        position_cost: float = 1.0,
        orientation_cost: float = 0.5,
        posture_cost: float = 1e-3,
    ) -> None:
        self.model = model
        self.site = site
        self.arm_qpos_idx = np.asarray(arm_qpos_idx)
        self._scene_qpos = None if scene_qpos is None else np.asarray(scene_qpos)
        self.configuration = mink.Configuration(model)
        self.frame_task = mink.FrameTask(
            site, "site", position_cost=position_cost, orientation_cost=orientation_cost, lm_damping=1e-6
        )
        self.posture_task = mink.PostureTask(model, cost=posture_cost)
        self.limits = [mink.ConfigurationLimit(model)]
        self.damping = damping
        limited = np.flatnonzero(model.jnt_limited & (model.jnt_type >= 2))  # slide and hinge joints
        self._limited_qpos = model.jnt_qposadr[limited]
        self._range = model.jnt_range[limited]
        self._frozen = np.ones(model.nv, dtype=bool)
        self._frozen[np.asarray(arm_dof_idx)] = False

    def _model_qpos(self, qpos_scene: np.ndarray) -> np.ndarray:
        """`qpos_scene` (the scene's layout) as this model's qpos."""
        q = np.asarray(qpos_scene, dtype=float)
        return q.copy() if self._scene_qpos is None else q[self._scene_qpos]

    def reset(self, qpos_full: np.ndarray, posture: np.ndarray | None = None) -> None:
        """Start from the scene's configuration `qpos_full`; `posture` (the same layout) is the posture target."""
        q = self._model_qpos(qpos_full)
        # Closed fingers press a hair past their range; mink's limit check would warn every step.
        q[self._limited_qpos] = np.clip(q[self._limited_qpos], self._range[:, 0], self._range[:, 1])
        self.configuration.update(q)
        self.posture_task.set_target(self._model_qpos(qpos_full if posture is None else posture))

    @property
    def arm_q(self) -> np.ndarray:
        return self.configuration.q[self.arm_qpos_idx].copy()

    def site_position(self) -> np.ndarray:
        return self.configuration.get_transform_frame_to_world(self.site, "site").translation()

    def step(self, position: np.ndarray, dt: float, rotation: np.ndarray = DOWN) -> np.ndarray:
        """One IK iteration toward the pose; returns the new arm joint vector."""
        target = mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(rotation), np.asarray(position, float))
        self.frame_task.set_target(target)
        velocity = mink.solve_ik(
            self.configuration, [self.frame_task, self.posture_task], dt, SOLVER, self.damping, limits=self.limits
        )
        velocity[self._frozen] = 0.0
        self.configuration.integrate_inplace(velocity, dt)
        return self.arm_q

    def solve(
        self,
        position: np.ndarray,
        rotation: np.ndarray = DOWN,
        iterations: int = 200,
        tol: float = 1e-4,
        dt: float = 0.05,
    ) -> float:
        """Iterate (at most `iterations` times) until the grip site is within `tol` (m) of
        `position`; returns that distance."""
        position = np.asarray(position, dtype=float)
        for _ in range(iterations):
            self.step(position, dt, rotation)
            err = float(np.linalg.norm(self.site_position() - position))
            if err <= tol:
                break
        return err

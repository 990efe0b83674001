"""What both physics backends do the same way, written once for numpy and JAX arrays (``xp``)."""
from __future__ import annotations

import numpy as np

from skinjax.model import ModelMeta
from skinjax.model.build import HUMAN_PARK_POS
from skinjax.rollout import HumanCmd, TickSensors, joint_torque

PARK_QPOS = tuple(HUMAN_PARK_POS) + (1.0, 0.0, 0.0, 0.0)  # free-joint pose of the parked body part


def longest_first(v_max_m_s, n: int) -> np.ndarray:
    """Row order longest first (task length ~ 1 / TCP speed): the slowest rollouts start at once and
    the short ones fill the slots at the end, so the last slots drain quickly (LPT scheduling)."""
    v = np.asarray(v_max_m_s, np.float64).reshape(-1)
    return np.argsort(-1.0 / np.maximum(np.broadcast_to(v, (n,)), 1e-6), kind="stable")


def reduce_sensors(sensordata, meta: ModelMeta, dt_phys_s: float, contact_threshold_n: float, xp=np,
                   qfrc_constraint=None) -> TickSensors:
    """Per-substep sensor rows (..., nstep, nsensor) of one tick -> ``TickSensors`` (...).

    ``qfrc_constraint`` (..., nv): the constraint force of the tick's last substep, given on a robot
    sensed by its joint torques (``sensing_torques``), which become ``tau_ext_nm``; None otherwise."""
    pads = sensordata[..., meta.pad_touch_sensor_adr]
    force = sensordata[..., meta.human_touch_sensor_adr]
    spring = sensordata[..., meta.spring_sensor_adr]
    touching = force > contact_threshold_n
    onset = xp.where(xp.any(touching, axis=-1), xp.argmax(touching, axis=-1) + 1, sensordata.shape[-2])
    return TickSensors(
        pad_force_max_n=pads.max(axis=-2), contact_force_max_n=force.max(axis=-1),
        contact_impulse_ns=force.sum(axis=-1) * dt_phys_s,
        spring_deflection_max_m=xp.maximum(spring.max(axis=-1), 0.0), contact_onset_s=onset * dt_phys_s,
        human_pos_m=sensordata[..., -1, meta.human_pos_sensor_adr:meta.human_pos_sensor_adr + 3],
        tau_ext_nm=None if qfrc_constraint is None else joint_torque.external_torque_nm(qfrc_constraint,
                                                                                         meta.joint_dof_adr),
    )


def sensing_torques(meta: ModelMeta) -> bool:
    """The robot detects contacts by its external joint torques (no skin, docs/method.md §15.3)."""
    return meta.description.sensing == "joint_torque"


def apply_human(qpos, qvel, cmd, pose, meta: ModelMeta, xp=np):
    """Spawn (at ``pose``, at rest) or park the body part where ``cmd`` says; the spring relaxed.

    qpos (..., nq), qvel (..., nv), cmd (...) ``HumanCmd``, pose (..., 7). Returns (qpos, qvel).
    """
    a, v = meta.human_qpos_adr, meta.human_dof_adr
    cmd = xp.asarray(cmd)[..., None]
    pose = xp.where(cmd == HumanCmd.SPAWN, xp.asarray(pose).astype(qpos.dtype), xp.asarray(PARK_QPOS, qpos.dtype))
    placed = xp.concatenate([qpos[..., :a], pose, qpos[..., a + 7:]], axis=-1)
    placed = xp.where(xp.arange(qpos.shape[-1]) == meta.spring_qpos_adr, 0.0, placed)
    dof = xp.arange(qvel.shape[-1])
    at_rest = ((dof >= v) & (dof < v + 6)) | (dof == meta.spring_dof_adr)
    change = cmd != HumanCmd.NONE
    return xp.where(change, placed, qpos), xp.where(change & at_rest, 0.0, qvel)


class EngineStalled(RuntimeError):
    """A slot engine had rows left and none finished for longer than any rollout can last: a bug in
    the engine (every rollout ends by its time limit), raised with the rows it left unfinished."""

    def __init__(self, rows, ticks: int):
        self.rows = np.asarray(rows, np.int64)
        shown = ", ".join(map(str, self.rows[:10])) + (" ..." if self.rows.size > 10 else "")
        super().__init__(f"the slot engine made no progress for {ticks} ticks; {self.rows.size} rows not finished: "
                         f"{shown}")


class ProgressGuard:
    """Ticks run since a row last finished. A slot engine that runs longer than ``n_ticks`` (the time
    limit, after which every rollout is done) plus ``slack_ticks`` with rows left and none finishing
    is stuck: ``update`` raises ``EngineStalled`` instead of letting it spin."""

    def __init__(self, n_ticks: int, slack_ticks: int = 1):
        self.limit, self.done, self.since = n_ticks + slack_ticks, -1, 0

    def update(self, n_done: int, ticks: int, unfinished) -> None:
        """After ``ticks`` more ticks with ``n_done`` rows finished; ``unfinished()`` names the rest."""
        if n_done > self.done:
            self.done, self.since = n_done, 0
            return
        self.since += ticks
        if self.since > self.limit:
            raise EngineStalled(unfinished(), self.since)

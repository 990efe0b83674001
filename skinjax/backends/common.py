"""What both physics backends do the same way, written once for numpy and JAX arrays (``xp``)."""
from __future__ import annotations

import copy
import dataclasses

import numpy as np

from skinjax.backends.scheduler import EngineStalled, ProgressGuard  # noqa: F401 (re-exported)
from skinjax.model import ModelMeta
from skinjax.model.build import HUMAN_PARK_POS
from skinjax.rollout import HumanCmd, TickSensors, joint_torque
from skinjax.rollout.detection import SENSINGS

PARK_QPOS = tuple(HUMAN_PARK_POS) + (1.0, 0.0, 0.0, 0.0)  # free-joint pose of the parked body part


class ContactFreeStepError(RuntimeError):
    """A slot was about to step the contact-free model with its body part present: a contact could
    be missed. Both adaptive engines check every contact-free slot's body part before every tick
    (docs/method.md §12.1)."""


def contact_free_model(m, substeps: int, coarse_substeps: int):
    """A copy of ``m`` for MJX's phases without a body part, at the tick over ``coarse_substeps``:
    one pad-body-part pair of the model's (the only contacts it has, docs/method.md §1) stays, every
    other geom collides with nothing (joint limits stay). One pair, not none: MJX's touch sensors
    need a contact to exist (3.17 fails on none); it can never touch, as the body part is parked
    whenever this model steps (the engine checks it every tick)."""
    mc = copy.copy(m)
    ct, ca, body = (np.asarray(x).copy() for x in (m.geom_contype, m.geom_conaffinity, m.geom_bodyid))
    i, j = np.triu_indices(m.ngeom, 1)
    may = (((ct[i] & ca[j]) | (ct[j] & ca[i])) != 0) & (body[i] != body[j])
    if not may.any():  # a model whose body part can touch nothing: no contact phase to skip
        from skinjax.errors import InputError

        raise InputError("stepping", "adaptive needs a model with a pad-body-part collision pair; this one has none")
    keep = np.zeros(m.ngeom, bool)
    keep[[i[may][0], j[may][0]]] = True
    mc.geom_contype[:] = np.where(keep, ct, 0)
    mc.geom_conaffinity[:] = np.where(keep, ca, 0)
    mc.opt.timestep = m.opt.timestep * substeps / coarse_substeps
    return mc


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
    """The robot's detection stage reads its external joint torques (no skin, docs/method.md §15.3):
    its ``rollout.detection.Sensing``'s ``joint_torques``, chosen by the robot description."""
    return SENSINGS[meta.description.sensing].joint_torques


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


def options_of(cls, opts, kw: dict):
    """A backend's options: ``opts`` (an instance of ``cls``, checked when it was made) or, without
    it, ``cls(**kw)``; keywords given beside ``opts`` replace its fields (and are checked)."""
    if opts is None:
        return cls(**kw)
    return dataclasses.replace(opts, **kw) if kw else opts

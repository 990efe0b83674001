"""Stage: contact bookkeeping — first contact, the pad hit, when the contact ends (docs/method.md §3)."""
from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from skinjax.rollout.types import ContactState, TickSensors

if TYPE_CHECKING:
    from skinjax.system import System


class Inputs(NamedTuple):
    sensors: TickSensors
    live: jax.Array  # () bool, the body part is present (spawned and not withdrawn)
    t_prev_s: jax.Array  # () start of this tick
    t_s: jax.Array  # () end of this tick


class Events(NamedTuple):
    in_contact: jax.Array  # () bool, touching during this tick
    new: jax.Array  # () bool, the first contact began during this tick


def init() -> ContactState:
    nan = jnp.asarray(jnp.nan, jnp.float32)
    no = jnp.asarray(False)
    return ContactState(had_contact=no, ended=no, end_t_s=nan, first_t_s=nan, pad=jnp.asarray(-1, jnp.int32))


def update(cs: ContactState, inp: Inputs, params: None, system: System) -> tuple[ContactState, Events]:
    sens = inp.sensors
    in_contact = inp.live & (sens.contact_force_max_n > system.cfg.contact_threshold_n)
    new = in_contact & ~cs.had_contact
    had = cs.had_contact | new
    ends_now = had & ~in_contact & ~cs.ended
    return ContactState(
        had_contact=had,
        ended=cs.ended | ends_now,
        end_t_s=jnp.where(ends_now, inp.t_s, cs.end_t_s),
        first_t_s=jnp.where(new, inp.t_prev_s + sens.contact_onset_s, cs.first_t_s),
        pad=jnp.where(new, jnp.argmax(sens.pad_force_max_n).astype(jnp.int32), cs.pad),
    ), Events(in_contact=in_contact, new=new)

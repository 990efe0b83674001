"""Contact types (docs/method.md §3): the one place that says what a type does to the body part's
model fields and which ISO/TS 15066 limit of a body region (docs/method.md §8) it is judged against.

Both backends take the body part's mass and inertia from ``body_fields``; ``params`` takes a
region's limit from ``Contact.limit_n``. To add a type: append a ``ContactType`` member (ids are
stored in results: never renumber) and its ``Contact`` to ``CONTACTS``; the ``contact_type`` column,
the backends and the region limits follow.
"""
from __future__ import annotations

import dataclasses
import enum

import numpy as np

from skinjax import defaults as D, model
from skinjax.errors import InputError
from skinjax.model.build import HUMAN_INERTIA_KG_M2


class ContactType(enum.IntEnum):
    """How the body part meets the robot (docs/method.md §3); ``CONTACTS`` says what each does."""

    TRANSIENT = 0  # a free body part: it recoils
    QUASI_STATIC = 1  # backed by a fixed support: clamping (ISO/TS 15066), the paper's static obstacle


@dataclasses.dataclass(frozen=True)
class Contact:
    """One contact type.

    Attributes:
      id: its ``ContactType`` (the int in ``HumanParams.contact_type``).
      doc: what it is, one line (``skinjax params``).
      body_mass_kg: mass of the body part's free body, kg; None: the row's own m_H (``human_mass_kg``).
      body_inertia_kg_m2: that body's inertia about each axis, kg m^2.
      limit: the ``iso.BodyRegion`` attribute (N) a row of this type with a ``region`` is judged,
        and its ISO policies plan, against.
    """

    id: ContactType
    doc: str
    body_mass_kg: float | None
    body_inertia_kg_m2: float
    limit: str

    @property
    def name(self) -> str:
        return self.id.name.lower()

    def limit_n(self, region) -> float:
        """This type's ISO/TS 15066 limit (N) of ``region`` (an ``iso.BodyRegion``)."""
        return float(getattr(region, self.limit))


CONTACTS: dict[ContactType, Contact] = {c.id: c for c in (
    Contact(ContactType.TRANSIENT, "a free body part of mass m_H behind its tissue spring: it recoils",
            None, HUMAN_INERTIA_KG_M2, "transient_force_limit_n"),
    # 1e7 kg, 1e5 kg m^2: a recoil of 50 um under 1 kN for 1 s (defaults.SUPPORT_MASS_KG)
    Contact(ContactType.QUASI_STATIC, "backed by a fixed support: clamping (ISO/TS 15066), the paper's static "
            "obstacle; judged against the quasi-static limit", D.SUPPORT_MASS_KG, D.SUPPORT_INERTIA_KG_M2,
            "quasi_static_force_n"),
)}
assert list(CONTACTS) == list(ContactType), "one Contact per ContactType, in id order"
CONTACT_TYPES = tuple(c.name for c in CONTACTS.values())


def get(contact_type: str | int) -> Contact:
    """The ``Contact`` of a name (``"transient"``) or id; an unknown one raises ``InputError``."""
    if isinstance(contact_type, (int, np.integer)) and not isinstance(contact_type, bool):
        if int(contact_type) in CONTACTS:
            return CONTACTS[ContactType(int(contact_type))]
    elif isinstance(contact_type, str) and contact_type.lower() in CONTACT_TYPES:
        return CONTACTS[ContactType[contact_type.upper()]]
    raise InputError("contact_type", f"unknown {contact_type!r}; choose one of {', '.join(CONTACT_TYPES)}")


def body_fields(mass_kg, contact_type, xp=np):
    """Mass (kg) and inertia about each axis (kg m^2) the body part's free body gets: (mass_kg,
    contact_type) broadcast, contact_type an int ``ContactType`` (traced per rollout under ``xp=jnp``)."""
    entries = list(CONTACTS.values())
    ct = xp.asarray(contact_type).astype(np.int32)  # an int id; a bool indexes as 0 or 1, never as a mask
    own = xp.asarray([c.body_mass_kg is None for c in entries])[ct]
    fixed = xp.asarray([0.0 if c.body_mass_kg is None else c.body_mass_kg for c in entries])[ct]
    return xp.where(own, mass_kg, fixed), xp.asarray([c.body_inertia_kg_m2 for c in entries])[ct]


def set_human(m, meta, human_mass_kg, stiffness_n_m, pad_stiffness_n_m,
              contact_type=0) -> None:
    """Write the body part's mass and inertia as its contact type gives them (``contacts.body_fields``,
    int ``ContactType``: its own, or a support's) and the series tissue + pad spring into ``m`` (in place)."""
    mass, inertia = body_fields(human_mass_kg, int(contact_type))
    m.body_mass[meta.human_body_id] = mass
    m.body_inertia[meta.human_body_id] = inertia
    m.jnt_stiffness[meta.spring_joint_id] = model.series_stiffness(stiffness_n_m, pad_stiffness_n_m)

"""The contact-type registry (docs/method.md §3), ISO/TS 15066 regions applied once (§8), and a
sweep's frame validated and its model compiled once. No rollouts."""
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from skinjax import contacts, defaults as D, iso, params as P
from skinjax.contacts import CONTACT_TYPES, ContactType
from skinjax.errors import InputError
from skinjax.model.build import HUMAN_INERTIA_KG_M2
from skinjax.sweeps import spec as S

ROOT = pathlib.Path(__file__).resolve().parents[1]
MASS_KG = 3.3  # not the MJCF's 5.6 kg, so a field left at the model's value shows


def test_the_registry_is_the_enum_and_what_rollout_types_exports():
    from skinjax.rollout import types

    assert types.ContactType is ContactType and types.CONTACT_TYPES == CONTACT_TYPES
    assert [int(c) for c in ContactType] == [0, 1] and CONTACT_TYPES == ("transient", "quasi_static")
    for c in ContactType:
        assert contacts.get(c.name.lower()) is contacts.get(int(c)) is contacts.CONTACTS[c]
    with pytest.raises(InputError) as e:
        contacts.get("glancing")
    assert e.value.field == "contact_type"


def _params():
    return P.to_params(P.grid(contact_type=list(CONTACT_TYPES), human_mass_kg=MASS_KG, scenario="-x:hand"))


def _expected(c: contacts.Contact) -> tuple[float, float]:
    return (MASS_KG if c.body_mass_kg is None else c.body_mass_kg), c.body_inertia_kg_m2


def test_each_type_gives_the_body_the_registry_says_in_both_backends(model):
    """The registry's fields (numpy and a traced jnp contact type) are those the MJX batched model
    and the C backend's ``set_human`` write into the body part's free body."""
    import copy

    from skinjax._mjx import mjx
    from skinjax.backends.mjx import batched_model
    from skinjax.contacts import set_human

    m, meta = model
    prm = _params()
    assert prm.human.contact_type.tolist() == [int(c) for c in ContactType]
    want = np.array([_expected(contacts.CONTACTS[c]) for c in ContactType])
    np.testing.assert_allclose(np.stack(contacts.body_fields(prm.human.mass_kg, prm.human.contact_type), 1), want,
                               rtol=1e-6)
    traced = jax.jit(lambda mass, ct: contacts.body_fields(mass, ct, xp=jnp))(prm.human.mass_kg, prm.human.contact_type)
    np.testing.assert_allclose(np.stack(traced, 1), want, rtol=1e-6)
    # what the transient body is: the row's m_H and the MJCF's own inertia; the support's: fixed
    assert contacts.CONTACTS[ContactType.TRANSIENT].body_inertia_kg_m2 == HUMAN_INERTIA_KG_M2
    assert _expected(contacts.CONTACTS[ContactType.QUASI_STATIC]) == (D.SUPPORT_MASS_KG, D.SUPPORT_INERTIA_KG_M2)

    mxb, _ = batched_model(mjx().put_model(m), meta, jax.tree_util.tree_map(jnp.asarray, prm))
    h = meta.human_body_id
    np.testing.assert_allclose(np.asarray(mxb.body_mass)[:, h], want[:, 0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(mxb.body_inertia)[:, h], np.repeat(want[:, 1:], 3, axis=1), rtol=1e-6)
    for i in range(len(ContactType)):
        mc = copy.copy(m)
        set_human(mc, meta, float(prm.human.mass_kg[i]), 75e3, 1e6, int(prm.human.contact_type[i]))
        np.testing.assert_allclose(mc.body_mass[h], want[i, 0], rtol=1e-6)
        np.testing.assert_allclose(mc.body_inertia[h], [want[i, 1]] * 3, rtol=1e-6)


def test_each_type_is_judged_against_its_annex_a_limit_in_every_region():
    table = iso.body_region_table().set_index("region")
    column = {"transient_force_limit_n": "f_transient_n", "quasi_static_force_n": "f_quasi_static_n"}
    for name, r in iso.BODY_REGIONS.items():
        for c in contacts.CONTACTS.values():
            lim = c.limit_n(r)
            assert lim == table.loc[name, column[c.limit]]
            row = P.grid(region=name, contact_type=c.name)
            if lim <= 0:  # the face and skull: no transient contact, one error naming the region
                with pytest.raises(InputError) as e:
                    P.table(row)
                assert e.value.field == "region" and "quasi_static" in e.value.reason
                continue
            t = P.table(row).iloc[0]
            assert t.region_force_limit_n == t.force_limit_n == lim
            assert (t.stiffness_n_m, t.human_mass_kg) == (r.stiffness_n_m, r.mass_kg)


def test_simulate_and_a_sweep_spec_set_the_same_region_columns():
    """``skinjax simulate`` (``params.table``) and a sweep spec apply a region the one way: k, m_H
    and the contact type's limit together, over a m_H the row gave (docs/method.md §8)."""
    regions = ["hand_fingers", "chest", "neck", "face"]
    sp = S.parse(f"""
[axes]
region = {regions}
contact_type = ["quasi_static"]
v_max_m_s = [0.5, 1.0]
[fixed]
human_mass_kg = 7.0
""")
    keys = ["region", "contact_type", "v_max_m_s"]
    sim = P.table(P.grid(region=regions, contact_type="quasi_static", v_max_m_s=[0.5, 1.0], human_mass_kg=7.0))
    a = sp.frame.set_index(keys).sort_index()
    b = sim.set_index(keys).sort_index()
    pd.testing.assert_frame_equal(a[list(P.REGION_SET)], b[list(P.REGION_SET)])
    assert set(a.human_mass_kg) == {iso.body_region(n).mass_kg for n in regions}  # not the 7 kg given
    both = P.table(P.grid(region=["hand_fingers", "chest"], contact_type=list(CONTACT_TYPES)))
    sweep = S.parse('[axes]\nregion = ["hand_fingers", "chest"]\ncontact_type = "all"\n').frame
    keys = ["region", "contact_type"]
    pd.testing.assert_frame_equal(sweep.set_index(keys).sort_index()[list(P.REGION_SET)],
                                  both.set_index(keys).sort_index()[list(P.REGION_SET)])


def test_a_spec_carries_its_validated_params_and_a_chunk_is_their_slice():
    sp = S.parse("""
reps = 2
[axes]
policy = "all"
scenario = ["+y:hand", "-x:lower"]
region = ["hand_fingers", "lower_arm_wrist"]
contact_type = "all"
""")
    full = P.to_params(sp.frame)
    for a, b in zip(jax.tree_util.tree_leaves(sp.params), jax.tree_util.tree_leaves(full)):
        np.testing.assert_array_equal(a, b)
    v = sp.validated
    assert v.params is sp.params and v.frame is sp.frame and len(v) == len(sp.frame) == 64
    part = v.rows(10, 27)
    alone = P.validate(sp.frame.iloc[10:27])
    pd.testing.assert_frame_equal(part.frame.reset_index(drop=True), alone.frame)
    for a, b in zip(jax.tree_util.tree_leaves(part.params), jax.tree_util.tree_leaves(alone.params)):
        np.testing.assert_array_equal(a, b)


def test_the_committed_sweeps_frames_are_unchanged():
    """A region applied once (with its m_H, as the sweeps always did) gives the committed runs' rows."""
    for name in ("speed_region", "sampled_gpu_74k"):
        d = ROOT / "results" / "sweeps" / name
        grid = pd.read_parquet(d / "grid.parquet")
        frame = S.load(d / "spec.toml").frame
        pd.testing.assert_frame_equal(grid[list(frame.columns)], frame)


def test_a_model_is_compiled_once_and_each_caller_gets_its_own_copy():
    from skinjax import model as M

    a, meta_a = M.load_model("paper", "nominal")
    misses = M._cached_model.cache_info().misses
    b, meta_b = M.load_model("paper", "nominal")
    assert M._cached_model.cache_info().misses == misses and meta_a is meta_b
    assert a is not b
    a.opt.iterations = 1  # a backend's solver caps on its copy
    assert b.opt.iterations != 1 and M.load_model("paper", "nominal")[0].opt.iterations != 1

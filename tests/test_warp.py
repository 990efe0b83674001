"""MJX-Warp physics (``mjx.run(impl="warp")``) against MJX-JAX on the same rows (CPU; Warp's CPU
device runs the same kernels as its CUDA one, compiled for the host). The runs are in the slow tier:
three MJX compiles of 80-100 s each on 2 cores, whatever the batch; the capacity bound that keeps
Warp from dropping a contact is checked in the default tier."""
import numpy as np
import pytest

from skinjax import params as P, rollout
from skinjax.backends import mjx

pytest.importorskip("warp")

# float32 both; the two solvers differ in summation order only (measured: <= 7e-6 relative)
RTOL = 1e-4


@pytest.mark.slow
def test_warp_physics_agrees_with_jax_through_contact_and_reaction():
    # two contacts at 1 m/s, a STOP and an AVOID; one slot for two rows, so the second row starts
    # from a refilled slot (Warp's contact buffer is shared by all worlds: mjx._select)
    df = P.grid(policy=["uniform"], reaction=["stop", "avoid"], scenario=["+y:lower"], v_max_m_s=[1.0])
    prm = P.to_params(df)
    cfg = rollout.SimConfig(max_time_s=0.8)
    ref = rollout.results(mjx.run(prm, cfg, refill=False, chunk_ticks=80).state, prm)
    refill = rollout.results(mjx.run(prm, cfg, impl="warp", slots=1, chunk_ticks=20).state, prm)
    lock = rollout.results(mjx.run(prm, cfg, impl="warp", refill=False, chunk_ticks=80).state, prm)
    assert ref["contact"].all() and ref["reacted"].all() and (ref["peak_force_n"] > 100).all()
    for got in (refill, lock):
        for k in ref:
            a, b = np.asarray(ref[k]), np.asarray(got[k])
            if a.dtype.kind == "f":
                np.testing.assert_allclose(b, a, rtol=RTOL, atol=1e-6, err_msg=k)
            else:
                np.testing.assert_array_equal(b, a, err_msg=k)


def test_warp_refuses_a_model_whose_contacts_it_cannot_bound():
    import mujoco

    from skinjax.errors import InputError
    from skinjax.model import load_model

    m, _ = load_model()
    assert mjx.warp_capacity(m) == (11, 17)  # 11 pads x the body part's sphere; + 6 limited joints
    m.geom_condim[m.geom_contype > 0] = 3  # frictional: 4 rows per contact under the pyramidal cone
    with pytest.raises(InputError, match="impl"):
        mjx.warp_capacity(m)
    m, _ = load_model()
    m.geom_type[np.flatnonzero(m.geom_contype & 2)[0]] = mujoco.mjtGeom.mjGEOM_BOX  # box-sphere: 1+ contacts
    with pytest.raises(InputError, match="impl"):
        mjx.warp_capacity(m)


"""Contact physics against the closed form (writes results/bench/contact_validation.json).

``passive``: the servos off from the body part's appearance (``SimConfig(passive_arm=True)``), a
torque-free arm coasting at v into a free mass m_H behind the series spring k_s of tissue and pad.
Its peak spring force is compared with the ISO/TS 15066 transient closed form
F = v sqrt(k_s) / sqrt(1/m_R + 1/m_H), v and the Khatib mass m_R (along the contact pad's velocity)
taken at the end of the last tick before the contact (docs/method.md §7.1). ``servo``: the same rows
with the normal, servoed robot. The contact normal's cosine with the pad's velocity is measured on the
spawned state: the 1-D closed form holds for a head-on (collinear) impact only.

    python bench/contact_validation.py          # about 2 min on 2 cores (MuJoCo C)
"""
from __future__ import annotations

import sys

import mujoco
import numpy as np
import pandas as pd

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from _common import RESULTS, device_info, write_section

from skinjax import backends, iso, params as P, rollout
from skinjax.backends import mujoco_c
from skinjax.model import load_model, series_stiffness, set_human

OUT = RESULTS / "contact_validation.json"
MASSES_KG = (0.6, 5.6, 40.0)
STIFFNESSES_N_M = (10e3, 75e3, 150e3)
COLLINEAR_COS = 0.99
CFG = dict(max_time_s=5.0)  # every scenario's contact is over by then (the -x phase starts at about 3.4 s)


def closed_form_n(df: pd.DataFrame) -> np.ndarray:
    """v sqrt(k_s) / sqrt(1/m_R + 1/m_H) with the approach speed and Khatib mass just before the contact."""
    k_s = series_stiffness(df["stiffness_n_m"].to_numpy(), df["pad_stiffness_n_m"].to_numpy())
    return np.asarray(iso.transient_force_n(df["speed_before_contact_m_s"].to_numpy(),
                                            df["effective_mass_before_contact_kg"].to_numpy(),
                                            df["human_mass_kg"].to_numpy(), k_s), np.float64)


def run_with_geometry(df: pd.DataFrame, cfg: rollout.SimConfig) -> pd.DataFrame:
    """Run the rows (MuJoCo C) and add ``cos_normal_velocity``: |cos| of the first contact's normal
    with the contact pad's velocity, from the spawned state stepped on alone until it touches."""
    spawned: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    orig = mujoco_c.apply_human

    def capture(qpos, qvel, cmd, pose, meta, xp=np):
        q, v = orig(qpos, qvel, cmd, pose, meta, xp)
        for s in np.nonzero(np.asarray(cmd) == rollout.HumanCmd.SPAWN)[0]:
            spawned[int(s)] = (q[s].copy(), v[s].copy())  # one slot per row (slots = rows)
        return q, v

    prm = P.to_params(df)
    mujoco_c.apply_human = capture
    try:
        res = backends.run_mujoco(prm, cfg)
    finally:
        mujoco_c.apply_human = orig
    out = pd.concat([P.table(df).reset_index(drop=True), pd.DataFrame(rollout.results(res.state, prm))], axis=1)
    m, meta = load_model(cfg.mass_set)
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)  # the arm coasts from the spawn on
    jp = np.zeros((3, m.nv))
    cosines = []
    for i, r in out.iterrows():
        if i not in spawned or r.contact_pad < 0:
            cosines.append(np.nan)
            continue
        set_human(m, meta, r.human_mass_kg, r.stiffness_n_m, r.pad_stiffness_n_m)
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = spawned[i]
        cos = np.nan
        for _ in range(400):
            mujoco.mj_forward(m, d)
            mujoco.mj_jacSite(m, d, jp, None, meta.pad_site_ids[int(r.contact_pad)])
            v = jp @ d.qvel  # the pad's velocity before this step
            mujoco.mj_step(m, d)
            if d.ncon:
                cos = abs(float(d.contact[0].frame[:3] @ v) / np.linalg.norm(v))
                break
        cosines.append(cos)
    return out.assign(cos_normal_velocity=cosines)


def table(df: pd.DataFrame) -> pd.DataFrame:
    out = df.assign(closed_form_n=closed_form_n(df))
    out["spring_over_closed"] = out.peak_spring_force_n / out.closed_form_n
    out["sensor_over_closed"] = out.peak_force_n / out.closed_form_n
    out["sensor_over_spring"] = out.peak_force_n / out.peak_spring_force_n
    cols = ["scenario", "contact_pad", "human_mass_kg", "stiffness_n_m", "pad_stiffness_n_m", "v_max_m_s",
            "speed_before_contact_m_s", "effective_mass_before_contact_kg", "cos_normal_velocity", "closed_form_n",
            "peak_spring_force_n", "peak_force_n", "spring_over_closed", "sensor_over_closed", "sensor_over_spring"]
    return out[[c for c in cols if c in out]]


def stats(t: pd.DataFrame, col: str) -> dict:
    err = (t[col] - 1.0).abs()
    return {"n": int(t[col].notna().sum()), "median": float(t[col].median()), "min": float(t[col].min()),
            "max": float(t[col].max()), "worst_abs_err": float(err.max()), "median_abs_err": float(err.median())}


def validation_grid() -> pd.DataFrame:
    # thresholds that never fire: the contact runs its course, no reaction
    return P.grid(policy="uniform", scenario=list(P.SCENARIOS), pressure_range_n=1e7, human_mass_kg=list(MASSES_KG),
                  stiffness_n_m=list(STIFFNESSES_N_M))


def validation_section() -> dict:
    out = {}
    for name, passive in (("passive", True), ("servo", False)):
        t = table(run_with_geometry(validation_grid(), rollout.SimConfig(passive_arm=passive, **CFG)))
        head_on = t[t.cos_normal_velocity >= COLLINEAR_COS]
        out[name] = {
            "spring_over_closed_all": stats(t, "spring_over_closed"),
            "spring_over_closed_head_on": stats(head_on, "spring_over_closed"),
            "sensor_over_closed_all": stats(t, "sensor_over_closed"),
            "sensor_over_spring_all": stats(t, "sensor_over_spring"),
            "head_on_scenarios": sorted(head_on.scenario.unique()),
            "rows": t.round(5).to_dict(orient="records"),
        }
        print(f"\n{name}:\n", t.drop(columns=["pad_stiffness_n_m", "v_max_m_s"]).round(3).to_string())
    return out


def main() -> None:
    payload = {"device": device_info(), "collinear_cos": COLLINEAR_COS, **validation_section()}
    print(write_section(OUT, "cpu", payload))


if __name__ == "__main__":
    main()

"""Contact physics against the closed form (writes results/bench/contact_validation.json).

``passive``: the servos off from the body part's appearance (``SimConfig(passive_arm=True)``), a
torque-free arm coasting at v into a free mass m_H behind the series spring k_s of tissue and pad.
Its peak spring force is compared with the ISO/TS 15066 transient closed form
F = v sqrt(k_s) / sqrt(1/m_R + 1/m_H), v and the Khatib mass m_R (along the contact pad's velocity)
taken at the end of the last tick before the contact (docs/method.md §7.1). ``servo``: the same rows
with the normal, servoed robot. The contact normal's cosine with the pad's velocity is measured on the
spawned state: the 1-D closed form holds for a head-on (collinear) impact only.

``padding``: the pad's compliance on (default) vs off (a 1e6 N/m pad), servo on and passive, beside
Svarny et al. 2022's measured ~40 % reduction.

``quasi_static``: the same rows with the body part clamped against a fixed support; passive, its
closed form is F = v sqrt(k_s m_R); servoed, the STOP at the default thresholds sets the travel.

The servo's effect (servo over passive peak spring force vs the Khatib mass) is drawn in
``results/bench/servo_effect.png``.

    python bench/contact_validation.py [--only validation|padding|quasi_static]   # about 8 min on 2 cores
"""
from __future__ import annotations

import sys

import mujoco
import numpy as np
import pandas as pd

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from _common import RESULTS, device_info, write_section

from skinjax import backends, contacts, defaults as D, iso, params as P, rollout
from skinjax.backends import mujoco_c
from skinjax.model import load_model, series_stiffness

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
        contacts.set_human(m, meta, r.human_mass_kg, r.stiffness_n_m, r.pad_stiffness_n_m,
                           contacts.get(r.contact_type).id)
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
    out["sensor_over_closed"] = out.peak_contact_force_n / out.closed_form_n
    out["sensor_over_spring"] = out.peak_contact_force_n / out.peak_spring_force_n
    cols = ["scenario", "contact_pad", "human_mass_kg", "stiffness_n_m", "pad_stiffness_n_m", "v_max_m_s",
            "speed_before_contact_m_s", "effective_mass_before_contact_kg", "cos_normal_velocity", "closed_form_n",
            "peak_spring_force_n", "peak_contact_force_n", "spring_over_closed", "sensor_over_closed",
            "sensor_over_spring"]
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


SVARNY_REDUCTION = 0.40  # Svarny et al. 2022 (arXiv 2203.09872): AIRSKIN lowers transient impact forces by ~40 %
STIFF_PAD_N_M = 1e6  # "no pad": the column's largest value
SPEEDS_M_S = (0.25, 0.5, 1.0)


def padding_section() -> dict:
    """Padded (default pad_stiffness_n_m) over unpadded (a 1e6 N/m pad) peak force, same rows
    otherwise, servo on and passive, over the 9 scenarios and three task speeds (m_H 5.6 kg, k 75 N/mm)."""
    grid = P.grid(policy="uniform", scenario=list(P.SCENARIOS), pressure_range_n=1e7, v_max_m_s=list(SPEEDS_M_S),
                  pad_stiffness_n_m=[D.PAD_STIFFNESS_N_M, STIFF_PAD_N_M])
    keys = ["scenario", "v_max_m_s"]
    out: dict = {"svarny_reduction": SVARNY_REDUCTION,
                 "closed_form_ratio": float(np.sqrt(series_stiffness(D.STIFFNESS_N_M, D.PAD_STIFFNESS_N_M)
                                                    / series_stiffness(D.STIFFNESS_N_M, STIFF_PAD_N_M)))}
    for name, passive in (("servo", False), ("passive", True)):
        t = run_with_geometry(grid, rollout.SimConfig(passive_arm=passive, max_time_s=12.0))
        soft = t[t.pad_stiffness_n_m == D.PAD_STIFFNESS_N_M].set_index(keys)
        stiff = t[t.pad_stiffness_n_m == STIFF_PAD_N_M].set_index(keys)
        r = pd.DataFrame({"contact_pad": soft.contact_pad, "cos_normal_velocity": soft.cos_normal_velocity,
                          "padded_spring_n": soft.peak_spring_force_n, "unpadded_spring_n": stiff.peak_spring_force_n,
                          "padded_sensor_n": soft.peak_contact_force_n,
                          "unpadded_sensor_n": stiff.peak_contact_force_n})
        r["spring_ratio"] = r.padded_spring_n / r.unpadded_spring_n
        r["sensor_ratio"] = r.padded_sensor_n / r.unpadded_sensor_n
        r = r.reset_index()
        print(f"\npadding, {name}:\n", r.round(3).to_string())
        out[name] = {"spring_ratio": stats(r, "spring_ratio"), "sensor_ratio": stats(r, "sensor_ratio"),
                     "spring_reduction_median": float(1 - r.spring_ratio.median()),
                     "sensor_reduction_median": float(1 - r.sensor_ratio.median()),
                     "rows": r.round(5).to_dict(orient="records")}
    return out


def quasi_static_section() -> dict:
    out = {}
    for name, passive in (("passive", True), ("servo", False)):
        g = validation_grid().assign(contact_type="quasi_static")
        if not passive:  # the skin as configured by default: the STOP ends the clamp
            g = g.assign(pressure_range_n=D.PRESSURE_RANGE_N)
        t = run_with_geometry(g, rollout.SimConfig(passive_arm=passive, **CFG))
        k_s = series_stiffness(t["stiffness_n_m"].to_numpy(), t["pad_stiffness_n_m"].to_numpy())
        t["closed_form_n"] = t["speed_before_contact_m_s"] * np.sqrt(k_s * t["effective_mass_before_contact_kg"])
        t["spring_over_closed"] = t.peak_spring_force_n / t.closed_form_n
        head_on = t[t.cos_normal_velocity >= COLLINEAR_COS]
        cols = ["scenario", "contact_pad", "stiffness_n_m", "speed_before_contact_m_s",
                "effective_mass_before_contact_kg", "cos_normal_velocity", "reacted", "closed_form_n",
                "peak_spring_force_n", "spring_over_closed"]
        out[name] = {"spring_over_closed_all": stats(t, "spring_over_closed"),
                     "spring_over_closed_head_on": stats(head_on, "spring_over_closed"),
                     "reacted_share": float(t.reacted.mean()), "rows": t[cols].round(5).to_dict(orient="records")}
        print(f"\nquasi-static, {name}:\n", t[cols].round(3).to_string())
    return out


def servo_figure(payload: dict) -> None:
    """Servo over passive peak spring force per row, against the Khatib mass at the contact."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for key, label, marker in (("validation", "transient (free body part)", "o"),
                               ("quasi_static", "quasi-static (clamped)", "s")):
        sec = payload if key == "validation" else payload.get("quasi_static", {})
        if "servo" not in sec or "passive" not in sec:
            continue
        if key == "quasi_static":  # servo rows there react (STOP): compare only the passive closed form
            rows = pd.DataFrame(sec["servo"]["rows"])
            ax.scatter(rows.effective_mass_before_contact_kg, rows.spring_over_closed, marker=marker, s=18,
                       label=f"{label}, servo with STOP / closed form", alpha=0.7)
            continue
        s, p = pd.DataFrame(sec["servo"]["rows"]), pd.DataFrame(sec["passive"]["rows"])
        ax.scatter(s.effective_mass_before_contact_kg, s.peak_spring_force_n / p.peak_spring_force_n,
                   marker=marker, s=18, label=f"{label}, servo / passive", alpha=0.7)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("Khatib mass along the pad's velocity before contact, m_R (kg)")
    ax.set_ylabel("peak tissue-spring force ratio")
    ax.set_title("What the velocity servo adds over the passive two-mass impact")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / "servo_effect.png", dpi=120)
    plt.close(fig)


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", choices=("validation", "padding", "quasi_static"), help="run one section, keep the rest")
    a = ap.parse_args()
    import json

    old = json.loads(OUT.read_text()).get("cpu", {}) if OUT.exists() else {}
    payload = {**old, "device": device_info(), "collinear_cos": COLLINEAR_COS}
    if a.only in (None, "validation"):
        payload.update(validation_section())
    if a.only in (None, "padding"):
        payload["padding"] = padding_section()
    if a.only in (None, "quasi_static"):
        payload["quasi_static"] = quasi_static_section()
    servo_figure(payload)
    print(write_section(OUT, "cpu", payload))


if __name__ == "__main__":
    main()

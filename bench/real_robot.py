"""The simulated robot against the real one (writes results/bench/real_robot.{json,md}).

The paper's four real-robot impact measurements (its Table V, ``paper.reference.REAL_MEASURED_FORCE``):
a UR10e with AIRSKIN drives into a CBSF-75-Basic force-measuring device (75 N/mm spring) on a
5.6 kg moving mass on bearing sliders, hand and lower arm, in the task's x and y motion, 5
repetitions each. The simulator models that rig as it was built: the body part is a free 5.6 kg
mass behind the 75 N/mm spring (``human_mass_kg`` 5.6, ``stiffness_n_m`` 75 000: the defaults) and
the device reads the spring's force (``peak_force_n``). Each case runs EFFECTIVE_MASS with STOP and
AVOID, ``--reps`` repetitions each (fresh trigger jitter and skin noise), as the paper's Table V pools.

Nothing is fitted. The parameters with no published source are varied one at a time around the
documented choice, and the table shows how far each moves the comparison (docs/method.md §1, §6):
- the velocity servo's gains (``model.build.SERVO_KV``, our choice): x0.25 ... x4, and the servo
  off from the spawn on (``SimConfig.passive_arm``: the arm coasts into the rig, the lower bound of
  what a servo can add);
- the stop's position hold (``SimConfig.servo_kp_1_s``, our choice, ``rollout.servo``): 0 (the
  velocity servo alone, the model before the hold), x0.5, x2;
- the AIRSKIN pad's compliance in series with the spring (``pad_stiffness_n_m``): x0.5, x2;
- beside them, the other published link masses (``mass_set="ur"``: UR's own, not the paper's).
The servo gains are scaled on the compiled model of this process only (``actuator_gainprm`` /
``biasprm`` of the velocity servos), restored after each run; the stop's hold keeps the error bound of
the description's gains there (its k_p is varied apart).

    python bench/real_robot.py                 # ~3 min on 2 cores
    python bench/real_robot.py --reps 2        # quicker
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import pandas as pd

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from _common import RESULTS, device_info

from skinjax import backends, defaults as D, params as P, rollout, system
from skinjax.files import atomic_write_text
from skinjax.paper import reference as ref

WITHIN = 0.20  # the criterion: each case within +-20 % of the measurement


def rows(reps: int, **fixed) -> pd.DataFrame:
    return P.grid(policy="effective_mass", reaction=["stop", "avoid"], scenario=list(ref.REAL_MEASURED_FORCE.scenario),
                  rep=list(range(reps)), **fixed)


def run(df: pd.DataFrame, cfg: rollout.SimConfig, kv_scale: float = 1.0) -> pd.DataFrame:
    m = system.build(cfg).model
    gain, bias = m.actuator_gainprm[:, 0].copy(), m.actuator_biasprm[:, 2].copy()
    try:  # a velocity servo: force = kv (ctrl - qvel), gainprm[0] = kv, biasprm[2] = -kv
        m.actuator_gainprm[:, 0] = gain * kv_scale
        m.actuator_biasprm[:, 2] = bias * kv_scale
        prm = P.to_params(df, cfg)
        res = backends.run(prm, cfg, backend="mujoco")
    finally:
        m.actuator_gainprm[:, 0], m.actuator_biasprm[:, 2] = gain, bias
    return pd.concat([df.reset_index(drop=True), pd.DataFrame(rollout.results(res.state, prm))], axis=1)


def per_case(out: pd.DataFrame) -> pd.DataFrame:
    """Per case: the simulated peak (mean, sd, count) against the measurement; the pad's speed and
    the arm's effective mass just before the contact; the free two-mass closed form at them
    (F = v sqrt(k_s m_R m_H / (m_R + m_H)), k_s the tissue and pad springs in series, docs/method.md
    §7.1); and the effective mass that closed form needs to give the measured force at that speed."""
    hit = out[out["contact"].astype(bool)]
    agg = hit.groupby("scenario").agg(
        sim_mean_n=("peak_force_n", "mean"), sim_sd_n=("peak_force_n", "std"), sim_n=("peak_force_n", "count"),
        speed_m_s=("speed_before_contact_m_s", "mean"), m_eff_kg=("effective_mass_before_contact_kg", "mean"),
        k_n_m=("stiffness_n_m", "first"), k_pad_n_m=("pad_stiffness_n_m", "first"),
        m_h_kg=("human_mass_kg", "first")).reset_index()
    t = ref.REAL_MEASURED_FORCE.merge(agg, on="scenario", how="left")
    t["rel_diff"] = t["sim_mean_n"] / t["paper_real_measured_n"] - 1.0
    t["within_20pct"] = t["rel_diff"].abs() <= WITHIN
    k_s = t["k_n_m"] * t["k_pad_n_m"] / (t["k_n_m"] + t["k_pad_n_m"])
    m_red = t["m_eff_kg"] * t["m_h_kg"] / (t["m_eff_kg"] + t["m_h_kg"])
    t["closed_form_n"] = t["speed_m_s"] * (k_s * m_red) ** 0.5
    need_red = (t["paper_real_measured_n"] / t["speed_m_s"]) ** 2 / k_s  # m_red giving the measured force
    t["m_eff_for_measured_kg"] = need_red * t["m_h_kg"] / (t["m_h_kg"] - need_red)
    return t.drop(columns=["k_n_m", "k_pad_n_m", "m_h_kg"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=5, help="repetitions per case and reaction (the paper: 5)")
    ap.add_argument("--out", default=str(RESULTS / "real_robot.json"))
    args = ap.parse_args()
    t0 = time.perf_counter()
    cfg = rollout.SimConfig()
    variants = [("documented model", {}, cfg, 1.0)]
    variants += [(f"servo gains x{s:g}", {}, cfg, s) for s in (0.25, 0.5, 2.0, 4.0)]
    variants += [(f"stop's hold kp {k:g} 1/s" + (" (velocity servo alone)" if not k else ""), {},
                  rollout.SimConfig(servo_kp_1_s=k), 1.0) for k in (0.0, 0.5 * D.SERVO_KP_1_S, 2 * D.SERVO_KP_1_S)]
    variants += [("servo off from the spawn (passive arm)", {}, rollout.SimConfig(passive_arm=True), 1.0)]
    variants += [("UR's published link masses (mass set ur)", {}, rollout.SimConfig(mass_set="ur"), 1.0)]
    variants += [(f"pad stiffness x{s:g}", {"pad_stiffness_n_m": D.PAD_STIFFNESS_N_M * s}, cfg, 1.0)
                 for s in (0.5, 2.0)]
    results = []
    for name, fixed, c, kv in variants:
        t = per_case(run(rows(args.reps, **fixed), c, kv))
        results.append({"variant": name, "cases": t.to_dict(orient="records"),
                        "within_20pct": int(t["within_20pct"].sum())})
        print(name, t[["case", "paper_real_measured_n", "sim_mean_n", "rel_diff"]].round(3).to_dict(orient="records"),
              flush=True)
    rep = {"command": "python bench/real_robot.py " + " ".join(sys.argv[1:]), "device": device_info(),
           "reps_per_case_and_reaction": args.reps, "criterion": f"|sim / measured - 1| <= {WITHIN}",
           "setup": "UR10e with AIRSKIN into a CBSF-75-Basic (75 N/mm) on a 5.6 kg slider; EFFECTIVE_MASS, "
                    "STOP and AVOID pooled; the device's force = the simulated spring force (peak_force_n)",
           "variants": results, "wall_s": time.perf_counter() - t0}
    atomic_write_text(json.dumps(rep, indent=1, default=float), args.out)
    atomic_write_text(markdown(rep), args.out.replace(".json", ".md"))
    print(args.out)


def markdown(rep: dict) -> str:
    cases = [c["case"] for c in rep["variants"][0]["cases"]]
    meas = {c["case"]: c["paper_real_measured_n"] for c in rep["variants"][0]["cases"]}
    lines = ["# Simulated vs measured impact force: the paper's real-robot cases (Table V)", "",
             f"`{rep['command']}` ({rep['device'].get('cpu', '')}, {rep['device']['date']}). {rep['setup']}. "
             f"{rep['reps_per_case_and_reaction']} repetitions per case and reaction; the paper's are 5 per case, "
             "and it publishes their mean only (no spread). Simulated: mean (sd) of the peak spring force, N; "
             "in brackets the difference from the measurement.", "",
             "| variant | " + " | ".join(f"{c} (measured {meas[c]:.1f})" for c in cases) + " | within 20 % |",
             "|---|" + "---|" * (len(cases) + 1)]
    for v in rep["variants"]:
        cells = [f"{c['sim_mean_n']:.1f} ({c['sim_sd_n']:.1f}) [{100 * c['rel_diff']:+.0f} %]" for c in v["cases"]]
        lines.append(f"| {v['variant']} | " + " | ".join(cells) + f" | {v['within_20pct']} of {len(cases)} |")
    lines += ["", "Where the force comes from (documented model): the pad's speed and the arm's effective mass just "
              "before the contact, the free two-mass closed form at them, and the effective mass that form needs "
              "for the measured force at the simulated speed.", "",
              "| case | speed (m/s) | effective mass (kg) | closed form (N) | simulated (N) | measured (N) | "
              "effective mass for the measured force (kg) |", "|---|---|---|---|---|---|---|"]
    for c in rep["variants"][0]["cases"]:
        lines.append(f"| {c['case']} | {c['speed_m_s']:.3f} | {c['m_eff_kg']:.2f} | {c['closed_form_n']:.1f} | "
                     f"{c['sim_mean_n']:.1f} | {c['paper_real_measured_n']:.1f} | {c['m_eff_for_measured_kg']:.2f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()

import numpy as np
import pandas as pd

from skinjax.sweeps import pareto


def test_pareto_mask_known_front():
    costs = np.array([[1, 5], [2, 3], [3, 4], [4, 1], [2, 3], [5, 5]])
    # [3,4] is dominated by [2,3]; [5,5] by everything; equal rows are both kept
    assert pareto.pareto_mask(costs).tolist() == [True, True, False, True, True, False]


def test_summary_excludes_nonfinite_and_front_sorted():
    rows = pd.DataFrame({
        "policy": ["a", "a", "b", "b", "c"], "total_time_s": [5.0, 7.0, 9.0, np.nan, 6.0],
        "peak_force_n": [200.0, 100.0, 50.0, np.nan, 300.0], "exceeded_limit": [False, False, False, False, True],
        "reacted": [True, False, True, False, False], "nonfinite": [False, False, False, True, False],
    })
    s = pareto.summarize(rows, ["policy"]).set_index("policy")
    assert s.loc["b", "n"] == 1 and s.loc["b", "n_nonfinite"] == 1 and s.loc["b", "total_time_s"] == 9.0
    front = pareto.pareto_front(s.reset_index())
    assert front["policy"].tolist() == ["a", "b"]  # c is slower than a and harder

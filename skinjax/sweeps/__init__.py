"""Sweep grids, a resumable chunked runner, and Pareto fronts."""

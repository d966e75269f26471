"""The grid search's grids, as data: the paper's Table 4 value lists per method.

``paper``: Table 4's lists (with the values the issue adds: lambda factors 6 and 10, which
our earlier sweep on RaceCar reached; beta_H factors 0.25, 0.5, 1.5 and divider 2.5, which
Table 4's own picks use). ``vmappable``: every method's vmappable axes at the paper's
static picks (Table 4's N, hidden size, layers, history per env): one compiled program per
env and method. ``small``: a few points per axis, two static combinations for the methods
that have static axes (for the CPU and the tests). ``met``: Table 3's minimal expert time
for Lazy- and Ensemble-DAgger, W over RND-DAgger's list, at their other chosen values.

Methods without a grid: BC (no hyperparameter of its own: its learning rate is every
method's), HG-DAgger (its gate is the simulated human, our model of a person,
``presets.HG_HUMAN``: Table 4 tunes no human), the expert row.
"""

from __future__ import annotations

from typing import Dict, List

W_VALUES = [1, 2, 5, 10, 15, 30, 50]

GRIDS: Dict[str, Dict[str, Dict[str, List]]] = {
    "paper": {
        "dagger": {"beta0": [0.2, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95]},
        "lazy_dagger": {"lazy_beta_h_factor": [0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0],
                        "lazy_divider": [1.0, 1.5, 2.0, 2.5, 3.0, 4.0]},
        "ensemble_dagger": {"ensemble_size": [2, 3, 5],
                            "ensemble_chi_factor": [0.0, 1.0, 1.5, 2.0, 3.0, 4.0],
                            "ensemble_tau_factor": [0.0, 1.0, 1.5, 2.0, 3.0, 4.0]},
        "rnd_dagger": {"rnd_hidden": [32, 128], "rnd_layers": [0, 1, 2],
                       "history_length": [0, 2, 5, 10, 15],
                       "lambda_factor": [1.0, 2.0, 3.0, 4.0, 6.0, 10.0],
                       "min_expert_time": W_VALUES},
    },
    "vmappable": {
        "dagger": {"beta0": [0.2, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95]},
        "lazy_dagger": {"lazy_beta_h_factor": [0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0],
                        "lazy_divider": [1.0, 1.5, 2.0, 2.5, 3.0, 4.0]},
        "ensemble_dagger": {"ensemble_chi_factor": [0.0, 1.0, 1.5, 2.0, 3.0, 4.0],
                            "ensemble_tau_factor": [0.0, 1.0, 1.5, 2.0, 3.0, 4.0]},
        "rnd_dagger": {"lambda_factor": [1.0, 2.0, 3.0, 4.0, 6.0, 10.0], "min_expert_time": W_VALUES},
    },
    "small": {
        "dagger": {"beta0": [0.5, 0.8]},
        "lazy_dagger": {"lazy_beta_h_factor": [0.0, 1.5, 3.0], "lazy_divider": [2.0]},
        "ensemble_dagger": {"ensemble_size": [2, 3], "ensemble_chi_factor": [1.5],
                            "ensemble_tau_factor": [1.5, 3.0]},
        "rnd_dagger": {"history_length": [0, 2], "lambda_factor": [2.0, 4.0], "min_expert_time": [5]},
    },
    "met": {
        "lazy_dagger": {"min_expert_time": W_VALUES},
        "ensemble_dagger": {"min_expert_time": W_VALUES},
    },
}
GRID_NAMES = tuple(GRIDS)
GRID_METHODS = ("dagger", "lazy_dagger", "ensemble_dagger", "rnd_dagger")
NO_GRID = {
    "bc": "BC has no hyperparameter of its own (its learning rate is every method's)",
    "hg_dagger": "HG-DAgger's gate is the simulated human (presets.HG_HUMAN), a model of a person "
                 "that Table 4 does not tune",
    "expert": "the expert row has no hyperparameter",
}

# Each method's two main axes, for the heat maps (one axis: a single row).
MAIN_AXES = {
    "dagger": ("beta0",),
    "lazy_dagger": ("lazy_beta_h_factor", "lazy_divider"),
    "ensemble_dagger": ("ensemble_chi_factor", "ensemble_tau_factor"),
    "rnd_dagger": ("lambda_factor", "min_expert_time"),
}


def axes_of(grid: str, method: str) -> Dict[str, List]:
    """The axes of ``grid`` for ``method`` (a ValueError naming the allowed values)."""
    if grid not in GRIDS:
        raise ValueError(f"--grid {grid!r}: allowed: {', '.join(GRID_NAMES)}")
    if method in NO_GRID:
        raise ValueError(f"--method {method}: no grid: {NO_GRID[method]}; allowed: {', '.join(GRID_METHODS)}")
    if method not in GRIDS[grid]:
        have = [m for m in GRID_METHODS if m in GRIDS[grid]]
        raise ValueError(f"--method {method!r} has no {grid!r} grid; allowed: {', '.join(have)}")
    return {k: list(v) for k, v in GRIDS[grid][method].items()}

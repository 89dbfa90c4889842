"""Gain tuning's public names (docs/tuning.md): the problem, its search and its table.

    from mtaps_jax import tuning
    problem = tuning.Problem(preset="full-scale")
    rows = tuning.tune_rows(problem, ["ss3"], ["mtaps", "hmclm"])

`Tuner` exposes the search's steps one by one (screen, refine, robust values), as the
notebook `tuning/01_tune_full_scale.ipynb` uses them; `tune_rows` runs them for every
row as the `tune` command does.
"""

from ._gain_table import Checkpoint as Checkpoint
from ._gain_table import nominal_figures as nominal_figures
from ._gain_table import pareto_points as pareto_points
from ._gain_table import table_markdown as table_markdown
from ._gain_table import tune_rows as tune_rows
from ._gain_table import worst as worst
from ._tuning import FitDraws as FitDraws
from ._tuning import Limits as Limits
from ._tuning import Problem as Problem
from ._tuning import Search as Search
from ._tuning import Tuner as Tuner
from ._tuning import Weights as Weights
from ._tuning import fit_draws as fit_draws
from ._tuning import judge as judge
from ._tuning import nominal as nominal
from ._tuning import verify as verify

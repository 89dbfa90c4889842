"""Gain tuning's public names (docs/tuning.md): the problem, its search and its table.

    from mtaps_jax import tuning
    problem = tuning.Problem(preset="full-scale")
    rows = tuning.tune_rows(problem, ["ss3"], ["mtaps", "hmclm"])

`Tuner` exposes the search's steps one by one (screen, refine, robust values), as the
notebook `tuning/01_tune_full_scale.ipynb` uses them; `tune_rows` runs them for every
row as the `tune` command does.
"""

from .table import Checkpoint as Checkpoint
from .table import nominal_figures as nominal_figures
from .table import pareto_points as pareto_points
from .table import table_markdown as table_markdown
from .table import tune_rows as tune_rows
from .table import worst as worst
from .tuner import FitDraws as FitDraws
from .tuner import Limits as Limits
from .tuner import Problem as Problem
from .tuner import Search as Search
from .tuner import Tuner as Tuner
from .tuner import Weights as Weights
from .tuner import fit_draws as fit_draws
from .tuner import judge as judge
from .tuner import nominal as nominal
from .tuner import verify as verify

"""Gain tuning's public names (docs/tuning.md): the problem, its search and its table.

    from mtaps_jax import tuning
    problem = tuning.Problem(preset="full-scale")
    rows = tuning.tune_rows(problem, ["ss3"], ["mtaps", "hmclm"])

`Tuner` exposes the search's steps one by one (screen, refine, robust values), as the
notebook `tuning/01_tune_full_scale.ipynb` uses them; its refinement is a `Refinement`
(optax's form: `init` and `step` on an immutable `RefineState`, the solve between
them), its steps Adam's or a quasi-Newton `TrustRegion`'s (`Search.step_rule`);
`tune_rows` runs them for every row as the `tune` command does.
"""

from .files import table_markdown as table_markdown
from .measures import judge as judge
from .measures import verify as verify
from .problem import FitDraws as FitDraws
from .problem import Limits as Limits
from .problem import Problem as Problem
from .problem import Search as Search
from .problem import Weights as Weights
from .problem import fit_draws as fit_draws
from .problem import nominal as nominal
from .search import Refinement as Refinement
from .search import RefineState as RefineState
from .search import Tuner as Tuner
from .table import Checkpoint as Checkpoint
from .table import nominal_figures as nominal_figures
from .table import pareto_points as pareto_points
from .table import tune_rows as tune_rows
from .table import worst as worst
from .trust import TrustRegion as TrustRegion

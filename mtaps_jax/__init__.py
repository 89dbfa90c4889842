"""mtaps-jax: a differentiable JAX simulator of marine lifting of a slender-beam payload
with a multi-tagline anti-sway and positioning system (MTAPS) and human operators
(HMCLM), after Sun et al.

Float64 is enabled on import: identification and the physics checks need it. Two
settings for XLA's CPU backend (the older fusion emitter, and each solve's loop
compiled into one function) are added to XLA_FLAGS before any computation (`_xla`;
opt out with MTAPS_XLA_DEFAULTS=0).
"""

import jax as _jax

from ._xla import apply_cpu_flags as _apply_cpu_flags

_jax.config.update("jax_enable_x64", True)
_apply_cpu_flags()

from ._control import PAPER_SAFE_FORCE as PAPER_SAFE_FORCE
from ._control import TABLE1 as TABLE1
from ._control import operator_law as operator_law
from ._control import safety as safety
from ._control import static_tagline_force as static_tagline_force
from ._control import tagline_law as tagline_law
from ._grad import value_and_jacfwd as value_and_jacfwd
from ._dynamics import energy as energy
from ._dynamics import evaluate as evaluate
from ._dynamics import fixed as fixed
from ._dynamics import mass_matrix as mass_matrix
from ._dynamics import vector_field as vector_field
from ._params import LINE_NAMES as LINE_NAMES
from ._params import PARAMETERS as PARAMETERS
from ._params import Bodies as Bodies
from ._params import CraneGeometry as CraneGeometry
from ._params import Operators as Operators
from ._params import ParameterError as ParameterError
from ._params import Params as Params
from ._params import Taglines as Taglines
from ._params import check_params as check_params
from ._params import param_table as param_table
from ._params import set_param as set_param
from ._presets import CONTROLS as CONTROLS
from ._presets import PRESETS as PRESETS
from ._presets import SEAS as SEAS
from ._presets import initial_sway_deg as initial_sway_deg
from ._presets import preset as preset
from ._presets import sea_state as sea_state
from ._presets import with_control as with_control
from ._presets import with_sea as with_sea
from ._presets import with_payload_mass as with_payload_mass
from ._identify import Experiment as Experiment
from ._identify import Fit as Fit
from ._identify import experiment as experiment
from ._identify import identify as identify
from ._quality import ljung_box as ljung_box
from ._plot import correlation_figure as correlation_figure
from ._plot import fit_figure as fit_figure
from ._records import Record as Record
from ._records import read_record as read_record
from ._ship import SampledMotion as SampledMotion
from ._ship import ShipMotion as ShipMotion
from ._ship import TabulatedMotion as TabulatedMotion
from ._ship import tabulated as tabulated
from ._ship import sampled as sampled
from ._ship import sinusoids as sinusoids
from ._simulate import SolverConfig as SolverConfig
from ._simulate import as_dtype as as_dtype
from ._simulate import Trajectory as Trajectory
from ._simulate import initial_state as initial_state
from ._simulate import save_times as save_times
from ._simulate import simulate as simulate
from ._simulate import merge_times as merge_times
from ._simulate import SolveError as SolveError
from ._simulate import check_status as check_status
from ._table2 import fit_table2 as fit_table2
from ._table2 import paper_table2 as paper_table2

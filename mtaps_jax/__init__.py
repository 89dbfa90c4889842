"""mtaps-jax: a differentiable JAX simulator of marine lifting of a slender-beam payload
with a multi-tagline anti-sway and positioning system (MTAPS) and human operators
(HMCLM), after Sun et al.

Importing it changes no setting of JAX, XLA or any other library. A program using it
switches on float64 and, for the console scripts' speed on the CPU, asks for their
XLA settings, before its first computation:

    import jax
    jax.config.update("jax_enable_x64", True)
    import mtaps_jax
    mtaps_jax.configure_cpu()

(`_xla`: what each setting does and what a program without them loses.)
"""

from ._errors import ConfigurationError as ConfigurationError
from ._errors import FitError as FitError
from ._errors import ParameterError as ParameterError
from ._errors import SolveError as SolveError
from ._errors import TuneError as TuneError
from ._resources import resource as resource
from ._xla import COMPILER_OPTIONS as COMPILER_OPTIONS
from ._xla import configure_cpu as configure_cpu
from .analysis.batch import evaluate_batch as evaluate_batch
from .identification.experiments import Experiment as Experiment
from .identification.experiments import experiment as experiment
from .identification.identify import Fit as Fit
from .identification.identify import identify as identify
from .identification.quality import ljung_box as ljung_box
from .model.control import PAPER_SAFE_FORCE as PAPER_SAFE_FORCE
from .model.control import TABLE1 as TABLE1
from .model.control import operator_law as operator_law
from .model.control import safety as safety
from .model.control import static_tagline_force as static_tagline_force
from .model.control import tagline_law as tagline_law
from .model.dynamics import energy as energy
from .model.dynamics import evaluate as evaluate
from .model.dynamics import fixed as fixed
from .model.dynamics import mass_matrix as mass_matrix
from .model.dynamics import vector_field as vector_field
from .model.grad import value_and_jacfwd as value_and_jacfwd
from .model.params import LINE_NAMES as LINE_NAMES
from .model.params import PARAMETERS as PARAMETERS
from .model.params import Bodies as Bodies
from .model.params import CraneGeometry as CraneGeometry
from .model.params import Operators as Operators
from .model.params import Params as Params
from .model.params import Taglines as Taglines
from .model.params import check_params as check_params
from .model.params import param_table as param_table
from .model.params import set_param as set_param
from .model.params import set_params as set_params
from .model.presets import CONTROLS as CONTROLS
from .model.presets import PRESETS as PRESETS
from .model.presets import initial_sway_deg as initial_sway_deg
from .model.presets import preset as preset
from .model.presets import sea_state as sea_state
from .model.presets import with_control as with_control
from .model.presets import with_payload_mass as with_payload_mass
from .model.presets import with_sea as with_sea
from .model.simulate import SolverConfig as SolverConfig
from .model.simulate import Trajectory as Trajectory
from .model.simulate import as_dtype as as_dtype
from .model.simulate import check_status as check_status
from .model.simulate import initial_state as initial_state
from .model.simulate import merge_times as merge_times
from .model.simulate import save_times as save_times
from .model.simulate import simulate as simulate
from .model.simulate import simulate_jacfwd as simulate_jacfwd
from .paper.table2 import fit_table2 as fit_table2
from .paper.table2 import paper_table2 as paper_table2
from .sea.motion import SampledMotion as SampledMotion
from .sea.motion import ShipMotion as ShipMotion
from .sea.motion import TabulatedMotion as TabulatedMotion
from .sea.motion import sampled as sampled
from .sea.motion import sinusoids as sinusoids
from .sea.motion import tabulated as tabulated
from .sea.records import Record as Record
from .sea.records import read_record as read_record
from .sea.states import SEAS as SEAS
from .viz.plots import correlation_figure as correlation_figure
from .viz.plots import fit_figure as fit_figure

# The public surface of encircle: every name `import encircle` offers, by the
# submodule that defines it. `__init__.py` reads this file (lazy_loader's
# attach_stub) and loads each name on first use; type checkers read it as the
# package's interface.

from .analysis import Analysis as Analysis
from .analysis import FilterFrequencyResponse as FilterFrequencyResponse
from .analysis import FilterRun as FilterRun
from .analysis import analyze as analyze
from .analysis import filter_frequency_response as filter_frequency_response
from .analysis import filter_transfer_function as filter_transfer_function
from .analysis import simulate_filter as simulate_filter
from .control import max_stable_sample_period as max_stable_sample_period
from .control import sampled_spectral_radius as sampled_spectral_radius
from .errors import EncircleError as EncircleError
from .errors import EncircleWarning as EncircleWarning
from .errors import GraphError as GraphError
from .errors import InputError as InputError
from .errors import NotRecordedError as NotRecordedError
from .errors import NumericalError as NumericalError
from .errors import ResultFileError as ResultFileError
from .errors import ScenarioError as ScenarioError
from .errors import SchedulerError as SchedulerError
from .errors import UnstableSettingError as UnstableSettingError
from .graph import TARGET as TARGET
from .graph import Graph as Graph
from .io import load_result as load_result
from .io import save_result as save_result
from .plotting import animate as animate
from .plotting import plot_result as plot_result
from .report import reproduce as reproduce
from .results import Result as Result
from .scenario import Scenario as Scenario
from .scenario import apply_overrides as apply_overrides
from .scenario import load_scenario as load_scenario
from .simulate import simulate as simulate
from .sweep import load_sweep as load_sweep
from .sweep import sweep as sweep
from .targets import CallableTarget as CallableTarget
from .targets import CircleTarget as CircleTarget
from .targets import LineTarget as LineTarget
from .targets import RampTarget as RampTarget
from .targets import Target as Target
from .targets import TargetState as TargetState
from .targets import WaypointsTarget as WaypointsTarget
from .tune import load_study as load_study
from .tune import tune as tune
from .version import __version__ as __version__
from .warmup import compile_kernels as compile_kernels

__all__: list[str]

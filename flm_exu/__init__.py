"""flm_exu: a study package for a single flexible-link manipulator.

Three models of the same hub-driven flexible link, run on one parameter object and one input:
``amm`` (assumed modes, analytic), ``cms`` (Craig-Bampton floating frame, Exudyn) and ``ancf``
(nonlinear ANCF cable elements, Exudyn).

>>> from flm_exu import LinkParams, BangBang, simulate
>>> p = LinkParams.from_preset("paper_table1")
>>> r = simulate("amm", p, BangBang(), t_end=1.0)
"""

from importlib import metadata as _metadata

from .compare import Comparison, compare
from .control import linearize, shape_input
from .drives import (BangBang, CallableMotion, Drive, Feedback, PrescribedMotion, ShapedTorque,
                     SpinUp, TabulatedTorque, TorqueDrive)
from .initial import InitialState
from .params import LinkParams, available_presets
from .models.registry import (MODELS, CaseFailure, natural_frequencies, simulate,
                              simulate_many)
from . import shapes  # noqa: F401  (flm_exu.shapes.mode_shapes after `import flm_exu`)
from .results import (Coverage, EnergyRecord, OutputNotVouched, SimulationError,
                      SimulationResult, ValidityWarning, default_stations)

try:
    __version__ = _metadata.version("flm_exu")
except _metadata.PackageNotFoundError:  # pragma: no cover - running from a bare checkout
    __version__ = "0+unknown"

__all__ = ["LinkParams", "available_presets", "BangBang", "TabulatedTorque", "SpinUp",
           "CallableMotion", "ShapedTorque", "Feedback", "Drive", "TorqueDrive",
           "PrescribedMotion", "InitialState", "simulate", "simulate_many", "CaseFailure",
           "linearize", "shape_input", "compare", "Comparison",
           "default_stations",
           "natural_frequencies", "MODELS", "SimulationResult", "EnergyRecord",
           "SimulationError", "OutputNotVouched", "Coverage", "ValidityWarning",
           "__version__"]

"""lavctl: control design for a legged aerial vehicle that steers by moving its CoG.

Scripts start from :func:`load_vehicle` and use the names below; each is loaded on first
use (PEP 562), so ``import lavctl`` costs only the package itself::

    import numpy as np
    import lavctl

    vehicle = lavctl.load_vehicle("prototype")
    vehicle.cog(np.zeros((2, 4)))               # 3-D CoG in the body frame, m
    flight = lavctl.simulate(vehicle, pattern=1)  # Table 4 pattern 1, Table 3's gains
    flight.metrics()["pitch"].settling_time_s

The names, in the order the data flows (each family's ``__init__`` is its own index):

* names and parameters: :data:`AXES`, :data:`LEGS`, :data:`JOINTS`, :data:`CONTROL_DT`,
  :func:`load_params`, :class:`VehicleParams`, :class:`Gains`, :class:`AxisGains`,
  :func:`load_gains`, :func:`write_gains`, :func:`load_vehicle`, :class:`Vehicle`,
  :class:`HoverTrim`, :func:`builtin_models` (modules ``conventions``, ``params``, ``vehicle``);
* one leg servo: :func:`simulate_leg`, :class:`LegResponse`, :func:`rest_offset_band`;
* controller and allocation (:mod:`lavctl.controllers`): :func:`build_controller`,
  :class:`NlpAllocation`, :class:`AllocationOptions`, :func:`rule_allocation`,
  :func:`exact_reachable_set`, :func:`verify_allocation`;
* the closed loop: :class:`ClosedLoop`, :func:`simulate`, :data:`TABLE4`,
  :class:`FlightResult`, :class:`StepMetrics`, :class:`ActuatorMetrics`;
* the linear side (:mod:`lavctl.linear`): :func:`linearize`, :class:`LinearModel`,
  :class:`AnalysisPoint`, :func:`analysis_point`, :func:`analyze_axis`, :func:`loop_margins`,
  :class:`LoopMargins`, :func:`actuator_loops`, :func:`command_noise`, :func:`sweep_poses`,
  :func:`predict_limit_cycle`;
* tuning: :class:`Designer`, :func:`with_axis`;
* identification (:mod:`lavctl.identification`): :func:`identify`,
  :class:`IdentificationResult`, :func:`read_leg_experiment`, :class:`LedCamera`,
  :class:`LegExperiment`, :func:`synthesize_experiment`, :func:`write_identified_model`,
  :func:`read_identified`;
* sweeps and the report (:mod:`lavctl.exploration`, :mod:`lavctl.report`): :func:`load_spec`,
  :class:`SweepSpec`, :func:`run_sweep`, :func:`robust_tune`, :func:`build_report`;
* errors: :class:`LavctlError` (every refusal), :class:`LavctlWarning`, :class:`FileKeyError`,
  :class:`ModelFileError`, :class:`DataFileError`, :class:`SpecError`, :class:`SimulationError`.

Conventions (frames, angle order, leg mirror signs) are in :mod:`lavctl.conventions`.
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import TYPE_CHECKING

__version__ = "0.1.0"

#: Where each public name lives: ``name -> module`` (relative to the package).
_EXPORTS: dict[str, str] = {
    # names and parameters
    "AXES": "conventions", "JOINTS": "conventions", "LEGS": "conventions", "CONTROL_DT": "conventions",
    "load_params": "params", "VehicleParams": "params", "Gains": "params", "AxisGains": "params",
    "load_gains": "params", "write_gains": "params",
    "load_vehicle": "vehicle", "Vehicle": "vehicle", "HoverTrim": "vehicle", "builtin_models": "vehicle",
    # one leg servo
    "simulate_leg": "leg_response", "LegResponse": "leg_response", "rest_offset_band": "leg_response",
    # controller and allocation
    "build_controller": "controllers", "NlpAllocation": "controllers.allocation",
    "AllocationOptions": "controllers.allocation", "rule_allocation": "controllers.allocation",
    "exact_reachable_set": "controllers.allocation", "verify_allocation": "controllers.allocation",
    # the closed loop
    "ClosedLoop": "closed_loop", "simulate": "closed_loop", "TABLE4": "closed_loop", "FlightResult": "flight",
    "StepMetrics": "metrics", "ActuatorMetrics": "metrics",
    # the linear side
    "linearize": "linear", "LinearModel": "linear", "AnalysisPoint": "linear", "analysis_point": "linear",
    "analyze_axis": "linear", "loop_margins": "linear", "LoopMargins": "linear", "actuator_loops": "linear",
    "command_noise": "linear", "sweep_poses": "linear", "predict_limit_cycle": "linear",
    "axis_loop": "linear", "AxisLoop": "linear", "margin": "linear", "stability_margins": "linear",
    "bode_plot": "plotting", "nyquist_plot": "plotting", "step_plot": "plotting", "plot_flight": "plotting",
    # tuning
    "Designer": "tuning", "with_axis": "tuning",
    # identification
    "identify": "identification", "IdentificationResult": "identification",
    "read_leg_experiment": "identification", "LedCamera": "identification", "LegExperiment": "identification",
    "synthesize_experiment": "identification", "write_identified_model": "identification",
    "read_identified": "identification",
    # sweeps and the report
    "load_spec": "exploration", "SweepSpec": "exploration", "run_sweep": "exploration",
    "robust_tune": "exploration", "build_report": "report",
    # errors
    "LavctlError": "errors", "LavctlWarning": "errors", "FileKeyError": "errors", "ModelFileError": "errors",
    "DataFileError": "errors", "SimulationError": "errors", "SpecError": "exploration",
}

#: The public names (the keys of ``_EXPORTS``; tests/test_layout.py holds the two equal).
__all__ = ["AXES", "ActuatorMetrics", "AllocationOptions", "AnalysisPoint", "AxisGains", "AxisLoop", "CONTROL_DT",
    "ClosedLoop", "axis_loop", "bode_plot", "margin", "nyquist_plot", "plot_flight", "stability_margins", "step_plot",
    "DataFileError", "Designer", "FileKeyError", "FlightResult", "Gains", "HoverTrim", "IdentificationResult",
    "JOINTS", "LEGS", "LavctlError", "LavctlWarning", "LedCamera", "LegExperiment", "LegResponse", "LinearModel",
    "LoopMargins", "ModelFileError", "NlpAllocation", "SimulationError", "SpecError", "StepMetrics", "SweepSpec",
    "TABLE4", "Vehicle", "VehicleParams", "actuator_loops", "analysis_point", "analyze_axis", "build_controller",
    "build_report", "builtin_models", "command_noise", "exact_reachable_set", "identify", "linearize", "load_gains",
    "load_params", "load_spec", "load_vehicle", "loop_margins", "predict_limit_cycle", "read_identified",
    "read_leg_experiment", "rest_offset_band", "robust_tune", "rule_allocation", "run_sweep", "simulate",
    "simulate_leg", "sweep_poses", "synthesize_experiment", "verify_allocation", "with_axis", "write_gains",
    "write_identified_model"]


#: The package's modules and subpackages, also reachable as attributes (``lavctl.linear``).
_SUBMODULES = frozenset(m.name for m in pkgutil.iter_modules(__path__) if m.name != "__main__")


def __getattr__(name: str):
    """Load a public name or a submodule on first use (PEP 562) and keep it in the namespace."""
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module 'lavctl' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__) | _SUBMODULES)


if TYPE_CHECKING:  # for type checkers and IDEs: the same names, imported eagerly
    from .closed_loop import TABLE4, ClosedLoop, simulate
    from .controllers import build_controller
    from .controllers.allocation import (AllocationOptions, NlpAllocation, exact_reachable_set, rule_allocation,
                                         verify_allocation)
    from .conventions import AXES, CONTROL_DT, JOINTS, LEGS
    from .errors import (DataFileError, FileKeyError, LavctlError, LavctlWarning, ModelFileError,
                         SimulationError)
    from .exploration import SpecError, SweepSpec, load_spec, robust_tune, run_sweep
    from .flight import FlightResult
    from .identification import (IdentificationResult, LedCamera, LegExperiment, identify, read_identified,
                                 read_leg_experiment, synthesize_experiment, write_identified_model)
    from .leg_response import LegResponse, rest_offset_band, simulate_leg
    from .linear import AxisLoop, axis_loop, margin, stability_margins
    from .plotting import bode_plot, nyquist_plot, plot_flight, step_plot
    from .linear import (AnalysisPoint, LinearModel, LoopMargins, actuator_loops, analysis_point, analyze_axis,
                         command_noise, linearize, loop_margins, predict_limit_cycle, sweep_poses)
    from .metrics import ActuatorMetrics, StepMetrics
    from .params import AxisGains, Gains, VehicleParams, load_gains, load_params, write_gains
    from .report import build_report
    from .tuning import Designer, with_axis
    from .vehicle import HoverTrim, Vehicle, builtin_models, load_vehicle

"""The linear side: exact linear models at a hover trim, and loop analysis a control engineer can quote.

The modules, in the order the data flows:

* :mod:`~lavctl.linear.model`: the hover trim and the exact linear model of
  the vehicle, and the analysis's operating point (roll joints lowered, the
  NLP allocation about that pose).
* :mod:`~lavctl.linear.realization`, :mod:`~lavctl.linear.margins`,
  :mod:`~lavctl.linear.poles_zeros`: margins, zeros and poles of any sampled
  (or continuous) SISO loop, on its minimal realisation.
* :mod:`~lavctl.linear.multirate`: the servos' command frames, the loops
  lifted to them (exact), and the periodic loop's own check.
* :mod:`~lavctl.linear.estimator_loop`: the attitude estimator in the loops
  (the controller reads the estimate).
* :mod:`~lavctl.linear.axis_loops`: one attitude axis closed by Eq. 18's PD
  (and an optional rate filter), its margins, poles, zeros and step.
* :mod:`~lavctl.linear.actuators`: the whole loop broken at each actuator,
  the multiloop disk margin, the command noise.
* :mod:`~lavctl.linear.poses`: the linear models across leg poses and CoG
  offsets, and the legs' reaction zeros.
* :mod:`~lavctl.linear.limit_cycle`: the friction limit cycle the linear
  model cannot see, predicted by describing functions.
* :mod:`~lavctl.linear.sensitivity`: what decides each axis's verdict, the
  assumed parameters it is most sensitive to and where it flips.

The design on top of these (the tuner) is :mod:`lavctl.tuning`, which imports
this package; nothing here imports it.

Entry points:

* :func:`linearize` -> :class:`LinearModel`: the open-loop plant at a hover
  trim (:func:`hover_operating_point` -> :class:`OperatingPoint`), with
  :meth:`LinearModel.axis_plant` the sampled plant of one axis.
* :func:`analysis_point` -> :class:`AnalysisPoint`: the analysis's operating
  point (pose, allocation, linear model, the trim ``x0`` a flight starts from),
  built once and shared by the analyses below and the tuner.
* :func:`loop_margins` -> :class:`LoopMargins`: stability from the closed-loop
  poles (Nyquist count as a cross-check), every gain crossover and phase
  crossing (the Nyquist frequency included), upward and downward gain
  margins, phase, delay and disk margins; for an unstable loop, the gain
  scales that would stabilise it.
* :func:`stabilizing_gain_range` -> :class:`GainRange`: the root scan.
* :func:`transmission_zeros`: zeros without the hidden modes' decoupling zeros.
* :func:`pole_summary` -> :class:`PoleSummary`: poles by decay rate, the other
  axes' integrators left out and counted.
* :func:`minimal_realization` -> :class:`Realization`: the cluster-wise
  minimal realisation all of these work on.
* :func:`analyze_axis` -> :class:`LoopAnalysis`: one axis's loop ``L = [kp, kd
  F] P`` (:func:`loop`, :func:`closed_loop`, :func:`controller`) with all of
  the above and its step metrics, on the grid :data:`FREQUENCIES_RAD_S`
  (:meth:`LoopAnalysis.describe`: the same as text); :func:`axis_margins` and
  :func:`axis_step`, the margins and step alone, fast (on the plant's minimal
  realisation, :func:`plant_realization`, reduced once).
* :func:`axis_loop` -> :class:`AxisLoop`: one axis's ``L``, ``T``, ``S`` and ``C``
  as python-control systems, with ``bode_plot``, ``nyquist_plot`` and
  ``step_plot``; :func:`margin` and :func:`stability_margins`, python-control's
  calls with these margins (:mod:`~lavctl.linear.loops`).
* :func:`actuator_loops` -> :class:`ActuatorLoops`: the loops broken at each
  of the 10 actuators, the multiloop disk margin at the plant input, and
  (:func:`command_noise` -> :class:`CommandNoise`) the servo command noise a
  gyro's noise density predicts.
* :func:`sweep_poses` -> :class:`PoseSweep`: zeros, crossover and margins
  across leg poses and CoG offsets, with the reaction zeros ``sqrt(T c / k)``
  from first principles (:func:`reaction_zero`).
* :func:`predict_limit_cycle` -> :class:`LimitCyclePrediction`: the legs'
  friction bands against the sampled loop; :func:`measure_limit_cycle` and
  :func:`compare_limit_cycle` hold it against a flight.
"""

from .actuators import ACTUATORS, GYRO_NOISE_DENSITY_DEG_S, ActuatorLoops, actuator_loops, plot_actuator_margins
from .axis_loops import (COARSE_FREQUENCIES_RAD_S, FREQUENCIES_RAD_S, LoopAnalysis, analyze_axis, axis_margins,
                         axis_step, bandwidth_limits, closed_loop, controller, loop, loop_realization,
                         plant_controller, plant_realization)
from .command_noise import CommandNoise, command_noise
from .limit_cycle import (LimitCyclePrediction, MeasuredLimitCycle, compare_limit_cycle, leg_friction_bands,
                          measure_limit_cycle, plot_limit_cycle, predict_limit_cycle, simulate_backlash_loop)
from .loops import AxisLoop, axis_loop, margin, stability_margins
from .margins import GainCrossover, GainRange, LoopMargins, PhaseCrossing, loop_margins, stabilizing_gain_range
from .model import (LINEAR_POSE_ROLL_DEG, AnalysisPoint, LinearModel, OperatingPoint, analysis_allocation,
                    analysis_point, hover_operating_point, linear_plant, linear_pose, linearize)
from .multirate import frame_periods, lift_controller, lift_plant, periodic_spectral_radius
from .poles_zeros import Pole, PoleSummary, pole_summary, transmission_zeros
from .poses import PoseSweep, plot_pose_sweep, reaction_zero, sweep_poses
from .realization import Realization, minimal_realization, realization_of, to_s
from .sensitivity import VerdictSensitivity, stability_distance_db, verdict_sensitivity

__all__ = [
    # model
    "LINEAR_POSE_ROLL_DEG", "AnalysisPoint", "LinearModel", "OperatingPoint", "analysis_allocation", "analysis_point",
    "hover_operating_point", "linear_plant", "linear_pose", "linearize",
    # realization, margins, poles and zeros of any SISO loop
    "GainCrossover", "GainRange", "LoopMargins", "PhaseCrossing", "Pole", "PoleSummary", "Realization",
    "loop_margins", "minimal_realization", "pole_summary", "realization_of", "stabilizing_gain_range", "to_s",
    "transmission_zeros",
    # axis loops
    "COARSE_FREQUENCIES_RAD_S", "FREQUENCIES_RAD_S", "LoopAnalysis", "analyze_axis", "axis_margins", "axis_step",
    "bandwidth_limits", "closed_loop", "controller", "loop", "loop_realization", "plant_controller",
    "plant_realization",
    # servo frames
    "frame_periods", "lift_controller", "lift_plant", "periodic_spectral_radius",
    # python-control systems and drop-ins
    "AxisLoop", "axis_loop", "margin", "stability_margins",
    # actuator loops
    "ACTUATORS", "GYRO_NOISE_DENSITY_DEG_S", "ActuatorLoops", "CommandNoise", "actuator_loops", "command_noise",
    "plot_actuator_margins",
    # poses
    "PoseSweep", "plot_pose_sweep", "reaction_zero", "sweep_poses",
    # limit cycle
    "LimitCyclePrediction", "MeasuredLimitCycle", "compare_limit_cycle", "leg_friction_bands", "measure_limit_cycle",
    "plot_limit_cycle", "predict_limit_cycle", "simulate_backlash_loop",
    # what decides a verdict
    "VerdictSensitivity", "stability_distance_db", "verdict_sensitivity",
]

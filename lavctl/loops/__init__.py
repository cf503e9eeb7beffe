"""Loop analysis a control engineer can quote: margins of sampled loops, zeros, poles.

Entry points:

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
* :func:`lavctl.loops.actuators.actuator_loops` -> :class:`~lavctl.loops.actuators.ActuatorLoops`:
  the loops broken at each of the 10 actuators, the multiloop disk margin at
  the plant input, and (:func:`~lavctl.loops.actuators.command_noise`) the
  servo command noise a gyro's noise density predicts.
* :func:`lavctl.loops.pose_sweep.sweep_poses` -> :class:`~lavctl.loops.pose_sweep.PoseSweep`:
  zeros, crossover and margins across leg poses and CoG offsets, with the
  reaction zeros ``sqrt(T c / k)`` from first principles.
"""

from .margins import GainCrossover, GainRange, LoopMargins, PhaseCrossing, loop_margins, stabilizing_gain_range
from .poles_zeros import Pole, PoleSummary, pole_summary, transmission_zeros
from .realization import Realization, minimal_realization, realization_of, to_s

__all__ = ["GainCrossover", "GainRange", "LoopMargins", "PhaseCrossing", "Pole", "PoleSummary", "Realization",
           "loop_margins", "minimal_realization", "pole_summary", "realization_of", "stabilizing_gain_range", "to_s",
           "transmission_zeros"]

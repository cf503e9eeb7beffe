"""Servo parameter identification from filmed leg motion (Section 2, Table 2).

The data flow: leg experiments are read from their CSV files (:mod:`.experiments`:
the file format, angles from the LEDs' image coordinates through a
:class:`LedCamera`) or synthesized from a known servo (:mod:`.synthetic`);
:func:`identify` (:mod:`.fit`: the front end's checks, the least-squares problem
:class:`ServoFitProblem`, Levenberg-Marquardt) fits the servo model of
:mod:`.servo_model` (one symbolic control period, its forward sensitivities
rolled out compiled) to them; :mod:`.identifiability` says what the data
determine (standard errors, the combinations the angles see, J_leg's scaling
direction, residual whiteness, warnings and suggestions); the numbers come back
as an :class:`IdentificationResult` (:mod:`.result`, with its plot); and
:mod:`.model_file` writes the identified model file
(:func:`write_identified_model`) and is the one reader of the uncertainty it
states (:func:`read_identified`, also of ``lavctl identify --json`` output).
"""

from .experiments import (
    ADDED_GRAVITY_MOMENT,
    ADDED_INERTIA,
    LedCamera,
    LegExperiment,
    check_distinct_experiments,
    check_distinct_files,
    read_leg_experiment,
)
from .fit import DEFAULT_FREE, DEFAULT_REL_SE_LIMIT, ServoFitProblem, check_identify_dt, check_identify_size, identify
from .identifiability import J_PRIOR_FACTOR, J_RESOLUTION_DEG, ljung_box
from .model_file import (
    IdentifiedFileError,
    IdentifiedParameter,
    IdentifiedUncertainty,
    read_identified,
    write_identified_model,
)
from .result import Combination, ExperimentFit, IdentificationResult, InertiaScale, ParameterEstimate
from .servo_model import MAX_DELAY_S, SYMBOLS, parse_free
from .synthetic import CALIBRATIONS, DEFAULT_SET, PROFILES, calibration_load, synthesize_experiment

__all__ = [
    # experiments
    "read_leg_experiment", "LedCamera", "LegExperiment", "check_distinct_files", "check_distinct_experiments",
    "ADDED_INERTIA", "ADDED_GRAVITY_MOMENT",
    # synthetic experiments
    "synthesize_experiment", "calibration_load", "PROFILES", "DEFAULT_SET", "CALIBRATIONS",
    # the fit
    "identify", "ServoFitProblem", "check_identify_dt", "check_identify_size", "parse_free", "SYMBOLS", "DEFAULT_FREE",
    "DEFAULT_REL_SE_LIMIT", "MAX_DELAY_S",
    "J_PRIOR_FACTOR", "J_RESOLUTION_DEG", "ljung_box",
    # the result
    "IdentificationResult", "ParameterEstimate", "InertiaScale", "Combination", "ExperimentFit",
    # the model file
    "write_identified_model", "read_identified", "IdentifiedUncertainty", "IdentifiedParameter", "IdentifiedFileError",
]

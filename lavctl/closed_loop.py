"""The sampled-data closed loop: the paper's controller flying the vehicle at 1 kHz.

Per control period ``dt`` (the paper's 1 ms): the controller samples the state
and computes the servo and rotor references, which are held (zero-order hold)
while the plant is integrated over the period by :mod:`lavctl.integrator`.
Controller and plant step are one CasADi Function, run as a ``mapaccum`` over
chunks of samples, so no Python code runs per time step. A flight's samples
come back as a :class:`lavctl.flight.FlightResult`.

**Speed.** Where a C compiler is found, the chunk Function is compiled once and
cached by a hash of its source (:func:`lavctl.codegen.compile_function`): a
second run with the same model, allocation and ``dt`` loads the cached library.
The gains are a run-time input of the compiled code (``ClosedLoop.fly(...,
gains=...)``, :meth:`ClosedLoop.with_gains`): a new gain set compiles nothing.
Without a compiler it runs in CasADi's virtual machine, with the same numbers,
more slowly.
"""

from __future__ import annotations

import copy
import math
from typing import Callable

import casadi as ca
import numpy as np

from .bounds import MAX_PLANT_SUBSTEPS, check_samples
from .codegen import FAST_FLAGS, CompileBatch, compile_function
from .controllers.allocation.nlp import NlpAllocation, check_weights
from .controllers.allocation.rules import rule_allocation
from .controllers.attitude import attitude_pry, attitude_rates_pry
from .controllers.sampled import N_GAINS, build_controller, gain_vector
from .dynamics.cog import build_mass_properties
from .dynamics.mechanics import check_stop_step
from .dynamics.plant import N_INPUTS, N_STATES, OMEGA_B, PSI, QUAT, STATE_NAMES, THETA, THETA_DOT, build_plant
from .dynamics.rotor import speed_controller_voltage, trim as rotor_trim
from .dynamics.tunable import TUNABLE_PARAMETERS, nominal_value, symbolic_params, value_vector, with_values
from .dynamics.servo import pd_voltage
from .errors import ModelFileError, SimulationError
from .flight import FlightResult
from .integrator import apply_stops, build_deferred_step
from .sensing import SensorChain
from .vehicle import check_hover_supply, check_hover_thrusts, hover_thrusts
from .params import VehicleParams

__all__ = [
    "AXIS_PATTERN",
    "CHUNK",
    "N_CARRIED",
    "PITCH_LIMIT_RAD",
    "ROLL_LIMIT_RAD",
    "TABLE4",
    "ClosedLoop",
    "simulate",
]

#: Table 4: reference (pitch, roll, yaw) in degrees of each simulation pattern.
TABLE4: dict[int, tuple[float, float, float]] = {
    1: (5.0, 0.0, 0.0),
    2: (0.0, 5.0, 0.0),
    3: (0.0, 0.0, 20.0),
    4: (20.0, 0.0, 0.0),
    5: (0.0, 20.0, 0.0),
    6: (0.0, 25.0, 0.0),
    7: (0.0, 0.0, 10.0),
    8: (0.0, 0.0, 30.0),
}

#: Table 4 pattern of each axis used for its authority bound and nonlinear checks: the
#: smallest step (pitch 5 deg, roll 5 deg, yaw 10 deg).
AXIS_PATTERN: dict[str, int] = {"pitch": 1, "roll": 2, "yaw": 7}

#: A simulation stops with an error when |pitch| exceeds this (Z-Y-X Euler singularity at 90 deg).
PITCH_LIMIT_RAD = math.radians(80.0)

#: A simulation stops with an error when |roll| exceeds this. Roll has no Euler singularity; the bound is
#: where the flight is lost: the rotors thrust along body z, and at 80 deg only cos(80 deg) = 17 % of the
#: thrust holds the height, which would ask 5.8 times the hover thrust; the prototype's rotors give at
#: most about (11.1 V / 5.03 V)^2 = 4.9 times it (supply over hover voltage, thrust ~ speed^2 ~ voltage^2).
#: The same bound as pitch keeps the envelope symmetric; Table 4 flies at most 25 deg.
ROLL_LIMIT_RAD = math.radians(80.0)

#: Samples per call of the compiled chunk Function (its ``mapaccum`` length).
CHUNK = 1000

#: Length of the state carried between samples: the plant state, the joints to
#: stop and the joints at rest (see :func:`lavctl.integrator.build_deferred_step`),
#: the last leg angle references (the allocation's warm start and the servo
#: reference rate's memory) and the derivative filters' states (3). A loop with a
#: computation delay carries its queue of commands after these (:attr:`ClosedLoop.n_carried`).
N_CARRIED = N_STATES + 27


#: Diagnostics per sample after the state (inputs to the rotors' voltages); the sensors' follow.
N_SAMPLE_DIAG = 45

#: Servo commands a frame carries: the eight angle references, then the eight rate references.
N_SERVO_COMMANDS = 16

def _actuator_volts(plant_params, x, applied):
    """The servos' Eq. 6 voltages (through their deadband) and the rotors' speed-controller voltages at the
    sample, as the plant's first stage sees them: (8,), (2,)."""
    servos = [plant_params.servo.yaw] * 4 + [plant_params.servo.roll] * 4
    deadband = 0.0 if plant_params.servo_pwm is None else plant_params.servo_pwm.deadband
    volts = ca.vertcat(*[pd_voltage(servos[j], x[7 + j], x[21 + j], applied[j], applied[8 + j], deadband)
                         for j in range(8)])
    rotor_volts = ca.vertcat(*[speed_controller_voltage(plant_params.rotor, applied[16 + k], x[29 + k])
                               for k in range(2)])
    return volts, rotor_volts


def _with_weights(nlp: NlpAllocation, weights):
    """``nlp`` as the controller calls an allocation, its weights the symbols ``weights`` (16: motion, nominal)."""
    def allocate(params, g_ref, theta_hat, theta_prev):
        return nlp(params, g_ref, theta_hat, theta_prev, weights=(weights[:8], weights[8:]))

    allocate.fore_aft_range = nlp.fore_aft_range  # the yaw torque limit follows the NLP's reach
    return allocate


class ClosedLoop:
    """The controller and plant of one vehicle, built once and flown many times.

    Parameters
    ----------
    vehicle : lavctl.Vehicle
    dt : float
        Control period, s.
    substeps : int
        Integration steps per control period.
    allocation : str, NlpAllocation or callable
        ``"nlp"`` (default: :class:`lavctl.controllers.allocation.nlp.NlpAllocation`
        with its default options and fast solver), ``"rule"`` (Eqs. 15-17), an
        ``NlpAllocation`` with options of your own, or any function with the
        allocation signature of :func:`lavctl.controllers.sampled.build_controller`.
    gains : lavctl.params.Gains, optional
        The gains flown where a flight names none. Default: the model file's (Table 3).
    compile : bool or lavctl.codegen.CompileBatch
        Compile with the system's C compiler where there is one. A
        :class:`~lavctl.codegen.CompileBatch` defers the compile to its ``run()``,
        which compiles every loop it gathered side by side (one compiler per core);
        until then the loop flies CasADi's virtual machine.
    servo_rate_reference : bool
        Send the servos Eq. 6's reference rate from the change of the allocated
        angles (default: zero, as the paper).
    tunable_gains : bool
        Make the gains a run-time input of the compiled loop (default), so that
        ``fly(..., gains=...)`` and :meth:`with_gains` fly any gains with the one
        compile; False compiles ``gains`` in (kept for benchmarks and checks).
    tunable_params : sequence of str
        Physical parameters of the *plant* that are a run-time input of the
        compiled loop (default all of
        :data:`lavctl.dynamics.tunable.TUNABLE_PARAMETERS`), so that
        ``fly(..., params=...)`` flies a vehicle with other values of them with
        the one compile; ``()`` compiles every value in. The controller and
        allocation keep the vehicle's nominal values (the model they were tuned with).
    plant_params : lavctl.params.VehicleParams, optional
        The vehicle as it flies, where it differs from the controller's model
        (``vehicle.params``); default the same. Its values of ``tunable_params``
        are only the defaults of :meth:`fly`'s ``params``; the rest are compiled in.

    Attributes
    ----------
    nlp_allocation : NlpAllocation or None
        The NLP allocation flown (None for the rules or a custom function); its
        flights carry it, for their classification
        (:meth:`FlightResult.classify_allocation`).
    """

    def __init__(self, vehicle, *, dt: float = 1e-3, substeps: int = 1, allocation="nlp",
                 gains=None, compile: "bool | CompileBatch" = True, servo_rate_reference: bool = False,
                 tunable_gains: bool = True, tunable_params=TUNABLE_PARAMETERS, plant_params=None):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) \
                or not 1 <= substeps <= MAX_PLANT_SUBSTEPS:
            raise ValueError(f"substeps must be an integer from 1 to {MAX_PLANT_SUBSTEPS} (each adds a copy of the "
                             f"plant step to the generated code), got {substeps!r}")
        self.vehicle = vehicle
        self.dt = float(dt)
        params = vehicle.params
        self.nlp_allocation = allocation if isinstance(allocation, NlpAllocation) else None
        if isinstance(allocation, str):
            if allocation == "rule":
                alloc_fun = rule_allocation
            elif allocation == "nlp":
                alloc_fun = self.nlp_allocation = NlpAllocation(params)
            else:
                raise ValueError(f"allocation must be 'nlp', 'rule' or a callable, got {allocation!r}")
            self.allocation = allocation
        elif callable(allocation):
            alloc_fun, self.allocation = allocation, getattr(allocation, "__name__", "custom")
        else:
            raise ValueError(f"allocation must be 'nlp', 'rule' or a callable, got {allocation!r}")
        self.parameter_names = tuple(tunable_params)
        unknown = sorted(set(self.parameter_names) - set(TUNABLE_PARAMETERS))
        if unknown or len(set(self.parameter_names)) != len(self.parameter_names):
            raise ValueError(f"tunable_params must be distinct names from TUNABLE_PARAMETERS, "
                             f"got {unknown or 'repeats'}")
        self._plant_base = params if plant_params is None else plant_params
        if not isinstance(self._plant_base, VehicleParams):
            raise ValueError(f"plant_params must be a lavctl.params.VehicleParams, got {plant_params!r}")
        if self.parameter_names:
            plant_params, p_sym = symbolic_params(self._plant_base, self.parameter_names)
        else:
            plant_params, p_sym = self._plant_base, ca.SX(0, 1)
        if self._plant_base.stops is not None:  # a stop that rings too fast for the step is refused
            check_stop_step(self._plant_base, self.dt / substeps)
        self.plant = build_plant(plant_params)
        # The NLP allocation's weights (motion, nominal; 8 each) are run-time inputs too (with the plant's).
        self._weights_sym = ca.SX.sym("allocation_weights", 16) if self.nlp_allocation is not None \
            and tunable_params else None
        #: The NLP allocation's default run-time weights (motion, nominal), or None where they are compiled in.
        self.allocation_weights = None
        if self._weights_sym is not None:
            nlp = self.nlp_allocation
            self.allocation_weights = (np.array(nlp.setup.motion_weight, dtype=float),
                                       np.array(nlp.setup.nominal_weight, dtype=float))
            alloc_fun = _with_weights(nlp, self._weights_sym)
        self.gains = params.gains if gains is None else gains
        self.servo_rate_reference = bool(servo_rate_reference)
        self.tunable_gains = bool(tunable_gains)
        controller = build_controller(params, gains=self.gains, allocation=alloc_fun, dt=self.dt,
                                      servo_rate_reference=self.servo_rate_reference,
                                      tunable_gains=self.tunable_gains)
        advance = build_deferred_step(self.plant, dt=self.dt, substeps=substeps, parameters=p_sym)
        self._etd = advance.etd
        etd_sym = ca.SX(0, 1) if self._etd.symbols is None else self._etd.symbols
        w_sym = ca.SX(0, 1) if self._weights_sym is None else self._weights_sym
        plant_in = [ca.vertcat(p_sym, etd_sym, w_sym)] if self.parameter_names else []
        self.n_plant_inputs = plant_in[0].numel() if plant_in else 0
        # Hover trim of the plant as it is (its masses and rotor coefficients), once per flight.
        cog_x = build_mass_properties(plant_params).cog(ca.SX.zeros(2, 4))[0]
        weight, t_front, t_rear = hover_thrusts(plant_params, cog_x)
        trims = [rotor_trim(plant_params.rotor, t) for t in (t_front, t_rear)]
        self._trim = ca.Function("hover_trim", [p_sym], [ca.vertcat(t_front, t_rear), *(
            ca.vertcat(trims[0][k], trims[1][k]) for k in range(4)), cog_x])

        # Carried from sample to sample: the state before its stop impulse, and the
        # joints to stop and to keep at rest (the impulse is deferred to share work).
        n_queue = self._flight_software(vehicle.params)
        carried = ca.SX.sym("carried", self.n_carried)
        stop, fixed = carried[N_STATES:N_STATES + 8], carried[N_STATES + 8:N_STATES + 16]
        theta_prev = carried[N_STATES + 16:N_STATES + 24]
        rates_prev = carried[N_STATES + 24:N_CARRIED]
        queue = carried[N_CARRIED:N_CARRIED + n_queue]
        sensed = carried[N_CARRIED + n_queue:N_CARRIED + n_queue + self.sensing.n_state]
        frame = carried[N_CARRIED + n_queue + self.sensing.n_state:self.n_carried - self._n_esc]
        esc = carried[self.n_carried - self._n_esc:]
        x = apply_stops(self.plant, carried[:N_STATES], stop, fixed)
        ref = ca.SX.sym("ref", 3)
        gain_in = [ca.SX.sym("gains", N_GAINS)] if self.tunable_gains else []
        noise_in, x_read, sensed_next, sensed_log = self._read_sensors(x, sensed)
        u, att, rates, torque, g_ref, _, _, g_alloc, failed, rates_f = controller(x_read, ref, theta_prev,
                                                                                    rates_prev, *gain_in)
        # What the servos and rotors are sent now: the oldest in the delay's queue, through the servos' frames.
        applied, frame_next = self._servo_link(queue[:N_INPUTS] if self.delay_samples else u, frame)
        applied, esc_next = self._esc_link(applied, esc)
        x_next, stop_next, fixed_next = advance(x, fixed, applied)
        theta = ca.reshape(x[7:15], 4, 2).T  # rows yaw, roll (x holds yaw x 4, then roll x 4)
        # The CoG and voltages logged are the plant's, as it is.
        cog = build_mass_properties(plant_params).cog(theta) if plant_params is not params \
            else vehicle.mass_properties.cog(theta)
        volts, rotor_volts = _actuator_volts(plant_params, x, applied)
        if self.sensing.estimator is not None:  # logged: the true attitude, not the estimate the controller used
            att = attitude_pry(x[QUAT])
        diag = ca.vertcat(x, u, att, rates, torque, g_ref, cog, volts, g_alloc, failed, rotor_volts, *sensed_log)
        self.n_diag = diag.shape[0]
        carried_next = ca.vertcat(x_next, stop_next, fixed_next, u[:8], rates_f,
                                  *([queue[N_INPUTS:], u] if self.delay_samples else []), *sensed_next, *frame_next,
                                  *esc_next)
        loop = ca.Function("lavctl_closed_loop", [carried, ref, *gain_in, *plant_in, *noise_in], [carried_next, diag],
                           ["carried", "ref", *(["gains"] if gain_in else []), *(["plant"] if plant_in else []),
                            *(["noise"] if noise_in else [])], ["carried_next", "y"], {"cse": True})
        xs = ca.SX.sym("x", N_STATES)
        self._rates = ca.Function("rates_pry", [xs], [attitude_rates_pry(xs[QUAT], xs[OMEGA_B])])
        self.step_function = loop  # one period: (carried, ref[, gains][, plant][, noise]) -> (carried_next, sample)
        chunk = loop.mapaccum("lavctl_flight", CHUNK)
        # FAST_FLAGS: -O3 for this processor, the same numbers as a portable build bit for bit, 1.3x the
        # speed of -O1 for 2 s more compile (codegen.FAST_FLAGS).
        self._batch_functions: dict[tuple[int, int], ca.Function] = {}  # (flights, threads) -> mapped chunk
        if isinstance(compile, CompileBatch):
            self._chunk, self.backend = chunk, "casadi-vm"
            compile.add(chunk, FAST_FLAGS, self._compiled)
        else:
            self._chunk, self.backend = (compile_function(chunk, flags=FAST_FLAGS) if compile else (chunk, "casadi-vm"))

    def _flight_software(self, params) -> int:
        """Set the flight software's timing and sensors; the length of the commands' queue carried.

        The computation delay (params.Timing): the commands wait in a queue of ``delay_samples``
        periods, carried after the rest; the plant takes the oldest. The gyro's low-pass
        (params.Sensors), the sensors' errors and the estimator: lavctl.sensing's chain, its state
        carried after the queue.
        """
        self.delay_samples = 0 if params.timing is None else params.timing.delay_samples
        self.sensing = SensorChain(params, self.dt)
        self.gyro_pole = self.sensing.gyro_pole
        n_queue = self.delay_samples * N_INPUTS
        self.servo_pwm = params.servo_pwm
        self.frame_periods = 1 if self.servo_pwm is None else self._frame_periods(params)
        n_frame = N_SERVO_COMMANDS + 1 if self.frame_periods > 1 else 0
        self.esc = params.esc
        self._n_esc = 0 if self.esc is None else 2
        self.n_carried = N_CARRIED + n_queue + self.sensing.n_state + n_frame + self._n_esc
        return n_queue

    def _read_sensors(self, x, sensed):
        """What the flight software reads (lavctl.sensing): ``(noise inputs, x_read, carried on, logged)``.

        Logged after the rest of a sample: the gyro's reading (with an ``[imu]``), then the estimated
        attitude (with an ``[estimator]``).
        """
        noise_in = [ca.SX.sym("noise", self.sensing.n_noise)] if self.sensing.n_noise else []
        if self.sensing.reads_true_state:
            return noise_in, x, [], []
        x_read, sensed_next, gyro_read, quat_used = self.sensing.read(x, sensed, *(noise_in or [ca.SX.zeros(0)]))
        logged = ([gyro_read] if self.sensing.imu is not None else []) + \
            ([attitude_pry(quat_used)] if self.sensing.estimator is not None else [])
        return noise_in, x_read, [sensed_next], logged

    def _frame_periods(self, params) -> int:
        """Control periods per servo frame; a frame rate no whole number of periods makes is refused."""
        try:
            return params.servo_pwm.frame_periods(self.dt)
        except ValueError as exc:
            raise ModelFileError(params.path, "servo_pwm.frame_rate", str(exc)) from None

    def _esc_link(self, commands, esc):
        """The rotors' speed references as their speed controllers act on them (:class:`lavctl.params.Esc`):
        ``e[k] = c e[k-1] + (1 - c) r[k]``; and the lag's state carried on."""
        if self.esc is None:
            return commands, []
        c = self.esc.pole(self.dt)
        lagged = c * esc + (1 - c) * commands[N_SERVO_COMMANDS:]
        return ca.vertcat(commands[:N_SERVO_COMMANDS], lagged), [lagged]

    def _servo_link(self, commands, frame):
        """The servos' references as sent (:class:`lavctl.params.ServoPwm`) and the frame state carried on.

        The angle references are rounded to the pulse's resolution; a frame starts every
        :attr:`frame_periods` samples (the first at the first sample) and the servos hold its
        references until the next. The rotors' commands pass as they are.
        """
        pwm = self.servo_pwm
        if pwm is None:
            return commands, []
        angles = commands[:8]
        if pwm.resolution > 0:
            angles = pwm.resolution * ca.floor(angles / pwm.resolution + 0.5)
        refs = ca.vertcat(angles, commands[8:N_SERVO_COMMANDS])
        if self.frame_periods == 1:
            return ca.vertcat(refs, commands[N_SERVO_COMMANDS:]), []
        held, count = frame[:N_SERVO_COMMANDS], frame[N_SERVO_COMMANDS]
        refs = ca.if_else(count < 0.5, refs, held)
        count_next = ca.if_else(count > self.frame_periods - 1.5, 0.0, count + 1.0)
        return ca.vertcat(refs, commands[N_SERVO_COMMANDS:]), [refs, count_next]

    def _compiled(self, chunk: ca.Function, backend: str) -> None:
        """A :class:`~lavctl.codegen.CompileBatch` hands back the compiled chunk."""
        self._chunk, self.backend = chunk, backend
        self._batch_functions.clear()

    def with_gains(self, gains) -> "ClosedLoop":
        """This loop flying ``gains`` by default, sharing its compiled code (no compile).

        Raises
        ------
        ValueError
            If the loop was built with ``tunable_gains=False``.
        """
        self._gain_block(gains)  # refuses before copying
        other = copy.copy(self)
        other.gains = gains
        return other

    def _gain_block(self, gains) -> np.ndarray:
        """The (CHUNK, N_GAINS) run-time gain input of one chunk: the same gains at every sample."""
        if gains is not None and not self.tunable_gains and gains != self.gains:
            raise ValueError("this loop has its gains compiled in (tunable_gains=False); build one with "
                             "tunable_gains=True to fly other gains")
        vector = np.asarray(gain_vector(self.gains if gains is None else gains, self.dt), dtype=float)
        if not np.all(np.isfinite(vector)):  # negative gains stay allowed: a deliberately unstable loop flies
            raise ValueError(f"gains must be finite, got {gains!r}")
        return np.ascontiguousarray(np.broadcast_to(vector, (CHUNK, N_GAINS)))

    def _weights(self, weights) -> np.ndarray:
        """The NLP allocation's run-time weights: (motion, nominal), each a number or 8, per rad^2."""
        if self._weights_sym is None:
            if weights is not None:
                raise ValueError("allocation_weights need the NLP allocation with tunable parameters; this loop "
                                 f"flies {self.allocation!r} with its values compiled in")
            return np.zeros(0)
        if weights is None:
            weights = self.allocation_weights
        try:
            motion, nominal = weights
        except (TypeError, ValueError):
            raise ValueError(f"allocation_weights must be (motion, nominal), each a number or 8, got {weights!r}") \
                from None
        return np.concatenate(check_weights(motion, nominal))  # the checks AllocationOptions' weights get

    def _physical(self, params, weights=None) -> tuple[VehicleParams, np.ndarray]:
        """The plant parameters flown and the run-time input vector that says them (empty if compiled in).

        Raises
        ------
        ValueError
            If ``params`` differ from the loop's vehicle in a value that is compiled in.
        """
        nominal = self._plant_base
        if params is None or params is nominal:
            params = nominal
        else:
            if not isinstance(params, VehicleParams):
                raise ValueError(f"params must be a lavctl.params.VehicleParams, got {type(params).__name__}")
            fixed = with_values(params, {n: nominal_value(nominal, n) for n in self.parameter_names})
            if params.gains != nominal.gains:
                raise ValueError("params carry other gains than the loop's vehicle; the plant's params do not set "
                                 "the gains flown: give them as gains=")
            for section in ("environment", "body", "leg", "servo", "rotor"):
                if getattr(fixed, section) != getattr(nominal, section):
                    raise ValueError(f"params differ from the loop's vehicle in {section}.* values that are compiled "
                                     f"in; vary only tunable_params ({len(self.parameter_names)} names)")
        w = self._weights(weights)
        if not self.parameter_names:
            return params, np.zeros(0)
        values = np.array(value_vector(params, self.parameter_names), dtype=float)
        if not np.all(np.isfinite(values)):
            raise ValueError("plant parameters must be finite")
        return params, np.concatenate([values, self._etd.values(values), w])

    def hover(self, params=None) -> dict:
        """The plant's hover trim for ``params`` (default the vehicle's): thrust (N), speed (rad/s), rpm,
        current (A) and voltage (V) of the front and rear rotor, from the one compiled trim.

        Raises
        ------
        lavctl.errors.ModelFileError
            If a rotor would need more than the supply to hover, or the CoG is not between the rotors.
        """
        params, inputs = self._physical(params)
        p = inputs[:len(self.parameter_names)]
        thrust, speed, rpm, current, voltage, cog_x = (np.asarray(v, dtype=float).ravel() for v in self._trim(p))
        check_hover_thrusts(params, thrust, float(cog_x[0]))  # the checks every command's trim makes
        check_hover_supply(params, voltage, current, rpm)
        return {"thrust": thrust, "speed": speed, "rpm": rpm, "current": current, "voltage": voltage}

    def initial_state(self, params=None) -> np.ndarray:
        """Hover trim: level, legs at 0 and at rest, rotors at their trim speed and current.

        ``params`` (default the vehicle's) is the plant flown (see :meth:`fly`).
        """
        if (params is None or params is self.vehicle.params) and self._plant_base is self.vehicle.params:
            trim = self.vehicle.hover_trim()  # its checks and warnings, as every command relies on them
            speed, current = trim.speed, trim.current
        else:
            trim = self.hover(params)
            speed, current = trim["speed"], trim["current"]
        x0 = np.zeros(N_STATES)
        x0[QUAT] = (1.0, 0.0, 0.0, 0.0)
        x0[29:31] = speed
        x0[39:41] = current
        return x0

    def fly(self, reference, duration: float, *, x0=None,
            progress: Callable[[float], None] | None = None, gains=None, params=None,
            allocation_weights=None, seed: int = 0) -> FlightResult:
        """Fly a constant attitude reference from hover.

        Parameters
        ----------
        reference : array_like (3,)
            (pitch, roll, yaw), rad; the step is applied at t = 0.
        duration : float
            s.
        x0 : array_like (41,), optional
            Initial state; default :meth:`initial_state`.
        progress : callable, optional
            Called with the fraction done after each chunk of samples.
        gains : lavctl.params.Gains, optional
            The gains to fly (default the loop's ``gains``); no compile.
        params : lavctl.params.VehicleParams, optional
            The plant flown, default the vehicle's; it may differ from the
            vehicle only in ``tunable_params`` (no compile), e.g.
            ``lavctl.dynamics.tunable.with_values(vehicle.params, {"body.mass": 0.9})``.
            The controller keeps the vehicle's nominal model.
        allocation_weights : (motion, nominal), optional
            The NLP allocation's weights, each a number or 8 (per joint), per
            rad^2; default its options' (:class:`AllocationOptions`); no compile.
        seed : int
            The sensors' noise and per-flight errors (:mod:`lavctl.sensing`), drawn from
            ``numpy.random.default_rng(seed)``: one seed, one flight, bit for bit. A model
            without noisy sensors ignores it.

        Raises
        ------
        SimulationError
            If the state becomes non-finite, the pitch nears +-90 deg or the roll
            passes +-80 deg (:data:`PITCH_LIMIT_RAD`, :data:`ROLL_LIMIT_RAD`).
        """
        raw = np.asarray(reference)
        # A bool or complex array is no angle (NumPy would cast True to 1 rad, and fail on 1j in its own words).
        if raw.dtype.kind not in "iuf":
            raise ValueError(f"reference must be three finite angles (pitch, roll, yaw) in rad, got {reference!r}")
        ref = raw.astype(float)
        if ref.shape != (3,) or not np.all(np.isfinite(ref)):
            raise ValueError(f"reference must be three finite angles (pitch, roll, yaw) in rad, got {reference!r}")
        if abs(ref[0]) >= PITCH_LIMIT_RAD:
            raise ValueError(
                f"pitch reference {math.degrees(ref[0]):g} deg is at or beyond the "
                f"{math.degrees(PITCH_LIMIT_RAD):g} deg "
                "limit of the Z-Y-X attitude (singular at 90 deg)"
            )
        if abs(ref[1]) >= ROLL_LIMIT_RAD:
            raise ValueError(
                f"roll reference {math.degrees(ref[1]):g} deg is at or beyond the {math.degrees(ROLL_LIMIT_RAD):g} deg "
                "limit of the flight envelope (the thrust no longer holds the height)"
            )
        if isinstance(duration, bool) or not (isinstance(duration, (int, float)) and math.isfinite(duration)
                                              and duration > 0):
            raise ValueError(f"duration must be a positive finite number of seconds, got {duration!r}")
        if duration < self.dt * (1 - 1e-9):
            raise ValueError(f"duration {duration:g} s is shorter than one control period ({self.dt:g} s)")
        check_samples(duration, self.dt)  # before any array is made
        n = max(1, int(round(duration / self.dt)))
        return self._fly(np.broadcast_to(ref, (n, 3)), x0, progress, ref, gains=gains, params=params,
                         weights=allocation_weights, seed=seed)

    def fly_trajectory(self, references, *, x0=None, progress: Callable[[float], None] | None = None,
                       gains=None, params=None, allocation_weights=None, seed: int = 0) -> FlightResult:
        """Fly a reference that changes from sample to sample.

        Parameters
        ----------
        references : array_like (n, 3)
            (pitch, roll, yaw) reference of each sample, rad; one sample per ``dt``.
        gains : lavctl.params.Gains, optional
            The gains to fly (default the loop's ``gains``); no compile.
        params : lavctl.params.VehicleParams, optional
            The plant flown (see :meth:`fly`).
        allocation_weights : (motion, nominal), optional
            As for :meth:`fly`.
        seed : int
            As for :meth:`fly`.

        Returns
        -------
        FlightResult
            With ``reference`` the last sample's and ``reference_samples`` all of them.
        """
        refs = np.asarray(references, dtype=float)
        if refs.ndim != 2 or refs.shape[1] != 3 or refs.shape[0] < 1 or not np.all(np.isfinite(refs)):
            raise ValueError(f"references must be an (n, 3) array of finite angles in rad, got shape {refs.shape}")
        if np.max(np.abs(refs[:, 0])) >= PITCH_LIMIT_RAD:
            raise ValueError(f"a pitch reference reaches the {math.degrees(PITCH_LIMIT_RAD):g} deg limit")
        if np.max(np.abs(refs[:, 1])) >= ROLL_LIMIT_RAD:
            raise ValueError(f"a roll reference reaches the {math.degrees(ROLL_LIMIT_RAD):g} deg limit")
        return self._fly(refs, x0, progress, refs[-1].copy(), reference_samples=refs.copy(), gains=gains,
                         params=params, weights=allocation_weights, seed=seed)

    def _fly(self, refs_all: np.ndarray, x0, progress, ref, reference_samples=None, gains=None,
             params=None, weights=None, seed: int = 0) -> FlightResult:
        n = refs_all.shape[0]
        rng = self._generator(seed)
        gain_block = self._gain_block(gains)
        params, plant_values = self._physical(params, weights)
        x = self.initial_state(params) if x0 is None else np.asarray(x0, dtype=float).copy()
        if x.shape != (N_STATES,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x0 must be {N_STATES} finite numbers, got shape {x.shape}")
        carried = self._initial_carried(x, gain_block, plant_values, rng)
        # CasADi stores matrices column-major, so an (n_out, CHUNK) output is a
        # C-ordered (CHUNK, n_out) array: the chunk writes its samples straight
        # into rows of `samples` through a buffer, with no DM conversion (which
        # cost a tenth of the VM's run time).
        n_chunks = -(-n // CHUNK)
        samples = np.empty((n_chunks * CHUNK, self.n_diag))
        carried_out = np.empty((CHUNK, self.n_carried))
        refs = np.zeros((CHUNK, 3))
        buf, evaluate = self._chunk.buffer()
        buf.set_arg(1, memoryview(refs))
        if self.tunable_gains:
            buf.set_arg(2, memoryview(gain_block))
        if self.parameter_names:
            plant_block = np.ascontiguousarray(np.broadcast_to(plant_values, (CHUNK, plant_values.size)))
            buf.set_arg(2 + self.tunable_gains, memoryview(plant_block))
        noise = np.zeros((CHUNK, self.sensing.n_noise))
        if self.sensing.n_noise:
            buf.set_arg(2 + self.tunable_gains + bool(self.parameter_names), memoryview(noise))
        buf.set_res(0, memoryview(carried_out))
        for start in range(0, n, CHUNK):
            stop = min(start + CHUNK, n)
            refs[: stop - start] = refs_all[start:stop]
            if self.sensing.n_noise:
                noise[:] = self.sensing.noise(rng, CHUNK)  # a whole chunk's, so a flight's length changes no draw
            buf.set_arg(0, memoryview(carried))
            buf.set_res(1, memoryview(samples[start:start + CHUNK]))
            evaluate()
            m = stop - start
            self._check(carried_out[:m, :N_STATES].T, start)
            carried = carried_out[m - 1].copy()
            if progress is not None:
                progress(stop / n)
        samples = samples[:n]
        return self._result(samples[:, :N_STATES], samples[:, N_STATES:], ref, reference_samples, params)

    def fly_batch(self, references, duration: float, *, gains=None, params=None, x0=None,
                  threads: int = 2, seeds=None) -> list[FlightResult]:
        """Fly many constant references, gain sets and plants at once, across ``threads`` threads.

        The compiled chunk is mapped over the flights (CasADi ``map`` with
        ``"thread"``), so one call into the compiled code advances every flight by a
        chunk; each flight is, bit for bit, the one :meth:`fly` flies. Sweeps
        (:mod:`lavctl.exploration`) fly their cases in worker processes instead,
        which also survive a crash and take cases of different durations; this is
        for a batch inside one process.

        Parameters
        ----------
        references : array_like (n, 3)
            (pitch, roll, yaw) reference of each flight, rad.
        duration : float
            s, the same for every flight.
        gains : sequence of n lavctl.params.Gains, optional
            Default the loop's gains for every flight.
        params : sequence of n lavctl.params.VehicleParams, optional
            The plant of each flight (see :meth:`fly`); default the vehicle's.
        x0 : array_like (N_STATES,) or (n, N_STATES), optional
            The initial state of every flight, or of each (as :meth:`fly`'s ``x0``); default each
            plant's hover trim.
        threads : int
            Threads the map runs on.
        seeds : sequence of n int, optional
            Each flight's seed (as :meth:`fly`'s); default 0 for every flight.

        Raises
        ------
        SimulationError
            If any flight diverges or leaves the envelope (the first one found, by index).
        """
        refs = np.asarray(references, dtype=float)
        if refs.ndim != 2 or refs.shape[1] != 3 or refs.shape[0] < 1 or not np.all(np.isfinite(refs)):
            raise ValueError(f"references must be an (n, 3) array of finite angles in rad, got shape {refs.shape}")
        m = refs.shape[0]
        gains = [None] * m if gains is None else list(gains)
        if len(gains) != m:
            raise ValueError(f"give one gain set per flight: {m} references, {len(gains)} gain sets")
        params = [None] * m if params is None else list(params)
        if len(params) != m:
            raise ValueError(f"give one parameter set per flight: {m} references, {len(params)} parameter sets")
        physical = [self._physical(p) for p in params]
        if not (isinstance(threads, int) and threads >= 1):
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        check_samples(duration, self.dt)
        n = max(1, int(round(duration / self.dt)))
        key = (m, threads)
        if key not in self._batch_functions:
            self._batch_functions[key] = self._chunk.map(m, "thread", threads)
        batch = self._batch_functions[key]
        if x0 is not None:
            x0 = np.asarray(x0, dtype=float)
            if x0.shape == (N_STATES,):
                x0 = np.broadcast_to(x0, (m, N_STATES))
            if x0.shape != (m, N_STATES) or not np.all(np.isfinite(x0)):
                raise ValueError(f"x0 must be {N_STATES} finite numbers, or {m} rows of them, got shape {x0.shape}")
        seeds = [0] * m if seeds is None else list(seeds)
        if len(seeds) != m:
            raise ValueError(f"give one seed per flight: {m} references, {len(seeds)} seeds")
        rngs = [self._generator(seed) for seed in seeds]
        rows = []
        for i, ((p, values), g) in enumerate(zip(physical, gains)):
            x = self.initial_state(p) if x0 is None else x0[i].copy()
            rows.append(self._initial_carried(x, self._gain_block(g), values, rngs[i]))
        carried = np.stack(rows)
        # Column-major (rows, CHUNK * m) inputs and outputs are C-ordered (m, CHUNK, rows) arrays.
        refs_in = np.ascontiguousarray(np.repeat(refs[:, None, :], CHUNK, axis=1))
        gains_in = np.stack([self._gain_block(g) for g in gains])
        carried_out = np.empty((m, CHUNK, self.n_carried))
        chunk_out = np.empty((m, CHUNK, self.n_diag))
        n_chunks = -(-n // CHUNK)
        samples = np.empty((m, n_chunks * CHUNK, self.n_diag))
        buf, evaluate = batch.buffer()
        buf.set_arg(1, memoryview(refs_in))
        if self.tunable_gains:
            buf.set_arg(2, memoryview(gains_in))
        if self.parameter_names:
            plant_in = np.ascontiguousarray(np.stack([np.broadcast_to(v, (CHUNK, v.size)) for _, v in physical]))
            buf.set_arg(2 + self.tunable_gains, memoryview(plant_in))
        noise = np.zeros((m, CHUNK, self.sensing.n_noise))
        if self.sensing.n_noise:
            buf.set_arg(2 + self.tunable_gains + bool(self.parameter_names), memoryview(noise))
        buf.set_res(0, memoryview(carried_out))
        buf.set_res(1, memoryview(chunk_out))
        for start in range(0, n, CHUNK):
            k = min(start + CHUNK, n) - start
            for i in range(m if self.sensing.n_noise else 0):
                noise[i] = self.sensing.noise(rngs[i], CHUNK)
            buf.set_arg(0, memoryview(carried))
            evaluate()
            samples[:, start:start + CHUNK] = chunk_out
            for i in range(m):
                self._check(carried_out[i, :k, :N_STATES].T, start)
            carried = np.ascontiguousarray(carried_out[:, k - 1])
        return [self._result(samples[i, :n, :N_STATES], samples[i, :n, N_STATES:], refs[i].copy(), None,
                             physical[i][0]) for i in range(m)]

    def _generator(self, seed) -> np.random.Generator | None:
        """The flight's random numbers (None for a model with no noisy sensor)."""
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a whole number, 0 or more, got {seed!r}")
        return np.random.default_rng(int(seed)) if self.sensing.n_noise else None

    def _initial_carried(self, x: np.ndarray, gain_block, plant_values, rng=None) -> np.ndarray:
        """What the first sample carries in from ``x``: nothing to stop, joints with a zero rate at rest, the
        allocation's warm start the legs' pose, the derivative filters settled at the initial rates, the
        delay's queue (if any) full of the commands that hold the hover (those for a zero reference), the
        gyro's filter (if any) settled at the initial body rates, the servos' frame (if any) to start, and the
        speed controllers' lag (if any) settled at the rotors' initial speeds."""
        rates0 = np.asarray(self._rates(x)).ravel()
        carried = np.concatenate([x, np.zeros(8), (x[THETA_DOT] == 0).astype(float), x[THETA], rates0])
        sensed = self.sensing.initial(x, rng)  # the filters settled, the flight's draws, the estimate
        # The servos' frame (if any): the first sample starts one, so what is held before it is never sent.
        tail = np.concatenate([sensed, np.zeros(N_SERVO_COMMANDS + 1 if self.frame_periods > 1 else 0),
                               x[PSI] if self.esc is not None else np.zeros(0)])  # the lag settled at the speeds
        if not self.delay_samples:
            return np.concatenate([carried, tail])
        probe = np.concatenate([carried, np.zeros(self.delay_samples * N_INPUTS), tail])
        args = [probe, np.zeros(3), *([np.atleast_2d(gain_block)[0]] if self.tunable_gains else []),
                *([plant_values] if self.parameter_names else []),
                *([np.zeros(self.sensing.n_noise)] if self.sensing.n_noise else [])]
        hover = np.asarray(self.step_function(*args)[1], dtype=float).ravel()[N_STATES:N_STATES + N_INPUTS]
        return np.concatenate([carried, np.tile(hover, self.delay_samples), tail])

    def _check(self, xs: np.ndarray, start: int) -> None:
        bad = ~np.all(np.isfinite(xs), axis=0)
        if bad.any():
            k = int(np.argmax(bad))
            names = [STATE_NAMES[i] for i in np.flatnonzero(~np.isfinite(xs[:, k]))][:4]
            raise SimulationError(
                f"simulation diverged at t = {(start + k + 1) * self.dt:.3f} s: non-finite {', '.join(names)}"
            )
        q = xs[3:7]
        pitch = np.arcsin(np.clip(2 * (q[0] * q[2] - q[1] * q[3]), -1.0, 1.0))
        roll = np.arctan2(2 * (q[2] * q[3] + q[0] * q[1]), 1 - 2 * (q[1] ** 2 + q[2] ** 2))
        for name, angle, limit, why in (
                ("pitch", pitch, PITCH_LIMIT_RAD, "is near the Z-Y-X singularity at 90 deg"),
                ("roll", roll, ROLL_LIMIT_RAD, f"is beyond {math.degrees(ROLL_LIMIT_RAD):g} deg "
                                               "(the thrust no longer holds the height)")):
            over = np.abs(angle) > limit
            if over.any():
                k = int(np.argmax(over))
                raise SimulationError(f"attitude left the flight envelope at t = {(start + k + 1) * self.dt:.3f} s: "
                                      f"{name} {math.degrees(angle[k]):.1f} deg {why}")

    def _result(self, states, diags, ref, reference_samples=None, params=None) -> FlightResult:
        params = self._plant_base if params is None else params
        n = states.shape[0]
        u = diags[:, :18]
        attitude = diags[:, 18:21].copy()
        attitude[:, 2] = np.unwrap(attitude[:, 2])  # yaw is continuous across +-180 deg
        psi, psi_ref = states[:, 29:31], u[:, 16:18]
        return FlightResult(
            t=np.arange(n) * self.dt,
            reference=ref,
            attitude=attitude,
            rates=diags[:, 21:24],
            theta=states[:, 7:15],
            theta_ref=u[:, :8],
            psi=psi,
            psi_ref=psi_ref,
            cog=diags[:, 29:32],
            cog_ref=diags[:, 27:29],
            torque=diags[:, 24:27],
            servo_voltage=diags[:, 32:40],
            servo_current=states[:, 31:39],
            states=states,
            cog_alloc=diags[:, 40:42],
            alloc_failed=diags[:, 42] > 0.5,
            reference_samples=reference_samples,
            allocation=self.allocation,
            backend=self.backend,
            dt=self.dt,
            rotor_voltage=diags[:, 43:45],
            params=params,
            nlp_allocation=self.nlp_allocation,
            gyro=diags[:, N_SAMPLE_DIAG:N_SAMPLE_DIAG + 3] if self.sensing.imu is not None else None,
            attitude_estimate=self._estimate(diags),
        )

    def _estimate(self, diags: np.ndarray) -> np.ndarray | None:
        """The attitude the estimator gave the controller (yaw unwrapped), or None without one."""
        if self.sensing.estimator is None:
            return None
        start = N_SAMPLE_DIAG + (3 if self.sensing.imu is not None else 0)
        estimate = diags[:, start:start + 3].copy()
        estimate[:, 2] = np.unwrap(estimate[:, 2])
        return estimate


def simulate(vehicle, *, reference=None, pattern: int | None = None, duration: float = 5.0,
             dt: float = 1e-3, allocation="nlp", gains=None, progress=None, compile: bool = True,
             seed: int = 0) -> FlightResult:
    """Fly one attitude step with the paper's controller.

    Give either ``pattern`` (1-8, Table 4) or ``reference`` ((pitch, roll, yaw) in
    rad). Builds the closed loop on every call; scripts that fly many times
    should make one :class:`ClosedLoop` and call its ``fly``. ``gains``
    (:class:`lavctl.params.Gains`) default to the model file's (Table 3).

    Parameters
    ----------
    vehicle : lavctl.Vehicle
    reference : array_like (3,), optional
        (pitch, roll, yaw) reference, rad.
    pattern : int, optional
        A Table 4 pattern, 1-8.
    duration : float
        Flight time, s.
    dt : float
        Control period, s.
    allocation : {"nlp", "rule"} or allocation object
    gains : lavctl.Gains, optional
    progress : callable, optional
        ``progress(fraction)`` as the flight goes.
    compile : bool
        Compile the closed loop to C (cached) rather than run CasADi's virtual machine.
    seed : int
        The sensors' noise (:meth:`ClosedLoop.fly`).

    Returns
    -------
    lavctl.FlightResult
    """
    if (pattern is None) == (reference is None):
        raise ValueError("give exactly one of pattern (1-8) or reference")
    if pattern is not None:
        if pattern not in TABLE4:
            raise ValueError(f"unknown pattern {pattern!r}: Table 4 has patterns 1-8")
        reference = np.radians(TABLE4[pattern])
    loop = ClosedLoop(vehicle, dt=dt, allocation=allocation, gains=gains, compile=compile)
    return loop.fly(reference, duration, progress=progress, seed=seed)

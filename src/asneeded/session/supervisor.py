"""The safety supervisor: every torque command to every device passes through it.

One :class:`SafetySupervisor` watches N independent units (joints, or virtual patients stepping
together) and turns each commanded torque into the torque that may be sent. Per tick it checks,
for every unit, in this order of priority:

1. ``WATCHDOG``: the sample is older than ``watchdog_timeout_s`` on the supervisor's clock (or
   ahead of it by more than that, or has no timestamp): communication is lost or the clocks
   disagree, so the sample is not trusted;
1b. ``DEVICE_FAULT``: the device says it has latched a fault of its own (its host-timeout
   watchdog, a sensor or encoder check; a real device reports it in its samples' status);
2. ``NONFINITE_SENSOR``: position or velocity is NaN/Inf;
3. ``POSITION_LIMIT``: position outside [position_min_rad, position_max_rad];
4. ``VELOCITY_LIMIT``: |velocity| > velocity_max_rad_s;
4b. ``THERMAL``: the motor's i2t heat E exceeds ``thermal_capacity_nm2s`` (Q), where every tick
   E <- max(0, E + (tau_prev² - tau_c²) dt), tau_prev the torque sent on the previous tick,
   tau_c = ``thermal_continuous_nm`` (the torque the motor holds for ever) and dt the time since
   the previous tick; a THERMAL fault resets only once E <= Q/2 (the motor has cooled);
5. ``NONFINITE_COMMAND``: the commanded torque is NaN/Inf (it never reaches the output);
6. torque saturation: |command| > torque_max_nm is clamped to ±torque_max_nm (one ``CLAMPED``
   event per episode); an episode lasting ``saturation_fault_s`` or longer is the fault
   ``TORQUE_SATURATION``.

The state machine of each unit (codes of :class:`SupervisorState`)::

    OK ──fault──────────────────> FAULT_FADING ──torque reached 0──> FAULT ──reset()──> OK
    OK ──stop()──> FADING_STOP ──torque reached 0──> STOPPED ──reset()──> OK
                   FADING_STOP ──fault (keeps the fade)──> FAULT_FADING
                                                   STOPPED ──fault──> FAULT

A fade is linear in time, from the torque last sent before the trip to zero over
``fade_time_s`` (zero on the tripping tick when ``fade_time_s`` is 0); while fading the command is
ignored. FAULT is latched: the output stays exactly 0 until :meth:`SafetySupervisor.reset`, which
is refused while the cause persists. Command checks (5, 6) apply only in OK, where the command
would reach the device; sensor checks (1-4b) apply in OK, FADING_STOP and STOPPED, so a joint that
leaves its range while stopped is recorded as a fault too. Every trip is exactly one event.

Units: position in rad, velocity in rad/s, torque in N·m, time in s. Limits given in degrees:
:meth:`SupervisorLimits.from_degrees`.

This is research software, not a certified medical device, and the operator stop
(:meth:`SafetySupervisor.stop`) is not an emergency stop: an emergency stop is a hardware circuit
that removes power from the actuators independently of this software.

Layout (design.md, "Parameters versus state"): the limits are a validated, immutable
:class:`SupervisorLimits`; the state is one packed float array (one row per quantity, one column
per unit) advanced in place by the compiled kernel :func:`supervise_tick`, one tick per call.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from asneeded._validation import ParameterError

__all__ = [
    "EventKind",
    "FaultCause",
    "ResetRefusedError",
    "SafetySupervisor",
    "SupervisorEvent",
    "SupervisorLimits",
    "SupervisorState",
    "log_events",
    "supervise_tick",
]


class SupervisorState(IntEnum):
    """State of one supervised unit (the int codes used in the state arrays)."""

    OK = 0  # commands pass (clamped to ±torque_max)
    FADING_STOP = 1  # operator stop: torque fading to zero, then STOPPED
    STOPPED = 2  # after an operator stop: output 0 until reset()
    FAULT_FADING = 3  # a fault: torque fading to zero from the last torque sent, then FAULT
    FAULT = 4  # latched fault: output exactly 0 until reset(), refused while the cause persists


class FaultCause(IntEnum):
    """Why a unit left OK (``NONE`` while OK)."""

    NONE = 0
    POSITION_LIMIT = 1
    VELOCITY_LIMIT = 2
    TORQUE_SATURATION = 3  # the command stayed beyond torque_max for saturation_fault_s
    NONFINITE_COMMAND = 4  # NaN/Inf torque command
    NONFINITE_SENSOR = 5  # NaN/Inf position or velocity
    WATCHDOG = 6  # stale sample (communication fault)
    OPERATOR_STOP = 7
    DEVICE_FAULT = 8  # the device latched a fault of its own and holds its motors safe
    THERMAL = 9  # the motor's i2t thermal limit (heat beyond thermal_capacity_nm2s)
    # Found by the device only (its own safety state machine, firmware/core/asn_safety.c); the
    # host never raises them, but the one table of causes (firmware/core/asn_causes.h) has them.
    ENCODER_JUMP = 10  # the angle moved further in one tick than the joint can
    BAD_FRAMES = 11  # too many malformed frames from the host


class EventKind(IntEnum):
    """What an event records. Only ``FAULT`` is a fault; ``CLAMPED`` leaves the unit OK."""

    FAULT = 1  # a trip: the unit fades to FAULT (latched)
    CLAMPED = 2  # the command exceeded torque_max and was clamped (once per saturation episode)
    STOP = 3  # operator stop requested
    RESET = 4  # operator reset back to OK


# Int codes for the kernel (numba freezes module-level ints at compile time).
_OK, _FADING_STOP, _STOPPED, _FAULT_FADING, _FAULT = (int(s) for s in SupervisorState)
_NONE = int(FaultCause.NONE)
_POSITION, _VELOCITY, _SATURATION = 1, 2, 3
_NONFINITE_COMMAND, _NONFINITE_SENSOR, _WATCHDOG, _OPERATOR_STOP, _DEVICE = 4, 5, 6, 7, 8
_THERMAL = 9
_EV_FAULT, _EV_CLAMPED = int(EventKind.FAULT), int(EventKind.CLAMPED)

# Rows of the packed arrays, one column per unit. Parameters (read only):
P_MIN, P_MAX, V_MAX, T_MAX, FADE, WDOG, SAT, TH_C, TH_Q = range(9)
N_PARAM_ROWS = 9
# State, advanced in place every tick (NaN = not set):
STATE, CAUSE, LAST_OUT, FADE_T0, FADE_TAU0, FADE_END, SAT_T0 = range(7)
LAST_AGE, LAST_POS, LAST_VEL, LAST_CMD, LAST_DEV = range(7, 12)  # inputs, for reset() checks
THERMAL_E, LAST_T = 12, 13  # i2t heat (N²·m²·s, 0 = cold) and the last tick's clock (s)
N_STATE_ROWS = 14
FADE_TOLERANCE_S = 1e-9  # a fade this close to its end is over (see fade_torque)
# This tick's inputs (read only):
IN_SAMPLE_T, IN_POS, IN_VEL, IN_CMD, IN_DEVICE = range(5)  # IN_DEVICE: the device's fault code
N_IN_ROWS = 5
# This tick's new events (written every tick; kind 0 = none):
EV_KIND, EV_CAUSE, EV_VALUE, EV_LIMIT = range(4)
# An event log (one column per event, in the order the kernel met them): the event's clock time
# and unit, its row of the tick's events and what its message needs of the state right after it.
(
    LOG_TIME, LOG_UNIT, LOG_KIND, LOG_CAUSE, LOG_VALUE, LOG_LIMIT,
    LOG_STATE, LOG_POS, LOG_FADE_T0, LOG_FADE_TAU0,
) = range(10)  # fmt: skip
N_LOG_ROWS = 10


# ---------------------------------------------------------------------------------------------
# Limits (parameters)


def _degrees(rad: float) -> str:
    return f"{math.degrees(rad):.3g}°"


def _unit_array(
    name: str, value: ArrayLike, n: int, *, allow_inf: bool = False
) -> NDArray[np.float64]:
    """``value`` as a read-only float array of length ``n`` (a scalar is broadcast).

    With ``allow_inf`` +inf is accepted (a limit that is off), and so is None, meaning +inf
    (what :meth:`SupervisorLimits.to_dict` writes for it: JSON has no infinity)."""
    try:
        if allow_inf:
            value = _none_is_inf(value)
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(
            f"{name} must be a number or an array of numbers (one per unit), got {value!r}"
        ) from exc
    if arr.ndim > 1:
        raise ParameterError(
            f"{name} must be a scalar or a 1-D array over units, got shape {arr.shape}"
        )
    arr = arr.reshape(-1)
    if arr.size == 0:
        raise ParameterError(f"{name} is empty: give at least one value")
    if arr.size not in (1, n):
        raise ParameterError(f"{name} has {arr.size} values but the other limits have {n} units")
    good = np.isfinite(arr) | (arr == math.inf) if allow_inf else np.isfinite(arr)
    if not np.all(good):
        bad = np.flatnonzero(~good)[:5].tolist()
        if allow_inf:
            raise ParameterError(
                f"{name} must be a number or +inf (no limit); unit(s) {bad} hold NaN or -inf: "
                "a limit that is not a number cannot be enforced"
            )
        raise ParameterError(
            f"{name} must be finite; unit(s) {bad} hold NaN or Inf: "
            "a limit that is not a number cannot be enforced"
        )
    out = np.array(np.broadcast_to(arr, (n,)), dtype=np.float64)  # own copy
    out.setflags(write=False)
    return out


def _none_is_inf(value: ArrayLike) -> ArrayLike:
    """``value`` with None (and None elements) replaced by +inf."""
    if value is None:
        return math.inf
    if isinstance(value, list | tuple) or (isinstance(value, np.ndarray) and value.dtype == object):
        arr = np.array(value, dtype=object)
        arr[np.equal(arr, None)] = math.inf
        return arr
    return value


def _require(
    name: str,
    arr: NDArray[np.float64],
    ok: Callable[[NDArray[np.float64]], NDArray[np.bool_]],
    rule: str,
    why: str,
    fmt: Callable[[float], str] = lambda v: f"{v:g}",
) -> None:
    good = ok(arr)
    if not np.all(good):
        idx = np.flatnonzero(~good)
        shown = ", ".join(fmt(arr[i]) for i in idx[:5])
        where = "" if arr.size == 1 else f" (unit(s) {idx[:5].tolist()})"
        raise ParameterError(f"{name} must be {rule}; got {shown}{where}: {why}")


#: The limits that may be +inf (off).
_MAY_BE_INF = frozenset({"thermal_continuous_nm", "thermal_capacity_nm2s"})


@dataclass(frozen=True, init=False, eq=False)
class SupervisorLimits:
    """Safety limits for N units (each field: one value for all, or one per unit).

    Attributes:
        position_min_rad, position_max_rad: allowed joint range in rad (min < max).
        velocity_max_rad_s: largest allowed |velocity| in rad/s (> 0).
        torque_max_nm: largest |torque| ever sent, in N·m (> 0); commands beyond are clamped.
        fade_time_s: how long the torque ramps linearly to zero on a stop or fault, in s (>= 0;
            0 cuts it on the tripping tick). Default 0.2 s: a wrong torque is gone within a
            fraction of a second, without dropping a limb that rests on the device in one step.
        watchdog_timeout_s: a sample older than this on the supervisor's clock (or ahead of it
            by more) is a communication fault, in s (> 0). Default 0.05 s: 5 periods at 100 Hz,
            the slowest tick rate supported, 50 at 1 kHz.
        saturation_fault_s: a command that stays beyond torque_max for this long (s, >= 0)
            becomes the fault TORQUE_SATURATION; shorter episodes are only clamped. 0 makes any
            over-limit command a fault. Default 0.25 s: brief saturation in a fast movement is
            normal, a controller pinned at the device's safety limit for a quarter second is
            wound up or diverging.
        thermal_continuous_nm: the motor's continuous torque tau_c, in N·m (> 0, +inf: no
            thermal limit, the default): the i2t heat E grows while |torque| > tau_c and
            decays while below, E <- max(0, E + (tau² - tau_c²) dt).
        thermal_capacity_nm2s: the heat Q the motor takes above tau_c, in N²·m²·s (> 0, +inf:
            no thermal limit, the default): E > Q is the fault THERMAL, whose reset waits until
            E <= Q/2. A constant torque tau > tau_c from cold trips after Q / (tau² - tau_c²)
            s. In :meth:`to_dict` an infinite value is None (JSON has no infinity), and the
            constructor takes None as +inf.
    """

    position_min_rad: NDArray[np.float64]
    position_max_rad: NDArray[np.float64]
    velocity_max_rad_s: NDArray[np.float64]
    torque_max_nm: NDArray[np.float64]
    fade_time_s: NDArray[np.float64]
    watchdog_timeout_s: NDArray[np.float64]
    saturation_fault_s: NDArray[np.float64]
    thermal_continuous_nm: NDArray[np.float64]
    thermal_capacity_nm2s: NDArray[np.float64]

    def __init__(
        self,
        position_min_rad: ArrayLike,
        position_max_rad: ArrayLike,
        velocity_max_rad_s: ArrayLike,
        torque_max_nm: ArrayLike,
        fade_time_s: ArrayLike = 0.2,
        watchdog_timeout_s: ArrayLike = 0.05,
        saturation_fault_s: ArrayLike = 0.25,
        thermal_continuous_nm: ArrayLike = math.inf,
        thermal_capacity_nm2s: ArrayLike = math.inf,
    ) -> None:
        given = {
            "position_min_rad": position_min_rad,
            "position_max_rad": position_max_rad,
            "velocity_max_rad_s": velocity_max_rad_s,
            "torque_max_nm": torque_max_nm,
            "fade_time_s": fade_time_s,
            "watchdog_timeout_s": watchdog_timeout_s,
            "saturation_fault_s": saturation_fault_s,
            "thermal_continuous_nm": thermal_continuous_nm,
            "thermal_capacity_nm2s": thermal_capacity_nm2s,
        }
        sizes = {int(np.size(v)) for v in given.values()} - {1}
        if len(sizes) > 1:
            lengths = {k: int(np.size(v)) for k, v in given.items() if np.size(v) != 1}
            raise ParameterError(f"limit arrays have different lengths (units): {lengths}")
        n = sizes.pop() if sizes else 1
        for name, value in given.items():
            arr = _unit_array(name, value, n, allow_inf=name in _MAY_BE_INF)
            object.__setattr__(self, name, arr)
        lo, hi = self.position_min_rad, self.position_max_rad
        if not np.all(lo < hi):
            idx = np.flatnonzero(~(lo < hi))
            shown = ", ".join(
                f"{lo[i]:.3g} rad ({_degrees(lo[i])}) >= {hi[i]:.3g} rad ({_degrees(hi[i])})"
                for i in idx[:5]
            )
            where = "" if n == 1 else f" (unit(s) {idx[:5].tolist()})"
            raise ParameterError(
                f"position_min_rad must be below position_max_rad; got {shown}{where}: "
                "the allowed joint range would be empty"
            )
        _require(
            "velocity_max_rad_s",
            self.velocity_max_rad_s,
            lambda a: a > 0,
            "> 0 rad/s",
            "it bounds |velocity|, so a joint at rest must be within it",
            lambda v: f"{v:g} rad/s",
        )
        _require(
            "torque_max_nm",
            self.torque_max_nm,
            lambda a: a > 0,
            "> 0 N·m",
            "it bounds |torque|; use stop() to hold a unit at zero torque",
            lambda v: f"{v:g} N·m",
        )
        _require(
            "fade_time_s",
            self.fade_time_s,
            lambda a: a >= 0,
            ">= 0 s",
            "it is how long torque ramps to zero on a stop or fault (0 cuts it at once)",
            lambda v: f"{v:g} s",
        )
        _require(
            "watchdog_timeout_s",
            self.watchdog_timeout_s,
            lambda a: a > 0,
            "> 0 s",
            "a sample older than this is a communication fault, so 0 would reject every sample",
            lambda v: f"{v:g} s",
        )
        _require(
            "saturation_fault_s",
            self.saturation_fault_s,
            lambda a: a >= 0,
            ">= 0 s",
            "it is how long a command may stay beyond torque_max before it is a fault",
            lambda v: f"{v:g} s",
        )
        _require(
            "thermal_continuous_nm",
            self.thermal_continuous_nm,
            lambda a: a > 0,
            "> 0 N·m (or inf: no thermal limit)",
            "it is the torque the motor holds for ever; at or below 0 any torque heats it",
            lambda v: f"{v:g} N·m",
        )
        _require(
            "thermal_capacity_nm2s",
            self.thermal_capacity_nm2s,
            lambda a: a > 0,
            "> 0 N²·m²·s (or inf: no thermal limit)",
            "it is the heat the motor takes above its continuous torque before it is a fault",
            lambda v: f"{v:g} N²·m²·s",
        )

    @classmethod
    def from_degrees(
        cls,
        position_min_deg: ArrayLike,
        position_max_deg: ArrayLike,
        velocity_max_deg_s: ArrayLike,
        torque_max_nm: ArrayLike,
        fade_time_s: ArrayLike = 0.2,
        watchdog_timeout_s: ArrayLike = 0.05,
        saturation_fault_s: ArrayLike = 0.25,
        thermal_continuous_nm: ArrayLike = math.inf,
        thermal_capacity_nm2s: ArrayLike = math.inf,
    ) -> SupervisorLimits:
        """Limits from a range in degrees and a speed in deg/s (stored in rad and rad/s)."""

        def rad(name: str, value: ArrayLike) -> NDArray[np.float64]:
            try:
                return np.deg2rad(np.asarray(value, dtype=np.float64))
            except (TypeError, ValueError) as exc:
                raise ParameterError(
                    f"{name} must be a number or an array of numbers (one per unit), got {value!r}"
                ) from exc

        return cls(
            position_min_rad=rad("position_min_deg", position_min_deg),
            position_max_rad=rad("position_max_deg", position_max_deg),
            velocity_max_rad_s=rad("velocity_max_deg_s", velocity_max_deg_s),
            torque_max_nm=torque_max_nm,
            fade_time_s=fade_time_s,
            watchdog_timeout_s=watchdog_timeout_s,
            saturation_fault_s=saturation_fault_s,
            thermal_continuous_nm=thermal_continuous_nm,
            thermal_capacity_nm2s=thermal_capacity_nm2s,
        )

    @property
    def n(self) -> int:
        """Number of units."""
        return int(self.position_min_rad.size)

    def unit(self, index: int) -> SupervisorLimits:
        """The limits of one unit (N = 1)."""
        return SupervisorLimits(**{name: getattr(self, name)[index] for name in self._fields()})

    def to_dict(self) -> dict[str, list[float | None]]:
        """The limits as plain lists (for a session manifest); an infinite thermal limit (off)
        is None, since JSON has no infinity (``SupervisorLimits(**d)`` reads it back)."""
        return {
            name: [None if v == math.inf else v for v in getattr(self, name).tolist()]
            for name in self._fields()
        }

    @staticmethod
    def _fields() -> tuple[str, ...]:
        return (
            "position_min_rad",
            "position_max_rad",
            "velocity_max_rad_s",
            "torque_max_nm",
            "fade_time_s",
            "watchdog_timeout_s",
            "saturation_fault_s",
            "thermal_continuous_nm",
            "thermal_capacity_nm2s",
        )

    def packed(self) -> NDArray[np.float64]:
        """The kernel's parameter array: rows P_MIN ... TH_Q, one column per unit."""
        return np.stack([getattr(self, name) for name in self._fields()])


# ---------------------------------------------------------------------------------------------
# Compiled kernel


@njit(inline="always", error_model="numpy")
def sensor_fault(pmin, pmax, vmax, wdog, age, pos, vel, dev):
    """The sensor-side fault of one sample as (cause, value, limit); cause 0 when none.

    ``age`` is clock time minus sample time (s); a NaN age (no timestamp) is stale. ``dev`` is
    the fault the device reports having latched (its code, 0 for none).
    """
    if not (abs(age) <= wdog):
        return _WATCHDOG, age, (-wdog if age < 0.0 else wdog)
    if dev != 0.0:
        return _DEVICE, dev, np.nan
    if not np.isfinite(pos):
        return _NONFINITE_SENSOR, pos, np.nan
    if not np.isfinite(vel):
        return _NONFINITE_SENSOR, vel, np.nan
    if pos < pmin:
        return _POSITION, pos, pmin
    if pos > pmax:
        return _POSITION, pos, pmax
    if abs(vel) > vmax:
        return _VELOCITY, vel, (-vmax if vel < 0.0 else vmax)
    return _NONE, 0.0, 0.0


@njit(inline="always", error_model="numpy")
def fade_torque(tau0, elapsed, fade_time):
    """Linear fade from ``tau0`` (N·m) to 0 over ``fade_time`` (s): (torque, reached zero).

    The fade ends within FADE_TOLERANCE_S of ``fade_time``, so that a clock counting float ticks
    (k * 0.001 s) ends it on the tick at ``fade_time`` rather than one tick later.
    """
    if not (elapsed < fade_time - FADE_TOLERANCE_S) or tau0 == 0.0:
        return 0.0, True
    frac = 1.0 - elapsed / fade_time
    frac = min(max(frac, 0.0), 1.0)  # never beyond the trip torque, whatever the clock did
    return tau0 * frac, False


@njit(cache=True, error_model="numpy")
def supervise_tick(p, x, t, inp, out, ev, j0, j1):
    """Advance units (columns) j0 ... j1-1 by one tick at clock time ``t`` (s); return their
    event count.

    ``p``: parameters (rows P_MIN ... TH_Q), ``x``: state (rows STATE ... LAST_T, updated in
    place), ``inp``: this tick's inputs (rows IN_SAMPLE_T, IN_POS, IN_VEL, IN_CMD), ``out``: the
    torque to send (N·m, written), ``ev``: this tick's new events (rows EV_KIND ... EV_LIMIT,
    written for every unit; kind 0 = none). No allocation.
    """
    n_events = 0
    for j in range(j0, j1):
        # i2t, in every state (the motor cools while stopped): E <- max(0, E + (tau_prev² -
        # tau_c²) dt), tau_prev the torque held since the previous tick; dt = 0 on the first
        # tick (LAST_T NaN) and never negative. tau_c = inf gives -inf -> E = 0 (dt > 0 only,
        # so never inf * 0 = NaN).
        dt = t - x[LAST_T, j]
        x[LAST_T, j] = t
        heat = x[THERMAL_E, j]
        if dt > 0.0:
            tau_prev = x[LAST_OUT, j]
            tau_c = p[TH_C, j]
            heat = heat + (tau_prev * tau_prev - tau_c * tau_c) * dt
            if not (heat > 0.0):
                heat = 0.0
            x[THERMAL_E, j] = heat
        st = x[STATE, j]
        age = t - inp[IN_SAMPLE_T, j]
        pos = inp[IN_POS, j]
        vel = inp[IN_VEL, j]
        cmd = inp[IN_CMD, j]
        dev = inp[IN_DEVICE, j]
        tmax = p[T_MAX, j]
        x[LAST_AGE, j] = age
        x[LAST_POS, j] = pos
        x[LAST_VEL, j] = vel
        x[LAST_CMD, j] = cmd
        x[LAST_DEV, j] = dev
        kind = 0
        cause = _NONE
        value = 0.0
        limit = 0.0
        if st != _FAULT and st != _FAULT_FADING:  # a latched fault trips once
            cause, value, limit = sensor_fault(
                p[P_MIN, j], p[P_MAX, j], p[V_MAX, j], p[WDOG, j], age, pos, vel, dev
            )
            if cause == _NONE and heat > p[TH_Q, j]:  # the motor is too hot
                cause, value, limit = _THERMAL, heat, p[TH_Q, j]
            if cause == _NONE and st == _OK:  # the command only matters where it is sent
                if not np.isfinite(cmd):
                    cause, value, limit = _NONFINITE_COMMAND, cmd, np.nan
                elif abs(cmd) > tmax:
                    if np.isnan(x[SAT_T0, j]):  # a new saturation episode
                        x[SAT_T0, j] = t
                        kind = _EV_CLAMPED
                        value = cmd
                        limit = -tmax if cmd < 0.0 else tmax
                    if t - x[SAT_T0, j] >= p[SAT, j]:
                        cause, value = _SATURATION, cmd
                        limit = -tmax if cmd < 0.0 else tmax
                else:
                    x[SAT_T0, j] = np.nan
            if cause != _NONE:
                kind = _EV_FAULT
                x[CAUSE, j] = cause
                x[SAT_T0, j] = np.nan
                if st == _OK:  # fade from the last torque sent (never from the new command)
                    x[FADE_T0, j] = t
                    x[FADE_TAU0, j] = x[LAST_OUT, j]
                    x[FADE_END, j] = np.nan
                    st = _FAULT_FADING
                elif st == _FADING_STOP:  # keep the stop's fade: it ends no later
                    st = _FAULT_FADING
                else:  # STOPPED: the torque is already zero
                    st = _FAULT
        if st == _OK:
            o = cmd if abs(cmd) <= tmax else (-tmax if cmd < 0.0 else tmax)
        elif st in (_FADING_STOP, _FAULT_FADING):
            if np.isnan(x[FADE_T0, j]):  # an operator stop starts its fade on this tick
                x[FADE_T0, j] = t
            o, done = fade_torque(x[FADE_TAU0, j], t - x[FADE_T0, j], p[FADE, j])
            if done:
                st = _STOPPED if st == _FADING_STOP else _FAULT
                x[FADE_END, j] = t
        else:
            o = 0.0
        x[STATE, j] = st
        x[LAST_OUT, j] = o
        out[j] = o
        ev[EV_KIND, j] = kind
        ev[EV_CAUSE, j] = cause
        ev[EV_VALUE, j] = value
        ev[EV_LIMIT, j] = limit
        if kind != 0:
            n_events += 1
    return n_events


@njit(inline="always", error_model="numpy")
def log_events(x, ev, t, j0, j1, log, m):
    """Append this tick's events of units j0 ... j1-1 (clock ``t``, s) to ``log`` from column
    ``m`` on; return the next free column. The caller keeps ``log`` wide enough."""
    for j in range(j0, j1):
        if ev[EV_KIND, j] != 0.0:
            log[LOG_TIME, m] = t
            log[LOG_UNIT, m] = j
            log[LOG_KIND, m] = ev[EV_KIND, j]
            log[LOG_CAUSE, m] = ev[EV_CAUSE, j]
            log[LOG_VALUE, m] = ev[EV_VALUE, j]
            log[LOG_LIMIT, m] = ev[EV_LIMIT, j]
            log[LOG_STATE, m] = x[STATE, j]
            log[LOG_POS, m] = x[LAST_POS, j]
            log[LOG_FADE_T0, m] = x[FADE_T0, j]
            log[LOG_FADE_TAU0, m] = x[FADE_TAU0, j]
            m += 1
    return m


@njit(cache=True, error_model="numpy")
def _log_tick(x, ev, t, log):
    return log_events(x, ev, t, 0, x.shape[1], log, 0)


@njit(cache=True, error_model="numpy")
def _reset_blockers(p, x, units, res):
    """For each unit in ``units``, the condition that forbids its reset (rows cause, value,
    limit; cause 0 when the reset is allowed, -1 while still fading), judged on the last
    tick's inputs and the motor's heat: E > Q would trip THERMAL again, and a THERMAL fault
    waits until E <= Q/2 (value E, limit the threshold)."""
    for k in range(units.size):
        j = units[k]
        st = x[STATE, j]
        if st in (_FADING_STOP, _FAULT_FADING):
            res[0, k], res[1, k], res[2, k] = -1.0, x[FADE_TAU0, j], 0.0  # still fading
            continue
        cause, value, limit = sensor_fault(
            p[P_MIN, j],
            p[P_MAX, j],
            p[V_MAX, j],
            p[WDOG, j],
            x[LAST_AGE, j],
            x[LAST_POS, j],
            x[LAST_VEL, j],
            x[LAST_DEV, j],
        )
        cmd = x[LAST_CMD, j]
        latched = x[CAUSE, j]
        heat, cap = x[THERMAL_E, j], p[TH_Q, j]
        cool = 0.5 * cap if latched == _THERMAL else cap  # the hysteresis of a THERMAL latch
        if cause == _NONE and heat > cool:
            cause, value, limit = _THERMAL, heat, cool
        if cause == _NONE and latched == _NONFINITE_COMMAND and not np.isfinite(cmd):
            cause, value, limit = _NONFINITE_COMMAND, cmd, np.nan
        if cause == _NONE and latched == _SATURATION and not (abs(cmd) <= p[T_MAX, j]):
            cause, value = _SATURATION, cmd
            limit = -p[T_MAX, j] if cmd < 0.0 else p[T_MAX, j]
        res[0, k], res[1, k], res[2, k] = cause, value, limit


# ---------------------------------------------------------------------------------------------
# Events and messages


@dataclass(frozen=True)
class SupervisorEvent:
    """One entry of the supervisor's log.

    Attributes:
        time_s: the supervisor's clock (s) at the tick that detected it; for STOP and RESET, the
            last tick before the request (NaN before the first tick).
        unit: the unit (column) it concerns.
        state: the unit's state right after the event.
        cause: the fault cause (FAULT), TORQUE_SATURATION (CLAMPED), OPERATOR_STOP (STOP) or the
            cause that was cleared (RESET).
        value: the offending value (rad, rad/s, N·m, or the sample's age in s for WATCHDOG).
        limit: the limit it crossed, signed like the value (NaN when there is none, e.g. NaN).
        message: a plain sentence for the operator.
        kind: FAULT (a trip), CLAMPED (not a fault: the unit stays OK), STOP or RESET.
    """

    time_s: float
    unit: int
    state: SupervisorState
    cause: FaultCause
    value: float
    limit: float
    message: str
    kind: EventKind

    @property
    def is_fault(self) -> bool:
        """Whether this event is a trip (not a clamp, stop or reset)."""
        return self.kind == EventKind.FAULT

    def __str__(self) -> str:
        return f"[{self.time_s:.4f} s] unit {self.unit}: {self.message}"


def _n(v: float) -> str:
    return f"{v:.3g}"


def _condition(
    cause: int,
    value: float,
    limit: float,
    quantity: str = "",
    command: tuple[str, str] = ("torque", "N·m"),
) -> str:
    """The offending condition as words, e.g. 'position 2.31 rad (132°) beyond the limit ...'.
    ``command``: what the device is commanded in, (name, unit)."""
    name, unit = command
    if cause == _POSITION:
        return (
            f"position {_n(value)} rad ({_degrees(value)}) beyond the limit "
            f"{_n(limit)} rad ({_degrees(limit)})"
        )
    if cause == _VELOCITY:
        return (
            f"velocity {_n(value)} rad/s ({_degrees(value)}/s) beyond the limit "
            f"{_n(limit)} rad/s ({_degrees(limit)}/s)"
        )
    if cause == _SATURATION:
        return f"commanded {name} {_n(value)} {unit} beyond the limit {_n(limit)} {unit}"
    if cause == _NONFINITE_COMMAND:
        return f"the controller commanded a non-finite {name} ({value})"
    if cause == _NONFINITE_SENSOR:
        unit = "rad" if quantity == "position" else "rad/s"
        return f"the sensor reported a non-finite {quantity} ({value} {unit})"
    if cause == _THERMAL:
        return (
            f"the motor's i2t heat {_n(value)} N²·m²·s beyond the limit {_n(limit)} N²·m²·s "
            "(it ran above its continuous torque for too long)"
        )
    if cause == _DEVICE:
        what = _DEVICE_FAULTS.get(int(value) if math.isfinite(value) else -1, "a fault")
        return f"the device reports {what} (code {value:.0f}) and holds its motors safe"
    if cause == _WATCHDOG:
        if math.isnan(value):
            return "the sample has no valid timestamp (NaN), so the watchdog cannot vouch for it"
        if value < 0:
            return (
                f"the sample is {_n(-value)} s ahead of the supervisor's clock, more than the "
                f"watchdog timeout {_n(abs(limit))} s (the clocks disagree)"
            )
        return (
            f"the last sample is {_n(value)} s old, more than the watchdog timeout "
            f"{_n(limit)} s (communication lost?)"
        )
    return "operator stop"


#: What the device's fault codes mean (the wire protocol's DeviceFault, and 7 for a stream the
#: host found frozen), for the operator's message.
_DEVICE_FAULTS = {
    1: "its host watchdog tripped (it heard nothing from the host)",
    2: "a sensor fault",
    3: "an encoder jump",
    4: "a refused over-torque command",
    5: "too many malformed frames from the host",
    6: "an internal fault",
    7: "a frozen sensor stream (position and velocity repeat exactly)",
}

_REMEDY = {
    _POSITION: "reset when the joint is back in range",
    _VELOCITY: "reset when the joint moves slower than the limit",
    _SATURATION: "check the controller (gains, wind-up); reset once it commands within the limit",
    _NONFINITE_COMMAND: "fix the controller; reset once its command is finite",
    _NONFINITE_SENSOR: "check the sensor and its cable; reset when the readings are finite",
    _WATCHDOG: "check the connection to the device; reset when fresh samples arrive",
    _DEVICE: "see the device's fault report; reset the device, then the supervisor",
    _THERMAL: (
        "let the motor cool at zero torque; reset once its heat is at most half the capacity, "
        "and lower the assistance (or check the controller) before going on"
    ),
}


class ResetRefusedError(RuntimeError):
    """reset() was refused because the cause persists (or a unit is still fading).

    Attributes:
        units: the units whose reset was refused.
        causes: for each of them, the FaultCause code that persists, or -1 while its output
            is still fading (the same numbers as the device's asn_safety_reset()).
    """

    def __init__(self, message: str, units: list[int], causes: list[int] | None = None) -> None:
        super().__init__(message)
        self.units = units
        self.causes = list(causes) if causes is not None else []


# ---------------------------------------------------------------------------------------------
# The supervisor


class SafetySupervisor:
    """Filter every torque command of N units through the safety limits (see the module doc).

    Call :meth:`filter` once per tick with the clock time and the latest sample of every unit;
    send the torque it returns, never the command. ``stop()`` and ``reset()`` are meant to be
    called between ticks from the thread that calls ``filter()``.

    This is research software, not a certified medical device.
    """

    def __init__(
        self, limits: SupervisorLimits, command: tuple[str, str] = ("torque", "N·m")
    ) -> None:
        if not isinstance(limits, SupervisorLimits):
            raise ParameterError(f"limits must be a SupervisorLimits, got {type(limits).__name__}")
        self._limits = limits
        # what the device is commanded in, (name, unit): ("torque", "N·m"), or ("speed",
        # "rad/s") for a position-controlled (stepper) device, whose limits.torque_max_nm is
        # then its speed limit in rad/s
        self._command = (str(command[0]), str(command[1]))
        n = limits.n
        self._p = np.ascontiguousarray(limits.packed())
        self._x = np.full((N_STATE_ROWS, n), np.nan)
        self._x[STATE] = _OK
        self._x[CAUSE] = _NONE
        self._x[LAST_OUT] = 0.0
        self._x[THERMAL_E] = 0.0  # a cold motor; LAST_T stays NaN until the first tick
        self._inp = np.zeros((N_IN_ROWS, n))
        self._ev = np.zeros((4, n))
        self._t = -math.inf
        self._events: list[SupervisorEvent] = []
        self._stop_reason: dict[int, str] = {}

    # -- inspection ------------------------------------------------------------------------

    @property
    def limits(self) -> SupervisorLimits:
        """The limits in force."""
        return self._limits

    @property
    def n(self) -> int:
        """Number of units."""
        return self._limits.n

    @property
    def clock_s(self) -> float:
        """The clock time (s) of the last tick (-inf before the first)."""
        return self._t

    @property
    def state(self) -> NDArray[np.int8]:
        """Each unit's state, as :class:`SupervisorState` codes (a copy)."""
        return self._x[STATE].astype(np.int8)

    @property
    def cause(self) -> NDArray[np.int8]:
        """Each unit's fault cause, as :class:`FaultCause` codes (NONE while OK; a copy)."""
        return self._x[CAUSE].astype(np.int8)

    @property
    def last_torque_nm(self) -> NDArray[np.float64]:
        """The torque (N·m) sent on the last tick (a copy)."""
        return self._x[LAST_OUT].copy()

    @property
    def heat_nm2s(self) -> NDArray[np.float64]:
        """Each unit's i2t heat E (N²·m²·s, 0 when cold; 0 with no thermal limit; a copy)."""
        return self._x[THERMAL_E].copy()

    @property
    def events(self) -> list[SupervisorEvent]:
        """Every event so far, oldest first (a copy of the log)."""
        return list(self._events)

    def state_of(self, unit: int) -> SupervisorState:
        """One unit's state."""
        return SupervisorState(int(self._x[STATE, self._unit(unit)]))

    def time_to_zero(self, unit: int = 0) -> float:
        """How long (s) the unit's last completed fade took, from its start to the first tick
        with zero output; NaN while a fade is in progress or when none has happened."""
        j = self._unit(unit)
        return float(self._x[FADE_END, j] - self._x[FADE_T0, j])

    # -- the tick ---------------------------------------------------------------------------

    def filter(
        self,
        t_s: float,
        sample_time_s: ArrayLike,
        position: ArrayLike,
        velocity: ArrayLike,
        torque_cmd: ArrayLike,
        *,
        out: NDArray[np.float64] | None = None,
        device_fault: ArrayLike = 0,
    ) -> NDArray[np.float64]:
        """Check one tick and return the torque to send (N·m, shape (N,)).

        Args:
            t_s: the supervisor's clock (s); finite and non-decreasing from tick to tick.
            sample_time_s: when each sample was taken, on the same clock (s).
            position: joint position (rad); NaN/Inf is a sensor fault.
            velocity: joint velocity (rad/s); NaN/Inf is a sensor fault.
            torque_cmd: the controller's torque command (N·m); NaN/Inf is a fault.
            device_fault: the fault code the device reports having latched (0: none), e.g.
                its host-timeout watchdog (a DEVICE_FAULT trip; reset blocked while it lasts).
            out: optional float64 array of shape (N,) to write the result into.

        Each input is a scalar (shared by all units; the case N = 1) or one value per unit.
        Raises ParameterError for a non-finite or backward clock or inputs of the wrong shape;
        the state is then unchanged and the caller must stop the device.
        """
        t = float(t_s)
        if not math.isfinite(t):
            raise ParameterError(f"t_s (the supervisor's clock, s) must be finite, got {t_s!r}")
        if t < self._t:
            raise ParameterError(
                f"t_s = {t} s is before the last tick at {self._t} s: the supervisor's clock "
                "must not go backwards (fades and the watchdog are timed on it)"
            )
        inp = self._inp
        for row, name, value in (
            (IN_SAMPLE_T, "sample_time_s (s)", sample_time_s),
            (IN_POS, "position (rad)", position),
            (IN_VEL, "velocity (rad/s)", velocity),
            (IN_CMD, "torque_cmd (N·m)", torque_cmd),
            (IN_DEVICE, "device_fault (a fault code)", device_fault),
        ):
            try:
                inp[row] = value
            except (TypeError, ValueError) as exc:
                raise ParameterError(
                    f"{name} must be a number or {self.n} numbers (one per unit), "
                    f"got shape {np.shape(value)}"
                ) from exc
        if out is None:
            out = np.empty(self.n)
        elif out.shape != (self.n,) or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise ParameterError(f"out must be a contiguous float64 array of shape ({self.n},)")
        n_events = supervise_tick(self._p, self._x, t, inp, out, self._ev, 0, self.n)
        self._t = t
        if n_events:
            log = np.empty((N_LOG_ROWS, n_events))
            self._record_events(log[:, : _log_tick(self._x, self._ev, t, log)])
        return out

    # -- fused simulation loops ---------------------------------------------------------------

    def kernel_arrays(
        self,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(limits, state, inputs, events) for a compiled loop that calls :func:`supervise_tick`
        itself (the simulated session runner); report back with :meth:`ticked`."""
        return self._p, self._x, self._inp, self._ev

    def ticked(self, t_s: float, log: NDArray[np.float64] | None = None) -> None:
        """A compiled loop advanced the supervisor to clock ``t_s``; ``log`` holds the events
        it met on the way (rows LOG_TIME ... LOG_FADE_TAU0, one column per event, as
        :func:`log_events` writes them), logged here in time order."""
        self._t = float(t_s)
        if log is not None and log.shape[1]:
            self._record_events(log)

    # -- operator actions -------------------------------------------------------------------

    def stop(self, reason: str = "operator", units: ArrayLike | None = None) -> None:
        """Operator stop: fade the torque of all (or the selected) units to zero, then STOPPED.

        This is NOT an emergency stop. A GUI Stop button calls this; an emergency stop is a
        hardware circuit that cuts actuator power independently of this software, and a
        device must have one. The fade (over ``fade_time_s``, from the torque last sent)
        starts on the next tick; the command is ignored from then on. Units not OK (already
        stopping, stopped or faulted) are left as they are. ``reason`` goes into the event.
        """
        sel = self._select(units)
        sel = sel[self._x[STATE, sel] == _OK]
        if sel.size == 0:
            return
        x = self._x
        x[STATE, sel] = _FADING_STOP
        x[CAUSE, sel] = _OPERATOR_STOP
        x[FADE_T0, sel] = np.nan  # set by the kernel on the next tick
        x[FADE_END, sel] = np.nan
        x[FADE_TAU0, sel] = x[LAST_OUT, sel]
        x[SAT_T0, sel] = np.nan
        for j in sel.tolist():
            fade = float(self._p[FADE, j])
            tau0 = float(x[FADE_TAU0, j])
            how = (
                f"{self._command[0]} fading linearly from {_n(tau0)} {self._command[1]} to zero "
                f"over {_n(fade)} s"
                if fade > 0 and tau0 != 0
                else f"{self._command[0]} set to zero"
            )
            self._events.append(
                SupervisorEvent(
                    time_s=self._t if math.isfinite(self._t) else math.nan,
                    unit=j,
                    state=SupervisorState.FADING_STOP,
                    cause=FaultCause.OPERATOR_STOP,
                    value=tau0,
                    limit=math.nan,
                    message=(
                        f"stop requested ({reason}): {how}, then stopped until reset "
                        "(this is not an emergency stop)"
                    ),
                    kind=EventKind.STOP,
                )
            )

    def reset(self, units: ArrayLike | None = None) -> NDArray[np.intp]:
        """Return FAULT and STOPPED units (all, or the selected ones) to OK; return those reset.

        The reset is all or nothing: it is refused (ResetRefusedError, naming each unit and
        why) while any selected unit is still fading, or its last sample would trip it again
        (out of range, too fast, non-finite, stale, a motor hotter than its thermal capacity),
        or its fault's cause persists (the last command is still non-finite or beyond the
        torque limit; after THERMAL, an i2t heat above half the capacity, with the time it takes
        to cool at zero torque). Units already OK are skipped; the heat is kept.
        """
        sel = self._select(units)
        sel = sel[self._x[STATE, sel] != _OK]
        res = np.empty((3, sel.size))
        _reset_blockers(self._p, self._x, sel, res)
        blocked = np.flatnonzero(res[0] != _NONE)
        if blocked.size:
            reasons = []
            for k in blocked[:5].tolist():
                j = int(sel[k])
                code = int(res[0, k])
                if code < 0:
                    why = "its torque is still fading to zero; reset once it has stopped"
                else:
                    quantity = "position" if not np.isfinite(self._x[LAST_POS, j]) else "velocity"
                    what = _condition(code, res[1, k], res[2, k], quantity, self._command)
                    if code == _THERMAL:  # at zero torque E falls at tau_c² per second
                        tau_c = float(self._p[TH_C, j])
                        half = self._x[CAUSE, j] == _THERMAL
                        what = (
                            f"the motor is still hot: its i2t heat {_n(res[1, k])} N²·m²·s is "
                            f"above {_n(res[2, k])} N²·m²·s "
                            f"({'half its thermal capacity' if half else 'its thermal capacity'})"
                            f"; at zero torque it cools to that in "
                            f"{_n((res[1, k] - res[2, k]) / (tau_c * tau_c))} s"
                        )
                    why = f"{what}; {_REMEDY[code]}"
                reasons.append(f"unit {j}: {why}")
            more = "" if blocked.size <= 5 else f" (and {blocked.size - 5} more)"
            raise ResetRefusedError(
                f"reset refused for {blocked.size} unit(s){more}: " + "; ".join(reasons),
                units=sel[blocked].tolist(),
                causes=[int(c) for c in res[0, blocked]],
            )
        x = self._x
        for j in sel.tolist():
            was = SupervisorState(int(x[STATE, j]))
            cleared = FaultCause(int(x[CAUSE, j]))
            self._events.append(
                SupervisorEvent(
                    time_s=self._t if math.isfinite(self._t) else math.nan,
                    unit=j,
                    state=SupervisorState.OK,
                    cause=cleared,
                    value=math.nan,
                    limit=math.nan,
                    message=(
                        f"reset by the operator from {was.name} "
                        f"({cleared.name.lower().replace('_', ' ')}): commands pass again"
                    ),
                    kind=EventKind.RESET,
                )
            )
        x[STATE, sel] = _OK
        x[CAUSE, sel] = _NONE
        x[SAT_T0, sel] = np.nan
        x[LAST_OUT, sel] = 0.0
        return sel

    # -- helpers ----------------------------------------------------------------------------

    def _unit(self, unit: int) -> int:
        j = int(unit)
        if not 0 <= j < self.n:
            raise ParameterError(f"unit {unit} does not exist: the supervisor has {self.n} units")
        return j

    def _select(self, units: ArrayLike | None) -> NDArray[np.intp]:
        if units is None:
            return np.arange(self.n)
        sel = np.unique(np.atleast_1d(np.asarray(units, dtype=np.intp)))
        if sel.size and (sel[0] < 0 or sel[-1] >= self.n):
            raise ParameterError(
                f"units {sel.tolist()[:5]} out of range: the supervisor has {self.n} units"
            )
        return sel

    def _record_events(self, log: NDArray[np.float64]) -> None:
        """Turn logged events (see :func:`log_events`) into SupervisorEvents, by time then unit."""
        order = np.lexsort((log[LOG_UNIT], log[LOG_TIME]))
        for e in log[:, order].T.tolist():
            t, j = e[LOG_TIME], int(e[LOG_UNIT])
            kind, cause = int(e[LOG_KIND]), int(e[LOG_CAUSE])
            value, limit = e[LOG_VALUE], e[LOG_LIMIT]
            state = SupervisorState(int(e[LOG_STATE]))
            if kind == _EV_CLAMPED:
                cname, unit = self._command
                message = (
                    f"commanded {cname} {_n(value)} {unit} clamped to the limit "
                    f"{_n(limit)} {unit}; "
                    f"a fault follows if it stays beyond the limit for "
                    f"{_n(self._p[SAT, j])} s"
                )
                cause = _SATURATION
            else:
                quantity = "position" if not math.isfinite(e[LOG_POS]) else "velocity"
                what = _condition(cause, value, limit, quantity, self._command)
                if cause == _SATURATION:
                    what += f" for {_n(self._p[SAT, j])} s"
                if state == SupervisorState.FAULT_FADING:
                    t0, fade = e[LOG_FADE_T0], float(self._p[FADE, j])
                    if t0 < t:
                        left = t0 + fade - t
                        how = (
                            f"{self._command[0]} continues the stop's fade to zero "
                            f"(done in {_n(left)} s)"
                        )
                    else:
                        how = (
                            f"{self._command[0]} fading linearly from {_n(e[LOG_FADE_TAU0])} "
                            f"{self._command[1]} to zero over {_n(fade)} s"
                        )
                elif e[LOG_FADE_T0] == t:
                    how = f"{self._command[0]} cut to zero"
                else:
                    how = f"{self._command[0]} was already zero (stopped)"
                message = f"{what}: {how}; {_REMEDY[cause]}"
            self._events.append(
                SupervisorEvent(
                    time_s=t,
                    unit=j,
                    state=state,
                    cause=FaultCause(cause),
                    value=value,
                    limit=limit,
                    message=message,
                    kind=EventKind(kind),
                )
            )

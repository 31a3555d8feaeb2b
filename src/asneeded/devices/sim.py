"""SimDevice: the MAHI Exo-II's joints with virtual patients strapped in, torque-controlled.

The virtual patient model (:mod:`asneeded.models.joint_patient`) already holds the limb and the
robot's moving parts; the device adds what the hardware adds: the actuator's torque limit and the
encoder's resolution. It steps only when told (:meth:`SimDevice.advance`), so the session runner
sets the pace: as fast as possible, or paced by a clock.

Per-DOF device values are not printed by Frullo et al.; the defaults below are documented
assumptions: continuous torque limits of the order of the MAHI Exo-II's actuators (Pehlivan et al.
2011), 40,000 counts per revolution at the joint (0.009°), and mechanical ranges a little wider
than a healthy range of motion.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Iterator

import numpy as np
from numpy.typing import ArrayLike, NDArray

from asneeded._validation import ParameterError
from asneeded.devices.base import DeviceInfo, Sample
from asneeded.models.joint_patient import (
    X_IN,
    JointPatientParams,
    JointPatients,
    JointPatientState,
)

__all__ = ["MAHI_DOFS", "ClockedSimDevice", "SimDevice", "clocked_sim_device", "mahi_info"]

DEG = np.pi / 180.0

#: Per DOF: torque limit (N·m), mechanical range (deg).
MAHI_DOFS: dict[str, tuple[float, float, float]] = {
    "elbow": (10.0, -10.0, 150.0),
    "forearm": (3.0, -100.0, 100.0),
    "wrist-fe": (2.0, -90.0, 90.0),
    "wrist-rud": (2.0, -50.0, 50.0),
}


def mahi_info(dof: str, rate_hz: float = 1000.0) -> DeviceInfo:
    """The simulated MAHI Exo-II joint ``dof`` at ``rate_hz``."""
    if dof not in MAHI_DOFS:
        raise ParameterError(f"unknown DOF {dof!r}; choose one of {', '.join(MAHI_DOFS)}")
    limit, lo, hi = MAHI_DOFS[dof]
    return DeviceInfo(
        name="sim-mahi-exo-ii",
        dofs=(dof,),
        rate_hz=rate_hz,
        torque_limit_nm=limit,
        position_min_rad=lo * DEG,
        position_max_rad=hi * DEG,
        encoder_counts_per_rev=40_000,
    )


class SimDevice:
    """One joint of the simulated MAHI Exo-II for each of N virtual patients."""

    def __init__(self, patients: JointPatients, info: DeviceInfo) -> None:
        self.patients = patients
        self._info = info
        self._torque = np.zeros(patients.n)
        self._applied = np.zeros(patients.n)
        self.t_s = 0.0

    @property
    def info(self) -> DeviceInfo:
        """What the device is."""
        return self._info

    def read(self) -> Sample:
        """The latest sample: angle on the encoder grid, velocity, the torque last applied."""
        step = self._info.encoder_step_rad
        angle = np.round(self.patients.state.sensed_angle / step) * step
        return Sample(
            self.t_s, angle, self.patients.state.sensed_velocity.copy(), self._applied.copy()
        )

    def command(self, torque_nm: ArrayLike) -> None:
        """Set the motor torque (N·m), clamped to the actuator's limit."""
        tau = np.asarray(torque_nm, dtype=np.float64)
        if tau.shape not in ((), (self.patients.n,)):
            raise ParameterError(f"torque_nm must be a scalar or {self.patients.n} values")
        if not np.all(np.isfinite(tau)):
            raise ParameterError("torque_nm must be finite (the supervisor stops NaN commands)")
        lim = self._info.torque_limit_nm
        self._torque = np.clip(np.broadcast_to(tau, self._torque.shape), -lim, lim)

    def stop(self) -> None:
        """Remove the motor torque."""
        self._torque = np.zeros(self.patients.n)

    def advance(self, dt_s: float | None = None, cursor: ArrayLike | None = None) -> None:
        """Let simulated time pass by one tick under the commanded torque.

        ``cursor``: the trajectory the display shows the patient this tick, (4, N) = position,
        velocity, acceleration, mode (see :meth:`JointPatients.step`); None when none is shown.
        """
        dt = self._info.dt_s if dt_s is None else float(dt_s)
        self.patients.step(self._torque, dt, cursor)
        self._applied = self._torque.copy()
        self.t_s += dt

    @property
    def applied_torque_nm(self) -> NDArray[np.float64]:
        """The torque applied on the last tick, N·m."""
        return self._applied.copy()


class ClockedSimDevice:
    """The simulated MAHI Exo-II joint in real time, in this process: for the real-time runner
    (``pace="clock"``), as the console runs a simulated session the operator can watch.

    Each :meth:`command` (one per tick of the runner's clock) applies the torque and advances the
    virtual patient by one tick, under the cursor the display showed (:meth:`cursor`); so the
    patient lives on the runner's clock, as the emulator's lives on its own. The trial hooks
    (:meth:`begin_trial`, :meth:`end_trial`) are the emulator's TRIAL messages.
    """

    connected = True

    def __init__(self, patients: JointPatients, info: DeviceInfo) -> None:
        if patients.n != 1:
            raise ParameterError("a clocked simulated device holds one virtual patient")
        self.sim = SimDevice(patients, info)
        self.patients = patients
        self._cursor: NDArray[np.float64] | None = None

    @property
    def info(self) -> DeviceInfo:
        return self.sim.info

    def read(self) -> Sample:
        """The latest sample, stamped on the host's monotonic clock (the runner's, as a link
        stamps a sample when it arrives)."""
        sample = self.sim.read()
        return Sample(
            time.monotonic(), sample.position_rad, sample.velocity_rad_s, sample.torque_nm
        )

    def cursor(self, cursor: ArrayLike) -> None:
        """What the display shows this tick ((4, 1): position, velocity, acceleration, mode; NaN
        position: nothing shown)."""
        c = np.asarray(cursor, dtype=np.float64).reshape(-1, 1)
        self._cursor = None if not np.isfinite(c[0, 0]) else c

    def command(self, torque_nm: ArrayLike, cursor: ArrayLike | None = None) -> None:
        """Apply ``torque_nm`` (N·m) for one tick and let the tick pass; ``cursor``: this
        tick's display rows (see :meth:`cursor`) first."""
        if cursor is not None:
            self.cursor(cursor)
        self.sim.command(torque_nm)
        self.sim.advance(None, self._cursor)

    def stop(self) -> None:
        self.sim.stop()

    def begin_trial(self, target_rad: ArrayLike) -> None:
        self.patients.begin_trial(np.atleast_1d(np.asarray(target_rad, dtype=np.float64))[:1])

    def end_trial(self) -> dict[str, NDArray]:
        return self.patients.end_trial()


def patients_from_state_file(
    params: JointPatientParams, seed: int, state_file: str | None
) -> JointPatients:
    """One virtual patient of ``params``: continuing from the JSON state in ``state_file``
    when it holds one, else new with ``seed``."""
    if state_file is None or not os.path.exists(state_file):
        return JointPatients(params, seed)
    try:
        with open(state_file, encoding="utf-8") as fh:
            state = JointPatientState.from_dict(json.load(fh))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ParameterError(
            f"cannot read the virtual patient's state from {state_file}: {exc}"
        ) from exc
    return JointPatients(params, state=state)


def write_state_file(patients: JointPatients, state_file: str) -> None:
    """Write the virtual patient's state to ``state_file`` atomically (a trial in progress is
    ended first)."""
    if np.any(patients.state.x[X_IN] > 0.5):
        patients.end_trial()
    tmp = f"{state_file}.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(patients.state.to_dict(), fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, state_file)


@contextlib.contextmanager
def clocked_sim_device(
    dof: str, preset: str, seed: int, state_file: str | None = None
) -> Iterator[ClockedSimDevice]:
    """A :data:`~asneeded.session.therapy.DeviceFactory` of :class:`ClockedSimDevice`: the
    virtual patient of ``preset`` and ``seed`` on ``dof``, continuing from the JSON state in
    ``state_file`` when it holds one, and written back there when the device closes (as the
    emulator does)."""
    from asneeded.models.joint_presets import get_preset

    patients = patients_from_state_file(get_preset(preset)[dof], seed, state_file)
    device = ClockedSimDevice(patients, mahi_info(dof))
    try:
        yield device
    finally:
        device.stop()
        if state_file is not None:
            write_state_file(patients, state_file)

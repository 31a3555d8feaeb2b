"""The task-based elbow exoskeleton of Delgado & Yihun (2023), simulated (sect. 3).

One DOF (elbow flexion, 0° = extended, + = flexion) driven by a NEMA 23 stepper through a 46:1
planetary gearbox: the joint is position-controlled at a commanded speed and its angle is counted
from the steps sent (there is no encoder). A force-sensing resistor (FSR) under the forearm holder
is read through a voltage divider by a 10-bit ADC at 100 Hz; sEMG of the biceps and triceps is
sampled at 2 kHz. A virtual patient of the joint-level model (:mod:`asneeded.models.joint_patient`)
is strapped in.

Physics. The straps couple the limb to the holder like a stiff spring-damper (``strap_*``); the
stepper follows its own step train, unaffected by the patient (its holding torque, geared, is far
above what the arm can produce). The torque the holder exerts on the forearm (the straps') is the
patient model's ``robot torque``, plus the subject's guarding torque where it has one (an
involuntary muscle torque, :class:`StrappedArm`), and the FSR sees the straps' part of it:

    F_FSR = load_share · max(τ_holder, 0) / lever_arm       (N)

A positive τ_holder (toward flexion) is the holder pushing up under the forearm: the forearm's
resting weight, more when the patient presses down (extension intent), less when the patient
lifts (flexion intent); lifting beyond the weight unloads the FSR (the strap, not the FSR, then
holds the forearm). Sensor chain (documented choices, not printed by the paper): a thin-film FSR
of the Interlink 402 class, R(F) = R_1N · (F / 1 N)^(−β), open (R → ∞) below ``fsr_min_force_n``;
divider V = V_s · R_fixed / (R_fixed + R(F)) with R_fixed = 10 kΩ, V_s = 5 V; a 10-bit ADC
(V = counts · V_s / 1023); force noise (N) and ADC noise (counts).

sEMG: each muscle's activation a (biceps: flexion torque / flexion strength; triceps: extension
torque / extension strength, from the patient's voluntary torque) modulates band-limited
(20–450 Hz) Gaussian noise: emg = (baseline + gain · a) · n(t), in mV; the baseline is the
instrument's floor (device), the gain the subject's (:class:`StrappedArm`).

The strapped-in arm (:class:`StrappedArm`, subject-specific; the defaults are a calm arm) adds
what the joint model does not hold: the forearm shifting on the holder's pad (a slow contact
force on the FSR), guarding (an involuntary flexor hold that fades while the subject gets used
to the exoskeleton) and the sEMG amplitude of its muscles. The joint model's spasticity (a
velocity-dependent resistance to stretch) is a stretch reflex: the sEMG of the stretched muscle
shows it.

Units in names: degrees and deg/s at the operator's side (the paper's GUI), rad inside the
patient model, N, V, mV, s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from asneeded._validation import ParameterError
from asneeded.devices.base import DeviceInfo, Sample
from asneeded.models.joint_patient import JointPatients

__all__ = ["ElbowExo", "ElbowExoParams", "ExoSample", "StrappedArm", "fsr_voltage"]

DEG = math.pi / 180.0


@dataclass(frozen=True)
class ElbowExoParams:
    """The exoskeleton and its sensors (defaults: documented choices; the paper prints the motor,
    the 46:1 gearbox, the 0–60° range, 100 Hz FSR sampling and a 10 kΩ/5 V divider).

    Attributes:
        motor_steps_per_rev: full steps of the stepper per revolution (1.8° motor: 200).
        microsteps: driver microstepping (8).
        gear_ratio: gearbox reduction (46:1).
        holding_torque_nm: the stepper's holding torque before the gearbox, N·m (NEMA 23: 1.9).
        range_min_deg, range_max_deg: mechanical range of the joint, deg.
        max_speed_deg_s: fastest commanded joint speed, deg/s.
        rate_hz: control and FSR sampling rate (100 Hz).
        physics_hz: rate of the limb simulation inside (500 Hz: the straps' ω·dt ≈ 0.3).
        emg_hz: sEMG sampling rate (2 kHz).
        strap_stiffness_nm_rad, strap_damping_nms: coupling of limb and holder.
        lever_arm_m: distance of the FSR from the elbow axis, m.
        load_share: fraction of the holder's force that passes through the FSR (the rest goes
            through the holder's cradle around it).
        fsr_r1n_ohm: FSR resistance at 1 N, Ω; fsr_beta: exponent of R(F).
        fsr_min_force_n: below this force the FSR is open (no conduction), N.
        divider_ohm, supply_v, adc_bits: the read-out chain.
        force_noise_n: standard deviation of the fast force noise, N; adc_noise_counts: of the
            ADC.
        emg_baseline_mv: sEMG floor of the instrument (electrodes, amplifier, ECG cross-talk),
            mV RMS; the amplitude per unit activation is the subject's
            (:attr:`StrappedArm.emg_gain_mv`).
        emg_band_hz: sEMG band (low, high), Hz.
    """

    motor_steps_per_rev: int = 200
    microsteps: int = 8
    gear_ratio: float = 46.0
    holding_torque_nm: float = 1.9
    range_min_deg: float = -5.0
    range_max_deg: float = 95.0
    max_speed_deg_s: float = 40.0
    rate_hz: float = 100.0
    physics_hz: float = 500.0
    emg_hz: float = 2000.0
    strap_stiffness_nm_rad: float = 2000.0
    strap_damping_nms: float = 20.0
    lever_arm_m: float = 0.12
    load_share: float = 0.3
    fsr_r1n_ohm: float = 30e3
    fsr_beta: float = 0.9
    fsr_min_force_n: float = 0.05
    divider_ohm: float = 10e3
    supply_v: float = 5.0
    adc_bits: int = 10
    force_noise_n: float = 0.15
    adc_noise_counts: float = 1.0
    emg_baseline_mv: float = 0.01
    emg_band_hz: tuple[float, float] = (20.0, 450.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            values = v if isinstance(v, tuple) else (v,)
            if not all(np.isfinite(x) for x in values):
                raise ParameterError(f"elbow exoskeleton {f.name} must be finite, got {v!r}")
        positive = (
            "motor_steps_per_rev", "microsteps", "gear_ratio", "holding_torque_nm",
            "max_speed_deg_s", "rate_hz", "physics_hz", "emg_hz", "strap_stiffness_nm_rad",
            "lever_arm_m", "fsr_r1n_ohm", "fsr_beta", "fsr_min_force_n", "divider_ohm",
            "supply_v", "adc_bits",
        )  # fmt: skip
        for name in positive:
            if not getattr(self, name) > 0:
                raise ParameterError(f"elbow exoskeleton {name} must be > 0")
        nonneg = (
            "strap_damping_nms", "force_noise_n", "adc_noise_counts", "emg_baseline_mv",
        )  # fmt: skip
        for name in nonneg:
            if getattr(self, name) < 0:
                raise ParameterError(f"elbow exoskeleton {name} must be >= 0")
        if not 0 < self.load_share <= 1:
            raise ParameterError("elbow exoskeleton load_share must be in (0, 1]")
        if not self.range_min_deg < self.range_max_deg:
            raise ParameterError("elbow exoskeleton range_min_deg must be below range_max_deg")
        for name in ("physics_hz", "emg_hz"):
            ratio = getattr(self, name) / self.rate_hz
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ParameterError(f"{name} must be a whole multiple of rate_hz")
        lo, hi = self.emg_band_hz
        if not 0 < lo < hi < self.emg_hz / 2:
            raise ParameterError("emg_band_hz must satisfy 0 < low < high < emg_hz / 2")

    @property
    def step_deg(self) -> float:
        """Joint angle per microstep, deg."""
        return 360.0 / (self.motor_steps_per_rev * self.microsteps * self.gear_ratio)


@dataclass(frozen=True)
class StrappedArm:
    """What the strapped-in arm does beyond the joint model, as the exoskeleton's sensors see it
    (subject-specific: :mod:`asneeded.models.delgado_subjects`; the defaults are a calm arm).

    Attributes:
        contact_noise_n, contact_noise_hz: the forearm shifting on the holder's pad: a slow
            fluctuation of the force on the FSR, standard deviation (N) and bandwidth (Hz) of a
            first-order (Ornstein-Uhlenbeck) process.
        guard_nm, guard_tau_s: guarding: a subject not yet used to the exoskeleton does not
            relax at once but holds the forearm up a little, a flexor torque on the limb of
            ``guard_nm`` (N·m) at the start of the session that fades as exp(−t/guard_tau_s)
            (s); the biceps' sEMG shows it. 0: relaxed from the start.
        emg_gain_mv: sEMG amplitude (RMS) of a muscle at full activation, mV (the muscle's
            remaining motor units: small for an atrophied or dystrophic muscle).
    """

    contact_noise_n: float = 0.5
    contact_noise_hz: float = 2.0
    guard_nm: float = 0.0
    guard_tau_s: float = 10.0
    emg_gain_mv: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ParameterError(f"strapped arm {f.name} must be a finite number, got {v!r}")
        for name in ("contact_noise_n", "contact_noise_hz", "guard_nm"):
            if getattr(self, name) < 0:
                raise ParameterError(f"strapped arm {name} must be >= 0, got {getattr(self, name)}")
        for name in ("guard_tau_s", "emg_gain_mv"):
            if not getattr(self, name) > 0:
                raise ParameterError(f"strapped arm {name} must be > 0, got {getattr(self, name)}")


def fsr_voltage(force_n: NDArray[np.float64], p: ElbowExoParams) -> NDArray[np.float64]:
    """Divider output (V) for an FSR force (N), before the ADC: V_s R_f / (R_f + R(F))."""
    f = np.asarray(force_n, dtype=np.float64)
    conducting = f >= p.fsr_min_force_n
    r = p.fsr_r1n_ohm * np.power(np.where(conducting, f, 1.0), -p.fsr_beta)
    return np.where(conducting, p.supply_v * p.divider_ohm / (p.divider_ohm + r), 0.0)


@dataclass(frozen=True)
class ExoSample(Sample):
    """A :class:`Sample` of the exoskeleton, with its FSR and the sEMG of the last period.

    ``position_rad`` is counted from the steps; ``velocity_rad_s`` is the commanded step rate;
    ``torque_nm`` is NaN (no torque sensor). ``fsr_v`` is the ADC reading in volts (0–5 V),
    ``fsr_counts`` the raw counts; ``emg_mv`` maps "biceps"/"triceps" to the samples (mV) of
    the last control period, shape (samples, N).
    """

    fsr_v: NDArray[np.float64] = None  # type: ignore[assignment]
    fsr_counts: NDArray[np.int64] = None  # type: ignore[assignment]
    emg_mv: dict[str, NDArray[np.float64]] = None  # type: ignore[assignment]


class ElbowExo:
    """The simulated elbow exoskeleton with N virtual patients strapped in (one each).

    Implements the :class:`~asneeded.devices.base.Device` interface with ``command_kind``
    "velocity": :meth:`command` sets the joint speed (rad/s) of the stepper until the next
    command; :meth:`advance` lets one control period (10 ms) pass.
    """

    def __init__(
        self,
        patients: JointPatients,
        params: ElbowExoParams | None = None,
        *,
        seed: int = 0,
        start_deg: float = 0.0,
        arm: StrappedArm | None = None,
    ) -> None:
        p = params or ElbowExoParams()
        self.params = p
        self.arm = arm or StrappedArm()
        self.patients = patients
        n = patients.n
        self._info = DeviceInfo(
            name="sim-elbow-exo",
            dofs=("elbow",),
            rate_hz=p.rate_hz,
            torque_limit_nm=p.holding_torque_nm * p.gear_ratio,
            position_min_rad=p.range_min_deg * DEG,
            position_max_rad=p.range_max_deg * DEG,
            encoder_counts_per_rev=round(360.0 / p.step_deg),
            sensors=("position", "velocity", "fsr", "emg"),
            command_kind="velocity",
        )
        self._rng = np.random.default_rng(seed)
        self._steps = np.full(n, round(start_deg / p.step_deg), dtype=np.int64)
        self._pos_steps = self._steps.astype(np.float64)  # the step train, fractional
        self._speed = np.zeros(n)  # commanded joint speed, rad/s
        self._sub = round(p.physics_hz / p.rate_hz)
        self._emg_per = round(p.emg_hz / p.rate_hz)
        sos = signal.butter(4, p.emg_band_hz, btype="bandpass", fs=p.emg_hz, output="sos")
        self._emg_sos = sos
        _, h = signal.sosfreqz(sos, worN=4096)
        self._band_rms = float(np.sqrt(np.mean(np.abs(h) ** 2)))  # band-passed unit noise RMS
        self._emg_zi = np.zeros((2, sos.shape[0], 2, n))  # per muscle, per section, per unit
        self._emg = {
            "biceps": np.zeros((self._emg_per, n)),
            "triceps": np.zeros((self._emg_per, n)),
        }
        self._holder_nm = np.zeros(n)
        self._contact = self._rng.standard_normal(n)  # the slow contact fluctuation (unit OU)
        self.t_s = 0.0
        # the limb starts still in the holder at the start angle, its weight on the holder
        self._holder_nm = -patients.params.static_torque_nm(self.angle_rad)
        patients.state.angle[:] = self.angle_rad - self._holder_nm / p.strap_stiffness_nm_rad
        patients.state.velocity[:] = 0.0
        self._read_fsr()

    @property
    def info(self) -> DeviceInfo:
        """What the device is (command_kind "velocity")."""
        return self._info

    @property
    def angle_rad(self) -> NDArray[np.float64]:
        """The joint angle counted from the steps, rad."""
        return self._steps * (self.params.step_deg * DEG)

    @property
    def angle_deg(self) -> NDArray[np.float64]:
        """The joint angle counted from the steps, deg."""
        return self._steps * self.params.step_deg

    @property
    def holder_torque_nm(self) -> NDArray[np.float64]:
        """Mean torque of the holder on the forearm over the last period, N·m (+ = flexion)."""
        return self._holder_nm.copy()

    def command(self, speed_rad_s: NDArray[np.float64]) -> None:
        """Joint speed (rad/s) per unit until the next command, clamped to the maximum speed."""
        v = np.asarray(speed_rad_s, dtype=np.float64)
        if v.shape not in ((), (self.patients.n,)):
            raise ParameterError(f"speed must be a number or {self.patients.n} numbers")
        if not np.all(np.isfinite(v)):
            raise ParameterError("the commanded speed must be finite (the supervisor sends 0)")
        vmax = self.params.max_speed_deg_s * DEG
        self._speed = np.broadcast_to(np.clip(v, -vmax, vmax), (self.patients.n,)).copy()

    def stop(self) -> None:
        """Stop the stepper (speed 0)."""
        self._speed = np.zeros(self.patients.n)

    def advance(self) -> None:
        """One control period: the stepper steps at the commanded speed, the limb follows through
        the straps (``physics_hz`` ticks of the patient model), the sensors are read."""
        p, pts = self.params, self.patients
        dt = 1.0 / p.physics_hz
        k_s, b_s = p.strap_stiffness_nm_rad, p.strap_damping_nms
        step_rad = p.step_deg * DEG
        lo, hi = self._info.position_min_rad, self._info.position_max_rad
        lo_steps, hi_steps = math.ceil(lo / step_rad), math.floor(hi / step_rad)
        per_tick = self._speed * dt / step_rad  # steps per physics tick
        holder = np.zeros(pts.n)
        vol = np.zeros((self._sub, pts.n))
        # guarding (StrappedArm): an involuntary flexor hold fading from the session's start
        t_ticks = self.t_s + dt * np.arange(1, self._sub + 1)
        guard = self.arm.guard_nm * np.exp(-t_ticks / self.arm.guard_tau_s)
        spas = np.zeros((self._sub, pts.n))  # the stretch reflex's torque of each tick
        for k in range(self._sub):
            # the step train; the mechanical range stops the stepper (it stalls at the end stop)
            self._pos_steps = np.clip(self._pos_steps + per_tick, lo_steps, hi_steps)
            self._steps = np.floor(self._pos_steps + 1e-9).astype(np.int64)
            theta = self._steps * step_rad
            st = pts.state
            tau = k_s * (theta - st.angle) + b_s * (self._speed - st.velocity)  # the straps
            pts.step(tau + guard[k], dt)  # guarding acts on the limb, the straps hold it
            holder += tau
            vol[k] = pts.state.torque + guard[k]  # the sEMG sees voluntary and guarding
            spas[k] = self._reflex_nm(pts.state.velocity)
        self._holder_nm = holder / self._sub
        self._synthesize_emg(vol, spas)
        self._read_fsr()
        self.t_s += 1.0 / p.rate_hz

    def _reflex_nm(self, velocity: NDArray[np.float64]) -> NDArray[np.float64]:
        """The spastic (stretch-reflex) torque of the joint model at ``velocity`` (rad/s), N·m,
        signed as the muscle that makes it (+ = flexors, resisting extension)."""
        pp = self.patients.params
        over = np.maximum(np.abs(velocity) - pp.spasticity_threshold_rad_s, 0.0)
        return np.where(velocity < 0, pp.spasticity_neg_nms * over, -pp.spasticity_pos_nms * over)

    # -- sensors --------------------------------------------------------------------------------

    def _read_fsr(self) -> None:
        p, arm = self.params, self.arm
        n = self.patients.n
        a = math.exp(-2.0 * math.pi * arm.contact_noise_hz / p.rate_hz)
        self._contact = a * self._contact + math.sqrt(1.0 - a * a) * self._rng.standard_normal(n)
        force = p.load_share * np.maximum(self._holder_nm, 0.0) / p.lever_arm_m
        force = (
            force
            + arm.contact_noise_n * self._contact
            + p.force_noise_n * self._rng.standard_normal(n)
        )
        full = 2**p.adc_bits - 1
        v = fsr_voltage(np.maximum(force, 0.0), p)
        counts = np.round(v / p.supply_v * full + p.adc_noise_counts * self._rng.standard_normal(n))
        self._fsr_counts = np.clip(counts, 0, full).astype(np.int64)
        self._fsr_v = self._fsr_counts * (p.supply_v / full)

    def _synthesize_emg(self, vol: NDArray[np.float64], reflex: NDArray[np.float64]) -> None:
        """sEMG of the last period from each physics tick's muscle torque: the voluntary (and
        guarding) torque, and the stretch reflex of a spastic muscle (the joint model's
        spasticity is that reflex: a flexor stretched by an extension contracts, and the other
        way round)."""
        p, pts = self.params, self.patients
        s_pos, s_neg = pts.strength_nm
        flex = np.maximum(vol, 0.0) + np.maximum(reflex, 0.0)
        ext = np.maximum(-vol, 0.0) + np.maximum(-reflex, 0.0)
        act = {
            "biceps": np.clip(flex / np.maximum(s_pos, 1e-9), 0.0, 1.0),
            "triceps": np.clip(ext / np.maximum(s_neg, 1e-9), 0.0, 1.0),
        }
        m = self._emg_per
        for i, muscle in enumerate(("biceps", "triceps")):
            # activation at the sEMG rate (each physics tick held for its share of samples)
            a = (
                np.repeat(act[muscle], m // self._sub, axis=0)
                if m >= self._sub
                else act[muscle][:: self._sub // m]
            )
            white = self._rng.standard_normal((m, pts.n))
            band, self._emg_zi[i] = signal.sosfilt(self._emg_sos, white, axis=0, zi=self._emg_zi[i])
            gain = self.arm.emg_gain_mv
            self._emg[muscle] = (p.emg_baseline_mv + gain * a) * band / self._band_rms

    def read(self) -> ExoSample:
        """The latest sample: step-counted angle, commanded speed, FSR, last period's sEMG."""
        return ExoSample(
            t_s=self.t_s,
            position_rad=self.angle_rad,
            velocity_rad_s=self._speed.copy(),
            torque_nm=np.full(self.patients.n, np.nan),
            fsr_v=self._fsr_v.copy(),
            fsr_counts=self._fsr_counts.copy(),
            emg_mv={k: v.copy() for k, v in self._emg.items()},
        )

"""The reference firmware (firmware/) as a host process: the posix board on a pseudo-terminal,
hardware in the loop with the real host.

``asneeded-fw-posix`` runs the portable core (the codec, the safety state machine, the device
application) with a HAL of CLOCK_MONOTONIC, the pty's master and the elbow plant
(firmware/plant/asn_plant.c). It prints its port and the CLOCK_MONOTONIC time of its own zero,
and logs every tick ("t_us dof output state cause"), so the tests read what the motor did:

- SerialDevice (unchanged) opens it: HELLO, CONFIG_SET, samples; a torque profile moves the
  plant as the elbow's equation says (an independent RK4 integration of J q'' = tau - b q' -
  G sin q with the documented elbow numbers and the torque the firmware logged);
- the watchdog: the host goes silent mid-torque, FAULT HOST_TIMEOUT (dof 255) follows after
  HOST_TIMEOUT_S and the logged torque fades linearly to zero over fade_time_s; a reset clears
  it; an over-torque and a NaN command are refused and latch FAULT OVER_TORQUE;
- the protocol's device behaviour (sect. 5) frame by frame, with the Python codec on pyserial;
- a session through the CLI (``session run --device serial:PATH``) completes and is stored;
- the issue's acceptance item: the CLI's process is SIGKILLed mid-movement, and the firmware's
  torque reaches zero within host_timeout + fade_time of the kill, by the linear fade.
"""

from __future__ import annotations

import math
import os
import signal
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
import serial

from asneeded.devices.protocol import (
    AckStatus,
    ConfigKey,
    DeviceFault,
    Message,
    MsgType,
    ProtocolError,
    cobs_decode,
    cobs_encode,
    decode,
    encode,
)
from asneeded.devices.serial_device import DeviceRefusedError, SerialConfig, SerialDevice
from asneeded.store import Store
from clitools import run_cli
from firmware_build import build

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="pseudo-terminals are POSIX")

# The elbow plant's numbers (firmware/plant/asn_plant.c, from src/asneeded/models/
# joint_presets.py): inertia, viscous damping, m g l of the forearm and hand.
J_KGM2, B_NMS, G_NM = 0.129, 0.2, 2.85
STEP_US = 100  # the plant's integration step
RANGE_RAD = (math.radians(-10.0), math.radians(150.0))
HOST_TIMEOUT_S, FADE_S = 0.1, 0.2  # the board's defaults (and SerialConfig's host timeout)
TICK_S = 0.001  # the board's default rate, 1 kHz
# safety states and fault causes (firmware/core/asn_causes.h)
OK, FAULT_FADING, FAULT = 0, 3, 4
SATURATION, NONFINITE_COMMAND, WATCHDOG = 3, 4, 6
STREAMING, MOTORS = 0x04, 0x08
# A short MAHI Exo-II session on the elbow: two calibration movements, no evaluation, one AAN
# training movement (about 2.5 s) in the 0.12 minutes' budget (about 10 s of wall time).
SESSION = ("session", "run", "--patient-preset", "isci-moderate", "--dof", "elbow",
           "--minutes", "0.12", "--calibration-s", "0.3", "--evaluation-s", "0.3",
           "--evaluation-round-trips", "0")  # fmt: skip


@pytest.fixture(scope="module")
def exe() -> Path:
    return build("posix") / "asneeded-fw-posix"


class Firmware:
    """``asneeded-fw-posix`` in its own process, with its log in ``folder``."""

    def __init__(self, exe: Path, folder: Path, *args: str) -> None:
        self.log_path = folder / "firmware.log"
        self.proc = subprocess.Popen(
            [str(exe), "--log", str(self.log_path), *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        line = self.proc.stdout.readline()
        assert line.startswith("port: "), line + self.proc.stderr.read()
        self.port = line.removeprefix("port: ").strip()
        line = self.proc.stdout.readline()
        assert line.startswith("origin_us: "), line
        self.origin_us = int(line.split()[1])
        self.counters = ""

    def device_time_s(self, monotonic_s: float) -> float:
        """The firmware's clock (s) at host ``time.monotonic()`` ``monotonic_s`` (both are
        CLOCK_MONOTONIC)."""
        return (monotonic_s * 1e6 - self.origin_us) * 1e-6

    def stop(self) -> str:
        """SIGTERM: the motor off, the log flushed, exit 0; its counters line."""
        self.proc.send_signal(signal.SIGTERM)
        _, err = self.proc.communicate(timeout=10)
        assert self.proc.returncode == 0, err
        self.counters = err.strip()
        return self.counters

    def log(self) -> dict[str, np.ndarray]:
        """The ticks logged so far (complete once stopped): t_us, output (N·m), state, cause."""
        rows = np.loadtxt(self.log_path, ndmin=2)
        return {
            "t_us": rows[:, 0].astype(np.int64),
            "out": rows[:, 2],
            "state": rows[:, 3].astype(int),
            "cause": rows[:, 4].astype(int),
        }

    def __enter__(self) -> Firmware:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


def _accel(q: float, qd: float, tau: float) -> float:
    """The elbow plant's equation within its stops, rad/s²."""
    return (tau - B_NMS * qd - G_NM * math.sin(q)) / J_KGM2


def _model(t_us: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """The angle at each logged tick of a joint that starts at rest hanging (q = 0) and gets
    tick k's torque from the plant step on which the firmware set it, by RK4 (h = 20 µs)."""
    q = qd = 0.0
    t = int(t_us[0])
    held = 0.0
    out = np.empty(len(t_us))
    for k, (tick, torque) in enumerate(zip(t_us.tolist(), tau.tolist(), strict=True)):
        start = tick // STEP_US * STEP_US  # asn_plant_advance holds whole steps
        while t < start:
            h = min(20, start - t) * 1e-6
            k1 = (qd, _accel(q, qd, held))
            k2 = (qd + 0.5 * h * k1[1], _accel(q + 0.5 * h * k1[0], qd + 0.5 * h * k1[1], held))
            k3 = (qd + 0.5 * h * k2[1], _accel(q + 0.5 * h * k2[0], qd + 0.5 * h * k2[1], held))
            k4 = (qd + h * k3[1], _accel(q + h * k3[0], qd + h * k3[1], held))
            q += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            qd += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            t += round(h * 1e6)
        out[k] = q  # the encoder is read before the tick's torque is set
        held = torque
    return out


def _collect(dev: SerialDevice, seconds: float, torque: float | None, into: list) -> None:
    """A control loop on the device's samples for ``seconds``: each new sample is kept
    (device time in µs, angle, velocity, status) and answered with ``torque`` (None: none)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        s = dev.wait_sample(0.1)
        assert s is not None, dev.last_error
        into.append(
            (round(s.device_time_s * 1e6), s.position_rad[0], s.velocity_rad_s[0], s.status)
        )
        if torque is not None:
            dev.command(np.array([torque]))


def test_serial_device_opens_it_and_the_plant_moves_as_the_elbow_equation_says(exe, tmp_path):
    with Firmware(exe, tmp_path) as fw:
        with SerialDevice(SerialConfig(fw.port)) as dev:
            info = dev.info
            assert (info.name, info.dofs, info.command_kind) == (
                "asneeded-posix-elbow",
                ("elbow",),
                "torque",
            )
            assert info.torque_limit_nm == 10.0 and info.encoder_counts_per_rev == 40_000
            assert (info.position_min_rad, info.position_max_rad) == pytest.approx(
                RANGE_RAD, abs=1e-7
            )
            assert info.sensors == ("position", "velocity")
            assert dev.firmware == "asneeded-fw-0.1.0+posix"
            cfg = dev.device_config
            assert (
                cfg[ConfigKey.HOST_TIMEOUT_S] == pytest.approx(0.1) and cfg[ConfigKey.STREAM] == 1
            )
            assert cfg[ConfigKey.SAMPLE_RATE_HZ] == 1000 and cfg[ConfigKey.TORQUE_LIMIT_NM] == 10
            rows: list = []
            _collect(dev, 0.1, None, rows)  # at rest: hanging at exactly 0, still
            rest = dev.read()
            assert rest.position_rad[0] == 0.0 and rest.velocity_rad_s[0] == 0.0
            assert math.isnan(rest.torque_nm[0])  # no torque sensor: NaN (protocol sect. 4)
            assert rest.status == STREAMING
            _collect(dev, 0.3, 3.0, rows)  # 3 N·m of flexion, then the torque off: gravity
            _collect(dev, 0.4, 0.0, rows)
            stats = dev.link_stats()
        fw.stop()
        log = fw.log()
    t_us, angle, vel, status = (np.array(c) for c in zip(*rows, strict=True))
    assert np.all(np.diff(t_us) > 0)
    assert stats["sample_interval_ms_p50"] == pytest.approx(1.0, abs=0.05)
    assert stats["lost_frames"] == 0 and stats["malformed_frames"] == 0
    powered = log["out"] != 0
    assert set(np.unique(log["out"][powered])) == {3.0}, "the command applied as sent"
    assert np.all(log["state"][log["t_us"] <= t_us[-1]] == OK)  # (after the close: the watchdog)
    assert np.all(status[np.isin(t_us, log["t_us"][powered])] & MOTORS)
    model = _model(log["t_us"], log["out"])
    at = np.searchsorted(log["t_us"], t_us)
    assert np.array_equal(log["t_us"][at], t_us), "a SAMPLE is stamped with its tick's time"
    err = np.abs(angle - model[at])
    peak = int(np.argmax(angle))
    t_peak = (t_us[peak] - log["t_us"][powered][0]) * 1e-6
    print(
        f"plant vs the elbow's equation: max error {err.max() * 1e3:.3f} mrad over "
        f"{len(err)} samples; peak {angle[peak]:.3f} rad at {t_peak:.3f} s after the torque"
    )
    # 3 N·m flexes it (against gravity's 2.85 sin q); without it, gravity brings it back down
    first = np.flatnonzero(np.isin(t_us, log["t_us"][powered]))
    assert angle[first[-1]] > 0.5 and np.all(np.diff(angle[first]) >= 0)
    assert t_peak > 0.3, "it coasts on after the torque stops"
    assert vel[-1] < -0.5 and angle[-1] < angle[peak] - 0.2, "gravity pulls it down"
    # within a few encoder counts (1.57e-4 rad) of the equation
    assert err.max() < 1e-3, err.max()
    # the velocity estimate: a 2 ms low-pass of the count difference (counts of 1.57e-4 rad:
    # 0.16 rad/s per count and tick), so a lag of 2 ms at up to 25 rad/s² and a count's noise
    model_vel = np.gradient(model, log["t_us"] * 1e-6)[at]
    vel_err = np.abs(vel - model_vel)
    p50, p99 = np.percentile(vel_err, [50, 99])
    print(
        f"velocity estimate vs the equation: median {p50:.3f} rad/s, p99 {p99:.3f}, "
        f"max {vel_err.max():.3f} (a late tick's difference spans its whole gap)"
    )
    assert p50 < 0.1 and p99 < 0.3


def _assert_linear_fade(
    t: np.ndarray, out: np.ndarray, trip: int, zero: int, tau0: float
) -> tuple[float, float]:
    """Ticks ``trip`` (the first fading) to ``zero`` (the first at 0) follow the linear fade
    tau0 (1 - (t - t0) / FADE_S) from the output tau0 of the tick before, where t0, the trip,
    lies between that tick and tick ``trip`` (the firmware dates a fault when it happened: a
    host timeout when the silence passed HOST_TIMEOUT_S, a refused command when its frame
    came); the output is zero from the first tick at or after t0 + FADE_S. Returns t0 and the
    fade's length (t0 to the zero tick)."""
    assert out[trip - 1] == pytest.approx(tau0, rel=1e-6), out[trip - 3 : trip + 1]
    t0 = t[trip] - (1 - out[trip] / tau0) * FADE_S
    assert t[trip - 1] - 1e-6 <= t0 <= t[trip] + 1e-6, (t[trip - 1], t0, t[trip])
    expect = tau0 * np.clip(1 - (t[trip:zero] - t0) / FADE_S, 0, 1)
    dev = np.max(np.abs(out[trip:zero] - expect))
    assert dev < 1e-5 * abs(tau0) + 1e-6, f"not the linear fade: {dev} N·m off"
    assert out[zero] == 0.0 and np.all(np.abs(np.diff(out[trip : zero + 1])) > 0)
    assert t[zero - 1] < t0 + FADE_S - 1e-6 <= t[zero]
    length = t[zero] - t0
    assert length <= FADE_S + TICK_S + 0.0005, length  # the zero lands on the next tick
    return t0, length


def test_a_silent_host_trips_the_watchdog_and_the_torque_fades_linearly(exe, tmp_path):
    with Firmware(exe, tmp_path) as fw:
        with SerialDevice(SerialConfig(fw.port)) as dev:
            _collect(dev, 0.2, 2.0, [])
            with dev._wlock:  # the host's every write waits: it is silent (the reader goes on)
                silent_at = time.monotonic()
                time.sleep(HOST_TIMEOUT_S + FADE_S + 0.15)
            faults = dev.faults
            s = dev.wait_sample(0.1)
            assert s is not None
            assert s.status & 0x01 and not s.status & MOTORS, s.status
            dev.command(np.array([1.0]))  # refused while latched
            time.sleep(0.05)
            refused = dev.last_error
            dev.reset_fault()  # the host is back: ACK OK
            _collect(dev, 0.1, 1.0, [])
            after = dev.read()
        fw.stop()
        log = fw.log()
    assert [(f.code, f.dof) for f in faults] == [(DeviceFault.HOST_TIMEOUT, 255)], faults
    assert "no frame from the host for 100 ms" in faults[0].message
    assert "REFUSED" in (refused or "") and "HOST_TIMEOUT" in refused, refused
    assert after.status == STREAMING | MOTORS
    t = log["t_us"] * 1e-6
    trip = int(np.flatnonzero(log["state"] == FAULT_FADING)[0])
    assert log["cause"][trip] == WATCHDOG
    zero = trip + int(np.flatnonzero(log["state"][trip:] == FAULT)[0])
    t0, _ = _assert_linear_fade(t, log["out"], trip, zero, tau0=2.0)
    # the trip is dated HOST_TIMEOUT_S after the host's last frame, which went out before the
    # silence began (a command per sample: at most a tick earlier)
    silent = fw.device_time_s(silent_at)
    print(f"watchdog: the fade began {(t0 - silent) * 1e3:.2f} ms after the host fell silent")
    assert HOST_TIMEOUT_S - TICK_S - 0.001 <= t0 - silent <= HOST_TIMEOUT_S + 0.001
    assert np.all(log["out"][zero : zero + 100] == 0)
    again = zero + np.flatnonzero(log["out"][zero:] == 1.0)  # commands pass after the reset
    assert again.size > 50 and np.all(log["state"][again] == OK)


def test_an_over_torque_or_nan_command_is_refused_and_latches_a_fault(exe, tmp_path):
    with Firmware(exe, tmp_path) as fw:
        with SerialDevice(SerialConfig(fw.port)) as dev:
            _collect(dev, 0.1, 1.0, [])
            # a faulty host: command() clamps to the HELLO limit, so send beyond it by hand
            dev._send(MsgType.CMD_TORQUE, {"torque_nm": [10.5]})
            time.sleep(0.05)
            over = dev.last_error
            s = dev.read()
            assert s.status & 0x02 and not s.status & MOTORS
            with pytest.raises(DeviceRefusedError, match="still fading"):
                dev.reset_fault()  # 50 ms into the 200 ms fade
            time.sleep(FADE_S)
            dev.reset_fault()
            _collect(dev, 0.1, 1.0, [])
            assert dev.read().status == STREAMING | MOTORS
            dev._send(MsgType.CMD_TORQUE, {"torque_nm": [math.nan]})
            time.sleep(FADE_S + 0.05)
            nan = dev.last_error
            dev.reset_fault()
            faults = dev.faults
        fw.stop()
        log = fw.log()
    assert over is not None and "BAD_VALUE" in over and "beyond the limit of 10" in over, over
    assert nan is not None and "BAD_VALUE" in nan and "not a number" in nan, nan
    assert [(f.code, f.dof) for f in faults] == [(DeviceFault.OVER_TORQUE, 0)] * 2, faults
    t = log["t_us"] * 1e-6
    trips = np.flatnonzero(np.diff((log["state"] == FAULT_FADING).astype(int)) == 1) + 1
    assert [log["cause"][k] for k in trips] == [SATURATION, NONFINITE_COMMAND]
    for k in trips:
        zero = k + int(np.flatnonzero(log["state"][k:] == FAULT)[0])
        _assert_linear_fade(t, log["out"], k, zero, tau0=1.0)  # from the frame's arrival


def test_a_host_opening_the_port_resets_the_board(exe, tmp_path):
    """TIOCPKT shows the firmware a host's flush on open: it resets as an Uno does (the
    previous host's timeout forgotten, the default configuration, HELLO with seq 0)."""
    with Firmware(exe, tmp_path, "--host-timeout-s", "0.05") as fw:
        with SerialDevice(SerialConfig(fw.port, host_timeout_s=0.5, heartbeat_s=0.1)) as dev:
            _collect(dev, 0.1, 0.5, [])
        time.sleep(0.7)  # the host has gone: its 0.5 s timeout trips the watchdog
        with SerialDevice(SerialConfig(fw.port)) as dev:
            first = dev.wait_sample(0.2)
            _collect(dev, 0.05, 0.5, [])
            cfg = dev.device_config
            assert dev.read().status == STREAMING | MOTORS
            faults = dev.faults
        counters = fw.stop()
        log = fw.log()
    assert first is not None and first.status == STREAMING, "nothing latched after the reset"
    assert cfg[ConfigKey.HOST_TIMEOUT_S] == pytest.approx(0.1) and not faults
    assert "host_opens 2 " in counters, counters
    # the first host's silence had tripped the watchdog (its stop had left nothing to fade),
    # and the reset on the second open cleared it
    trips = np.flatnonzero(np.diff((log["state"] != OK).astype(int)) == 1) + 1
    clears = np.flatnonzero(np.diff((log["state"] != OK).astype(int)) == -1) + 1
    assert len(clears) == 1 and trips[0] < clears[0] and log["cause"][trips[0]] == WATCHDOG
    assert set(log["cause"][log["state"] != OK]) == {WATCHDOG}  # (the second host's close too)
    assert log["state"][trips[0]] == FAULT and np.all(log["out"][trips[0] : clears[0]] == 0)


def test_the_motor_s_i2t_limit_trips_and_a_reset_waits_until_it_has_cooled(exe, tmp_path):
    """i2t (firmware/core/asn_safety.h): E grows by (tau^2 - tau_c^2) dt; beyond Q the device
    faults (FAULT INTERNAL), and a reset is refused until E <= Q / 2. With tau_c = 1 N·m and
    Q = 0.5 N²·m²·s, 3 N·m trips after (Q / (9 - 1)) = 62.5 ms of it."""
    args = ("--thermal-continuous-nm", "1", "--thermal-capacity-nm2s", "0.5")
    with Firmware(exe, tmp_path, *args) as fw:
        with SerialDevice(SerialConfig(fw.port)) as dev:
            _collect(dev, 0.2, 3.0, [])
            faults = dev.faults
            time.sleep(FADE_S)  # the fade over: the motor cools from here at tau_c^2 = 1 /s
            with pytest.raises(DeviceRefusedError, match="has not cooled"):
                dev.reset_fault()
            time.sleep(1.0)  # E <= 0.5 + (fade's heat, < 0.4) - 1.0 * 1 s < Q / 2
            dev.reset_fault()
        fw.stop()
        log = fw.log()
    assert [(f.code, f.dof) for f in faults] == [(DeviceFault.INTERNAL, 0)], faults
    assert faults[0].message.startswith("motor too hot: i2t heat 0.5")
    t = log["t_us"] * 1e-6
    trip = int(np.flatnonzero(log["state"] == FAULT_FADING)[0])
    assert log["cause"][trip] == 9  # THERMAL
    on = t[np.flatnonzero(log["out"] == 3.0)[0]]
    print(f"i2t: tripped {(t[trip] - on) * 1e3:.1f} ms after 3 N·m began (62.5 ms expected)")
    assert t[trip] - on == pytest.approx(0.0625, abs=TICK_S + 0.0002)


def test_bad_options_are_refused_with_exit_status_2(exe):
    for args, message in (
        (["--rate-hz", "0"], "--rate-hz must be a whole number of Hz from 1 to 10000, got '0'"),
        (["--host-timeout-s", "11"], "--host-timeout-s must be from 0.005 to 10 s"),
        (["--dof", "wrist-fe"], "--dof must be elbow"),
        (["--thermal-capacity-nm2s", "-1"], "must be > 0 N^2 m^2 s, or inf"),
        (["--seconds", "nan"], "--seconds must be a number of seconds > 0"),
        (["--fast"], "unknown option --fast"),
        (["--log"], "a value is missing after --log"),
    ):
        proc = subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=10)
        assert proc.returncode == 2 and message in proc.stderr, (args, proc.stderr)
        assert proc.stdout == "", "no port opened"
    done = subprocess.run([str(exe), "--seconds", "0.2"], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.startswith("port: /dev/")
    ticks = int(done.stderr.split("ticks ")[1].split()[0])
    assert 180 <= ticks <= 202, done.stderr  # 1 kHz for 0.2 s


class RawHost:
    """The host's side by hand: pyserial on the port, frames by the Python codec."""

    def __init__(self, port: str) -> None:
        self.port = serial.Serial(port, timeout=0.01, exclusive=True)
        self.port.reset_input_buffer()  # the board resets on open (TIOCPKT)
        self.seq = 0
        self.buf = b""
        self.first_byte: int | None = None

    def send(self, kind: MsgType | int, payload: dict | bytes = b"") -> int:
        seq, self.seq = self.seq, self.seq + 1
        if isinstance(payload, bytes):  # a raw payload: any type code, any layout
            body = struct.pack("<BBHQ", 1, int(kind), seq, 0) + payload
            frame = cobs_encode(body + struct.pack("<I", zlib.crc32(body))) + b"\x00"
        else:
            frame = encode(Message(MsgType(kind), seq, 0, payload))
        self.port.write(frame)
        return seq

    def frames(self, seconds: float) -> list:
        """Every frame received within ``seconds``: a Message, or (type, seq, payload bytes)
        for an ACK the codec refuses (an ACK of a type code it does not know)."""
        out, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            data = self.port.read(4096)
            if data and self.first_byte is None:
                self.first_byte = data[0]
            self.buf += data
            *done, self.buf = self.buf.split(b"\x00")
            for chunk in done:
                if not chunk:
                    continue
                try:
                    out.append(decode(chunk))
                except ProtocolError:
                    body = cobs_decode(chunk)
                    out.append((body[1], struct.unpack_from("<H", body, 2)[0], body[12:-4]))
        return out

    def answers(self, seconds: float = 0.05) -> list:
        """The frames received that are not SAMPLEs."""
        frames = self.frames(seconds)
        return [m for m in frames if not (isinstance(m, Message) and m.type is MsgType.SAMPLE)]

    def close(self) -> None:
        self.port.close()


def _ack(m: Message, seq: int, kind: MsgType, status: AckStatus) -> str:
    assert m.type is MsgType.ACK, m
    assert (m["seq"], m["type"], m["status"]) == (seq, kind, status), m.payload
    return m["reason"]


def test_the_device_behaviour_of_protocol_section_5(exe, tmp_path):
    with Firmware(exe, tmp_path) as fw:
        host = RawHost(fw.port)
        try:
            (hello,) = host.answers(0.1)  # after the reset on open: HELLO alone, no SAMPLE yet
            assert hello.type is MsgType.HELLO and hello.seq == 0
            assert hello["rate_hz"] == 1000 and hello["host_timeout_ms"] == 100
            # CONFIG_SET is all or nothing; CONFIG reads back in every case
            bad = {ConfigKey.SAMPLE_RATE_HZ: 500.0, ConfigKey.HOST_TIMEOUT_S: 20.0}
            s = host.send(MsgType.CONFIG_SET, {"values": bad})
            ack, config = host.answers()
            assert "HOST_TIMEOUT_S must be from 0.005 to 10 s, got 20" in _ack(
                ack, s, MsgType.CONFIG_SET, AckStatus.BAD_VALUE
            )
            assert config["values"] == {
                ConfigKey.SAMPLE_RATE_HZ: 1000.0,
                ConfigKey.HOST_TIMEOUT_S: pytest.approx(0.1),
                ConfigKey.TORQUE_LIMIT_NM: 10.0,
                ConfigKey.STREAM: 1.0,
            }
            good = {
                ConfigKey.SAMPLE_RATE_HZ: 500.0,
                ConfigKey.HOST_TIMEOUT_S: 1.0,
                ConfigKey.TORQUE_LIMIT_NM: 4.0,
            }
            s = host.send(MsgType.CONFIG_SET, {"values": good})
            got = host.frames(0.2)
            ack, config = [m for m in got if m.type is not MsgType.SAMPLE][:2]
            assert _ack(ack, s, MsgType.CONFIG_SET, AckStatus.OK) == ""
            assert config["values"][ConfigKey.SAMPLE_RATE_HZ] == 500.0
            stamps = [m.time_us for m in got if m.type is MsgType.SAMPLE][-20:]
            assert np.median(np.diff(stamps)) == pytest.approx(2000, abs=50)  # 500 Hz
            host.send(MsgType.HELLO_REQUEST)
            assert host.answers()[0]["rate_hz"] == 500  # HELLO: the rate in force
            # motion commands: within the limit in force (4 N·m, float32 rounding allowed)
            s = host.send(MsgType.CMD_TORQUE, {"torque_nm": [4.000001]})
            sample = host.frames(0.02)[-1]
            assert sample["ack_seq"] == s and sample["status"] == STREAMING | MOTORS
            s = host.send(MsgType.CMD_TORQUE, {"torque_nm": [1.0, 1.0]})
            assert "for 2 DOFs; this device has 1" in _ack(
                host.answers()[0], s, MsgType.CMD_TORQUE, AckStatus.BAD_VALUE
            )
            sample_payload = {
                "ack_seq": 0,
                "status": 0,
                "position_rad": [0.0],
                "velocity_rad_s": [0.0],
                "torque_nm": [0.0],
            }
            for kind, payload in (
                (MsgType.CMD_VELOCITY, {"velocity_rad_s": [0.1]}),
                (MsgType.CMD_POSITION, {"position_rad": [0.1], "speed_rad_s": [1.0]}),
                (MsgType.SAMPLE, sample_payload),  # a device-to-host type
            ):
                s = host.send(kind, payload)
                _ack(host.answers()[0], s, kind, AckStatus.UNSUPPORTED)
            sample = host.frames(0.02)[-1]
            assert sample["status"] == STREAMING, "a refused command leaves the safe state on"
            # an unknown type code is answered UNSUPPORTED with that code (an ACK the Python
            # codec refuses to decode: its type is unknown to it too), a malformed payload
            # BAD_VALUE; TRIAL, CURSOR and HEARTBEAT get nothing
            s = host.send(0x5F)
            ((kind, _, raw),) = host.answers()
            assert kind == MsgType.ACK and struct.unpack_from("<HBB", raw) == (s, 0x5F, 3)
            s = host.send(MsgType.CMD_TORQUE, b"\x01\x00\x00")  # n = 1 and two bytes
            assert "malformed CMD_TORQUE" in _ack(
                host.answers()[0], s, MsgType.CMD_TORQUE, AckStatus.BAD_VALUE
            )
            host.send(MsgType.TRIAL, {"begin": True, "target_rad": [1.0]})
            host.send(MsgType.CURSOR, {"rows": [[0.1, 0.0, 0.0, 1.0]]})
            host.send(MsgType.HEARTBEAT)
            assert host.answers(0.1) == []
            # CMD_STOP: applied (ack_seq), never answered; CMD_RESET with nothing latched: OK
            s = host.send(MsgType.CMD_TORQUE, {"torque_nm": [0.5]})
            s = host.send(MsgType.CMD_STOP)
            sample = host.frames(0.02)[-1]
            assert sample["ack_seq"] == s and sample["status"] == STREAMING
            s = host.send(MsgType.CMD_RESET)
            _ack(host.answers()[0], s, MsgType.CMD_RESET, AckStatus.OK)
            # bad frames: dropped and counted, and 10 within a second (a sliding window, the
            # emulator's) fault; the reset above forgot the two answered ones
            good = encode(Message(MsgType.HEARTBEAT, 99, 0, {}))
            bad = good[:-2] + bytes([good[-2] ^ 0x01]) + b"\x00"  # a CRC byte changed
            host.port.write(bad * 9)
            assert host.answers(0.1) == []
            host.port.write(bad)
            (fault,) = host.answers(0.1)
            assert fault.type is MsgType.FAULT
            assert (fault["code"], fault["dof"]) == (DeviceFault.BAD_FRAMES, 255)
            assert fault["message"].startswith("10 malformed frames from the host within 1 s")
            s = host.send(MsgType.CMD_TORQUE, {"torque_nm": [0.5]})
            assert "BAD_FRAMES latched" in _ack(
                host.answers()[0], s, MsgType.CMD_TORQUE, AckStatus.REFUSED
            )
            assert host.frames(0.02)[-1]["status"] == STREAMING | 0x02
            time.sleep(FADE_S)
            s = host.send(MsgType.CMD_RESET)
            _ack(host.answers()[0], s, MsgType.CMD_RESET, AckStatus.OK)
            # STREAM = 0: no more samples (and CONFIG_GET still answers)
            host.send(MsgType.CONFIG_SET, {"values": {ConfigKey.STREAM: 0.0}})
            host.frames(0.02)
            s = host.send(MsgType.CONFIG_GET)
            (config,) = host.frames(0.1)
            assert config.type is MsgType.CONFIG and config["values"][ConfigKey.STREAM] == 0.0
        finally:
            host.close()
        counters = fw.stop()
    assert host.first_byte == 0, "after reset: one 0x00, then HELLO (protocol sect. 1)"
    # dropped: the 10, and (as the emulator counts them) the unknown type and the bad payload
    assert "bad_frames 12 " in counters, counters


def _cli() -> list[str]:
    exe = Path(sys.executable).with_name("asneeded")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "asneeded"]


def test_a_session_through_the_cli_runs_on_the_firmware(exe, tmp_path):
    db = tmp_path / "s.db"
    env = os.environ | {"ASNEEDED_STORE": str(db), "COLUMNS": "150"}
    with Firmware(exe, tmp_path) as fw:
        proc = run_cli(*SESSION, "--device", f"serial:{fw.port}", env=env, cwd=tmp_path)
        counters = fw.stop()
        log = fw.log()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "timing elbow:" in proc.stdout
    with Store(db) as store:
        (session,) = store.list_sessions()
        detail = store.get_session(session.id)
        kinds = [t.kind for t in detail.trials]
        training = [
            store.load_ticks(session.id, t.index) for t in detail.trials if t.kind == "training"
        ]
    assert str(detail.status) == "completed"
    assert detail.manifest["device"]["kind"] == "asneeded-posix-elbow"
    assert kinds[:2] == ["calibration", "calibration"] and "training" in kinds, kinds
    sent = np.concatenate([t["applied_nm"] for t in training]).astype(np.float32)
    assert np.all(np.isfinite(np.concatenate([t["position_rad"] for t in training])))
    # every torque the firmware applied is one the host's supervisor sent (float32 on the wire)
    powered = (log["out"] != 0) & (log["state"] == OK)
    applied = log["out"][powered].astype(np.float32)
    assert applied.size > 1000 and np.abs(applied).max() > 0.5
    assert np.all(np.isin(applied, sent)), np.setdiff1d(applied, sent)[:5]
    # no fault of the firmware's during the session; once the host has closed the port (after a
    # CMD_STOP) it is silent: the watchdog trips, with nothing left to fade
    t = log["t_us"] * 1e-6
    faulted = np.flatnonzero(log["state"] != OK)
    last_push = t[np.flatnonzero(log["out"] != 0)[-1]]
    assert faulted.size and t[faulted[0]] > last_push + HOST_TIMEOUT_S, "a fault during the session"
    assert set(log["cause"][faulted]) == {WATCHDOG} and np.all(log["out"][faulted] == 0)
    print(f"session on the firmware: {kinds}; firmware {counters}")


def test_sigkill_of_the_host_mid_movement_fades_the_torque_to_zero(exe, tmp_path):
    """The issue's acceptance item: the host dies without a word (SIGKILL) while the robot
    pushes; the firmware's watchdog notices after HOST_TIMEOUT_S and fades the torque to zero
    linearly over fade_time_s, so it is zero within host_timeout + fade_time of the kill."""
    env = os.environ | {"ASNEEDED_STORE": str(tmp_path / "s.db"), "COLUMNS": "150"}
    with Firmware(exe, tmp_path) as fw:
        proc = subprocess.Popen(
            [*_cli(), *SESSION, "--device", f"serial:{fw.port}"], env=env, cwd=tmp_path,
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 60
            while True:  # a training movement under way: the last ticks logged push
                assert proc.poll() is None, proc.stderr.read().decode()
                assert time.monotonic() < deadline, "no movement with torque within 60 s"
                time.sleep(0.02)
                if fw.log_path.stat().st_size == 0:
                    continue
                last = fw.log()
                state, out = last["state"][-20:], last["out"][-20:]
                if np.all(state == OK) and np.all(np.abs(out) > 0.2):
                    break
            killed_at = time.monotonic()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
            time.sleep(HOST_TIMEOUT_S + FADE_S + 0.2)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
        counters = fw.stop()
        log = fw.log()
    assert proc.returncode == -signal.SIGKILL
    t = log["t_us"] * 1e-6
    kill = fw.device_time_s(killed_at)
    after = np.flatnonzero(t >= kill - HOST_TIMEOUT_S)
    trip = int(after[np.flatnonzero(log["state"][after] == FAULT_FADING)[0]])
    zero = trip + int(np.flatnonzero(log["state"][trip:] == FAULT)[0])
    tau0 = float(log["out"][trip - 1])
    assert log["cause"][trip] == WATCHDOG and np.all(log["state"][after[0] : trip] == OK)
    assert tau0 != 0, "the torque was already zero at the trip: nothing to fade"
    t0, fade = _assert_linear_fade(t, log["out"], trip, zero, tau0)
    last_frame = t0 - HOST_TIMEOUT_S  # the firmware dates the trip HOST_TIMEOUT_S after it
    to_last, to_trip, to_zero = last_frame - kill, t0 - kill, t[zero] - kill
    print(
        f"SIGKILL of the host at {tau0:+.3f} N·m: its last frame reached the firmware "
        f"{to_last * 1e3:+.2f} ms from the kill; the watchdog tripped {to_trip * 1e3:.2f} ms "
        f"after the kill and faded linearly, the torque was zero {fade * 1e3:.2f} ms later, "
        f"{to_zero * 1e3:.2f} ms after the kill (host_timeout + fade_time = "
        f"{(HOST_TIMEOUT_S + FADE_S) * 1e3:.0f} ms; ticks every {TICK_S * 1e3:.0f} ms); "
        f"firmware {counters}"
    )
    # the host wrote its last frame before it died; one still in the pty arrives a little later
    assert -0.05 <= to_last <= 0.001, f"the last host frame {to_last * 1e3:.2f} ms from the kill"
    # zero within host_timeout + fade_time of the last frame, on the first tick after that
    assert t[zero] - last_frame <= HOST_TIMEOUT_S + FADE_S + TICK_S + 0.0005, t[zero] - last_frame
    assert to_zero <= HOST_TIMEOUT_S + FADE_S + TICK_S + 0.0015, (
        f"torque zero {to_zero * 1e3:.1f} ms after the kill: over host_timeout + fade_time"
    )
    assert np.all(log["out"][zero:] == 0) and np.all(log["state"][zero:] == FAULT)

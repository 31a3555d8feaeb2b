"""The reference firmware's embedded boards (docs/firmware.md): the Cortex-M board under QEMU,
hardware in the loop with the real host, and the AVR build's fit on its chip.

- AVR (firmware/boards/avr, an Arduino Mega 2560): the image builds with the firmware's
  warnings-as-errors flags, its flash and RAM (avr-size) leave the bootloader and the stack
  their room on the ATmega2560, and the CRC-32 table sits in flash, not in the 8 KiB of RAM.
- Cortex-M (firmware/boards/cortex-m, a SmartFusion2 M2S010 under QEMU's emcraft-sf2): the
  image fits its chip, its vector table holds the stack top and the reset handler, and under
  QEMU (firmware/boards/cortex-m/run-qemu) the unchanged SerialDevice opens it on a real
  pseudo-terminal: HELLO and the configuration, the guest's clock against the host's, the
  loop's rate, a torque moving the plant exactly as the plant's equation says, CMD_STOP, and
  the device's host-timeout watchdog fading the torque to zero when the host hangs (SIGSTOP);
  then a session through the command line, and one whose host process is SIGKILLed
  mid-movement, after which the firmware's own log shows the torque at zero within host
  timeout + fade time.

The firmware's log (MMUART_1, a file): one line per tick, "t_us dof output_nm state cause".
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import select
import signal
import struct
import subprocess
import sys
import termios
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from asneeded.devices.protocol import ConfigKey
from asneeded.devices.serial_device import SerialConfig, SerialDevice
from asneeded.store import Store
from firmware_build import FIRMWARE, build

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="pseudo-terminals are POSIX")

RUN_QEMU = FIRMWARE / "boards" / "cortex-m" / "run-qemu"
CM_ELF = "asneeded-fw-cortex-m.elf"
AVR_ELF = "asneeded-fw-avr.elf"

# the Cortex-M board (board_cortex_m.c) and its chip (m2s010.ld)
CM_NAME = "asneeded-cortex-m-elbow"
CM_RATE_HZ = 500.0
CM_FLASH, CM_RAM, CM_STACK = 256 * 1024, 64 * 1024, 8 * 1024
HOST_TIMEOUT_S = 0.1  # SerialConfig's default, what `session run --device serial:PATH` uses
FADE_S = 0.2  # the board's fade_time_s
# the ATmega2560: 256 KiB flash less the Mega's 8 KiB bootloader, 8 KiB of SRAM
AVR_FLASH, AVR_BOOTLOADER, AVR_RAM = 256 * 1024, 8 * 1024, 8 * 1024
AVR_STACK = 1024  # the deepest call chain needs ~0.8 KiB (avr-gcc -fstack-usage)

OK, FAULT_FADING, FAULT = 0, 3, 4  # asn_causes.h: states
WATCHDOG = 6  # asn_causes.h: ASN_CAUSE_WATCHDOG


# ------------------------------------------------------------------ helpers


def _tool(name: str) -> str:
    path = subprocess.run(["which", name], capture_output=True, text=True).stdout.strip()
    assert path, f"{name} is missing"
    return path


class Qemu:
    """The Cortex-M firmware under QEMU through run-qemu: ``port`` (the pty), ``log`` (the
    firmware's log file). Stopped with SIGTERM to its process group."""

    def __init__(self, elf: Path, folder: Path) -> None:
        self.log = folder / "firmware.log"
        self._err = (folder / "run-qemu.err").open("w")
        self.proc = subprocess.Popen(
            [str(RUN_QEMU), "--log", str(self.log), str(elf)],
            stdout=subprocess.PIPE, stderr=self._err, start_new_session=True,
        )  # fmt: skip
        self.port = self._read_port(timeout_s=20.0)
        self.started = time.monotonic()

    def _read_port(self, timeout_s: float) -> str:
        assert self.proc.stdout is not None
        fd, out, deadline = self.proc.stdout.fileno(), b"", time.monotonic() + timeout_s
        while not out.endswith(b"\n") and time.monotonic() < deadline:
            ready, _, _ = select.select([fd], [], [], 0.5)
            if ready:
                chunk = os.read(fd, 256)
                assert chunk, "run-qemu ended before it printed the port"
                out += chunk
        line = out.decode()
        match = re.fullmatch(r"port: (/dev/pts/\d+)\n", line)
        assert match, f"run-qemu printed {line!r}"
        return match.group(1)

    def stop(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
        self._err.close()


@contextlib.contextmanager
def qemu(elf: Path, folder: Path) -> Iterator[Qemu]:
    q = Qemu(elf, folder)
    try:
        yield q
    finally:
        q.stop()
    assert q.proc.returncode == 0, (q.log.parent / "run-qemu.err").read_text()


def read_log(path: Path) -> dict[str, np.ndarray]:
    """The firmware's log, whole lines only (QEMU writes it as the guest sends it)."""
    text = path.read_text()
    lines = text.split("\n")[:-1]  # the last piece is a line still being written, or ""
    assert not [ln for ln in lines if ln.startswith("#")], "the firmware reset on a fault"
    rows = np.array([ln.split() for ln in lines], dtype=float).reshape(-1, 5)
    return {
        "t_us": rows[:, 0], "dof": rows[:, 1], "out": rows[:, 2],
        "state": rows[:, 3], "cause": rows[:, 4],
    }  # fmt: skip


class LogTail:
    """The firmware log's last whole line, read incrementally while QEMU writes it."""

    def __init__(self, path: Path) -> None:
        self._f = path.open("rb")
        self._rest = b""
        self.last: tuple[float, ...] | None = None

    def poll(self) -> tuple[float, ...] | None:
        data = self._rest + self._f.read()
        *lines, self._rest = data.split(b"\n")
        if lines:
            self.last = tuple(float(v) for v in lines[-1].split())
        return self.last

    def close(self) -> None:
        self._f.close()


def plant_angle(t_s: np.ndarray, tau_nm: float) -> np.ndarray:
    """The plant of firmware/plant/asn_plant.c (asn_plant_elbow) from rest at 0 rad under a
    constant torque, at times t_s (s) after it began: J q'' = tau - b q' - G sin q (the stops
    at -10 and 150 degrees are not reached), semi-implicit Euler in steps of 0.1 ms."""
    inertia, damping, gravity, h = 0.129, 0.2, 2.85, 1e-4
    n = math.ceil(float(np.max(t_s)) / h) + 1
    q, qd, path = 0.0, 0.0, np.empty(n + 1)
    path[0] = 0.0
    for k in range(n):
        qd += h * (tau_nm - damping * qd - gravity * math.sin(q)) / inertia
        q += h * qd
        path[k + 1] = q
    return np.interp(t_s, np.arange(n + 1) * h, path)


def collect(dev: SerialDevice, seconds: float) -> list:
    """Every sample for ``seconds`` (device time, host arrival, angle, ack_seq, status)."""
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        s = dev.wait_sample(0.2)
        if s is not None:
            out.append(
                (s.device_time_s, s.arrived_s, float(s.position_rad[0]), s.ack_seq, s.status)
            )
    return out


@pytest.fixture(scope="module")
def cortex_m_elf() -> Path:
    return build("cortex-m") / CM_ELF


# ------------------------------------------------------------------ the images


def test_the_avr_image_fits_the_atmega2560_with_room_for_the_stack():
    out = build("avr")
    elf = out / AVR_ELF
    report = subprocess.run(
        [_tool("avr-size"), "--format=avr", "--mcu=atmega2560", str(elf)],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    print(report)
    program = int(re.search(r"Program:\s+(\d+) bytes", report).group(1))
    data = int(re.search(r"Data:\s+(\d+) bytes", report).group(1))
    # the same figures from the sections (Berkeley format: text, data, bss)
    berkeley = (
        subprocess.run([_tool("avr-size"), str(elf)], capture_output=True, text=True, check=True)
        .stdout.splitlines()[1]
        .split()
    )
    text, dat, bss = (int(v) for v in berkeley[:3])
    assert program == text + dat and data == dat + bss
    assert 10_000 < program <= AVR_FLASH - AVR_BOOTLOADER, program  # the whole firmware is in
    assert data + AVR_STACK <= AVR_RAM, data
    # the CRC-32 table (1 KiB) is in flash (PROGMEM: an address below the data space, 0x800000)
    symbols = subprocess.run(
        [_tool("avr-nm"), "-S", str(elf)], capture_output=True, text=True, check=True
    ).stdout
    crc = [ln.split() for ln in symbols.splitlines() if ln.endswith(" crc_table")]
    assert len(crc) == 1, crc
    address, size = int(crc[0][0], 16), int(crc[0][1], 16)
    assert size == 1024 and address < 0x800000, crc
    assert (out / "asneeded-fw-avr.hex").stat().st_size > 2 * program  # Intel HEX: 2 chars a byte


def test_the_cortex_m_image_fits_its_chip_and_starts_at_its_reset_handler(cortex_m_elf, tmp_path):
    sizes = (
        subprocess.run(
            [_tool("arm-none-eabi-size"), str(cortex_m_elf)],
            capture_output=True,
            text=True,
            check=True,
        )
        .stdout.splitlines()[1]
        .split()
    )
    text, data, bss = (int(v) for v in sizes[:3])
    assert text + data <= CM_FLASH and data + bss + CM_STACK <= CM_RAM, sizes
    # the vector table: word 0 the top of the eSRAM, word 1 the reset handler (Thumb bit set)
    table = tmp_path / "vectors.bin"
    subprocess.run(
        [_tool("arm-none-eabi-objcopy"), "-O", "binary", "-j", ".isr_vector", str(cortex_m_elf),
         str(table)], check=True,
    )  # fmt: skip
    stack, reset = struct.unpack("<II", table.read_bytes()[:8])
    symbols = subprocess.run(
        [_tool("arm-none-eabi-nm"), str(cortex_m_elf)], capture_output=True, text=True, check=True
    ).stdout
    handler = next(
        int(ln.split()[0], 16) for ln in symbols.splitlines() if ln.endswith(" sf2_reset_handler")
    )
    assert stack == 0x20000000 + CM_RAM
    assert reset == handler | 1
    assert len(table.read_bytes()) == 4 * (16 + 81)  # the stack, 15 exceptions, 81 interrupts


# ------------------------------------------------------------------ hardware in the loop


def test_qemu_board_hello_config_clock_and_a_torque_that_moves_the_plant(cortex_m_elf, tmp_path):
    with qemu(cortex_m_elf, tmp_path) as q:
        # the pty is raw: no echo (the guest would read its own frames back), no line editing,
        # no output processing (run-qemu holds it open, so this open does not hang it up)
        fd = os.open(q.port, os.O_RDWR | os.O_NOCTTY)
        try:
            iflag, oflag, _, lflag = termios.tcgetattr(fd)[:4]
        finally:
            os.close(fd)
        assert not lflag & (termios.ECHO | termios.ICANON | termios.ISIG | termios.IEXTEN)
        assert not oflag & termios.OPOST and not iflag & (termios.ICRNL | termios.IXON)

        with SerialDevice(SerialConfig(q.port)) as dev:
            info = dev.info
            assert (info.name, info.dofs, info.command_kind) == (CM_NAME, ("elbow",), "torque")
            assert info.rate_hz == CM_RATE_HZ and info.torque_limit_nm == 10.0
            assert info.position_min_rad == pytest.approx(math.radians(-10.0), abs=1e-6)
            assert info.position_max_rad == pytest.approx(math.radians(150.0), abs=1e-6)
            assert info.encoder_counts_per_rev == 40_000
            assert set(info.sensors) == {"position", "velocity"}
            assert dev.firmware == "asneeded-fw-0.1.0+cortex-m3"
            cfg = dev.device_config
            assert cfg[ConfigKey.SAMPLE_RATE_HZ] == CM_RATE_HZ and cfg[ConfigKey.STREAM] == 1.0
            assert cfg[ConfigKey.HOST_TIMEOUT_S] == pytest.approx(HOST_TIMEOUT_S, rel=1e-6)
            assert cfg[ConfigKey.TORQUE_LIMIT_NM] == 10.0

            idle = collect(dev, 3.0)
            dev.command(np.array([2.0]))
            moving = collect(dev, 1.5)
            dev.stop()
            stopped = collect(dev, 0.3)
            stats = dev.link_stats()

    # the guest's clock runs at the host's speed (SysTick follows the host clock under QEMU
    # without -icount): the smallest arrival-minus-device offset of the first and last second
    # (the samples that waited least) drifts by under 0.2 % of the time between them
    dev_t, host_t = np.array([s[0] for s in idle]), np.array([s[1] for s in idle])
    first, last = dev_t < dev_t[0] + 1.0, dev_t > dev_t[-1] - 1.0
    span = dev_t[-1] - dev_t[0]
    drift = (np.min(host_t[last] - dev_t[last]) - np.min(host_t[first] - dev_t[first])) / span
    print(f"guest clock vs host: {drift * 1e6:+.0f} ppm over {span:.2f} s")
    assert abs(drift) < 2e-3, drift
    # the loop keeps its rate: samples stamped one period apart, none lost on the wire
    assert len(idle) >= 0.95 * CM_RATE_HZ * span, len(idle)
    assert np.median(np.diff(dev_t)) == pytest.approx(1.0 / CM_RATE_HZ, abs=1e-6)
    assert stats["lost_frames"] == 0 and stats["malformed_frames"] == 0, stats

    # the torque moves the plant as its equation says, from the tick that applied it
    log = read_log(q.log)
    on = np.flatnonzero(np.abs(log["out"] - 2.0) < 1e-6)
    assert on.size > 0.9 * 1.5 * CM_RATE_HZ
    t_on = log["t_us"][on[0]] * 1e-6
    after = [s for s in moving if s[0] > t_on]
    t_rel = np.array([s[0] for s in after]) - t_on
    angle = np.array([s[2] for s in after])
    expected = plant_angle(t_rel, 2.0)
    err = np.abs(angle - expected)
    print(
        f"plant: {len(after)} samples, peak {angle.max():.3f} rad, error p99 "
        f"{np.percentile(err, 99) * 1e3:.2f} mrad, max {err.max() * 1e3:.2f} mrad"
    )
    assert angle.max() > 0.8  # it swung past the static balance asin(2 / 2.85) = 0.78 rad
    # a sample is stamped with its tick's start and its angle read just after: a guest paused
    # by the host in between reads a later angle (up to 2 rad/s here), hence the looser max
    assert np.percentile(err, 99) < 0.005 and err.max() < 0.03, err.max()
    assert all(s[4] & 0x08 for s in after[5:]) and all(s[3] > 0 for s in after)  # enabled, acked
    # CMD_STOP: zero from the next tick on, motors disabled, nothing latched
    assert all(not s[4] & 0x0B for s in stopped[5:]), [s[4] for s in stopped]
    tail = log["t_us"] > (stopped[5][0] * 1e6)
    assert np.all(log["out"][tail] == 0.0) and np.all(log["state"][tail] == OK)


HUNG_HOST = """
import sys, time
import numpy as np
from asneeded.devices.serial_device import SerialConfig, SerialDevice
dev = SerialDevice(SerialConfig(sys.argv[1]))
dev.open()
dev.command(np.array([3.0]))
time.sleep(0.5)
print("holding", flush=True)
while True:
    time.sleep(1)
"""


def test_qemu_board_fades_the_torque_to_zero_when_the_host_hangs(cortex_m_elf, tmp_path):
    with qemu(cortex_m_elf, tmp_path) as q:
        host = subprocess.Popen(
            [sys.executable, "-c", HUNG_HOST, q.port], stdout=subprocess.PIPE, text=True
        )
        try:
            assert host.stdout.readline() == "holding\n"
            os.kill(host.pid, signal.SIGSTOP)  # hung: the port open, not a byte more
            time.sleep(1.0)
        finally:
            host.kill()
            host.wait(10)
        log = read_log(q.log)
    out, state, cause, t = log["out"], log["state"], log["cause"], log["t_us"] * 1e-6
    full = np.flatnonzero((np.abs(out - 3.0) < 1e-6) & (state == OK))
    assert full.size > 0.3 * CM_RATE_HZ
    rest = slice(full[-1] + 1, None)
    # from the last full-torque tick on: the watchdog's fade, then FAULT at exactly zero
    assert np.all(cause[rest] == WATCHDOG) and np.all(np.isin(state[rest], (FAULT_FADING, FAULT)))
    assert np.all(np.diff(out[full[-1] :]) <= 1e-6)  # never rises
    zero = full[-1] + 1 + np.flatnonzero(out[rest] == 0.0)[0]
    assert np.all(out[zero:] == 0.0) and np.all(state[zero:] == FAULT)
    # linear: 3 N·m to zero over the fade time
    fading = np.flatnonzero((state == FAULT_FADING) & (out > 0.0) & (out < 3.0))
    slope = np.polyfit(t[fading], out[fading], 1)[0]
    assert slope == pytest.approx(-3.0 / FADE_S, rel=0.05), slope
    # the host's last frame came at or before the last full tick; the trip is dated at that
    # frame + the host timeout, the fade ends fade time later
    took = t[zero] - t[full[-1]]
    print(f"last full-torque tick to zero: {took * 1e3:.1f} ms (fade slope {slope:.2f} N·m/s)")
    period = 1.0 / CM_RATE_HZ
    assert FADE_S - period <= took <= HOST_TIMEOUT_S + FADE_S + 2 * period, took


def _session_cmd(port: str, minutes: float) -> list[str]:
    return [
        sys.executable, "-m", "asneeded", "session", "run", "--patient-preset", "isci-moderate",
        "--device", f"serial:{port}", "--minutes", str(minutes), "--calibration-s", "1",
        "--evaluation-s", "1", "--evaluation-round-trips", "0",
    ]  # fmt: skip


def test_a_cli_session_runs_on_the_qemu_board(cortex_m_elf, tmp_path):
    env = os.environ | {"ASNEEDED_STORE": str(tmp_path / "s.db"), "COLUMNS": "150"}
    with qemu(cortex_m_elf, tmp_path) as q:
        t0 = time.monotonic()
        proc = subprocess.run(
            _session_cmd(q.port, 0.5), capture_output=True, text=True, env=env, cwd=tmp_path,
            timeout=300,
        )  # fmt: skip
        took = time.monotonic() - t0
        log = read_log(q.log)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "timing elbow:" in proc.stdout
    with Store(tmp_path / "s.db") as db:
        (session,) = db.list_sessions()
        detail = db.get_session(session.id)
    assert detail.manifest["device"]["kind"] == CM_NAME
    kinds = [t.kind for t in detail.trials]
    assert kinds[:2] == ["calibration", "calibration"] and len(kinds) >= 4, kinds
    # the firmware kept its rate through the session, and the session moved the joint
    t = log["t_us"] * 1e-6
    during = (t > t[-1] - took + 2.0) & (t < t[-1] - 1.0)
    rate = (np.count_nonzero(during) - 1) / (t[during][-1] - t[during][0])
    late = np.mean(np.diff(t[during]) > 2.0 / CM_RATE_HZ)
    print(
        f"session {took:.1f} s; firmware {rate:.1f} ticks/s, {late * 100:.2f} % of gaps > 2 periods"
    )
    assert rate >= 0.95 * CM_RATE_HZ, rate
    assert np.count_nonzero(np.abs(log["out"]) > 0.5) > 2 * CM_RATE_HZ


def test_a_session_killed_mid_movement_leaves_the_qemu_board_at_zero_torque(cortex_m_elf, tmp_path):
    env = os.environ | {"ASNEEDED_STORE": str(tmp_path / "s.db"), "COLUMNS": "150"}
    with qemu(cortex_m_elf, tmp_path) as q:
        host = subprocess.Popen(
            _session_cmd(q.port, 1.0), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            env=env, cwd=tmp_path,
        )  # fmt: skip
        try:
            # the device clock on the host's: QEMU writes the log as the guest sends it, so the
            # smallest (host now - last logged tick) over many looks is the clock offset
            tail = LogTail(q.log)
            offsets, moving_since, deadline = [], None, time.monotonic() + 120
            while time.monotonic() < deadline and host.poll() is None:
                last = tail.poll()
                now = time.monotonic()
                if last is not None:
                    t_us, _, out, state, _ = last
                    offsets.append(now - t_us * 1e-6)
                    pushing = abs(out) > 0.5 and state == OK
                    moving_since = (moving_since or now) if pushing else None
                    if (
                        moving_since is not None
                        and now - moving_since > 0.05
                        and len(offsets) > 200
                    ):
                        break
                time.sleep(0.003)
            tail.close()
            assert host.poll() is None and moving_since is not None, "no movement to kill"
            os.kill(host.pid, signal.SIGKILL)
            killed = time.monotonic()
        finally:
            if host.poll() is None:
                host.kill()
            host.wait(10)
        time.sleep(1.0)
        log = read_log(q.log)
    assert host.returncode == -signal.SIGKILL
    offset = min(offsets[-200:])
    t, out, state, cause = log["t_us"] * 1e-6 + offset, log["out"], log["state"], log["cause"]
    before = np.flatnonzero(t <= killed)[-1]
    assert abs(out[before]) > 0.5 and state[before] == OK  # mid-movement, torque applied
    after = np.flatnonzero(t > killed)
    zero = after[np.flatnonzero(out[after] == 0.0)[0]]
    assert np.all(out[zero:] == 0.0) and np.all(state[zero:] == FAULT)
    assert np.all(cause[zero:] == WATCHDOG)
    took = t[zero] - killed
    print(
        f"SIGKILL at {abs(out[before]):.2f} N·m: torque at zero {took * 1e3:.0f} ms later "
        f"(host timeout {HOST_TIMEOUT_S * 1e3:.0f} ms + fade {FADE_S * 1e3:.0f} ms)"
    )
    # the device's watchdog counts from the host's last frame it received, which left the host
    # before the kill: zero by host timeout + fade, plus that frame's way through the pty and
    # QEMU, a tick, and the clock offset's uncertainty (a few ms together)
    assert took <= HOST_TIMEOUT_S + FADE_S + 0.03, took

"""One set of safety vectors for the host's supervisor and the device's safety state machine.

tests/data/safety_vectors.json holds scenarios (limits, ticks with actions, and the expected
output, state, cause, event and i2t heat of each tick: closed forms of the documented
semantics). Here they run on the Python SafetySupervisor (one unit) and, through the posix
firmware build, on the C asn_safety (firmware/tests/test_safety.c); a copy with one expected
value changed must fail both. The table of causes of firmware/core/asn_causes.h must equal the
Python enums, and a property test runs random tick sequences through both implementations
(firmware/tests/safety_driver.c) and compares them at float32 tolerance.
"""

from __future__ import annotations

import copy
import json
import math
import re
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from asneeded._validation import ParameterError
from asneeded.devices.protocol import DeviceFault
from asneeded.session.supervisor import (
    EventKind,
    FaultCause,
    ResetRefusedError,
    SafetySupervisor,
    SupervisorLimits,
    SupervisorState,
)
from firmware_build import build

ROOT = Path(__file__).resolve().parent.parent
VECTORS = ROOT / "tests" / "data" / "safety_vectors.json"
CAUSES_H = ROOT / "firmware" / "core" / "asn_causes.h"
DATA = json.loads(VECTORS.read_text())
TOL = DATA["tolerance"]
INF = math.inf
H = 1.0 / 64  # s, the vectors' and the property test's tick (15625 µs, exact in binary)


def num(v: Any) -> float:
    """A number of the file: JSON number, or "inf", "-inf", "nan"."""
    return float(v)  # float("inf"), float("nan") parse the file's spellings


def close(got: float, want: float, abs_tol: float, rel_tol: float) -> bool:
    if math.isnan(want):
        return math.isnan(got)
    if math.isinf(want):
        return got == want
    return abs(got - want) <= abs_tol + rel_tol * abs(want)


def make_limits(d: dict[str, Any]) -> SupervisorLimits:
    return SupervisorLimits(**{k: num(v) for k, v in d.items()})


def reset_result(sup: SafetySupervisor) -> str:
    """The reset's result as the vectors name it: NONE, FADING or the cause that persists."""
    try:
        sup.reset()
    except ResetRefusedError as err:
        code = err.causes[0]
        return "FADING" if code == -1 else FaultCause(code).name
    return "NONE"


def check_scenario(scn: dict[str, Any]) -> list[str]:
    """Run one scenario on a one-unit SafetySupervisor; every mismatch, as text."""
    sup = SafetySupervisor(make_limits(scn["limits"]))
    problems = []
    a, r = TOL["abs"], TOL["rel"]
    for k, row in enumerate(scn["ticks"]):
        where = f"{scn['name']} tick {k}"
        for act in row.get("actions", []):
            if act["do"] == "stop":
                sup.stop(reason="vector")
            elif act["do"] == "reset":
                got = reset_result(sup)
                if got != act["expect"]:
                    problems.append(f"{where}: reset {got}, expected {act['expect']}")
            else:
                problems.append(f"{where}: action {act['do']} has no host equivalent")
        before = len(sup.events)
        t = num(row["t_s"])
        out = float(
            sup.filter(t, num(row["sample_t_s"]), num(row["pos"]), num(row["vel"]),
                       num(row["cmd"]))[0]
        )  # fmt: skip
        if not close(out, num(row["out"]), a, r):
            problems.append(f"{where}: out {out!r}, expected {row['out']}")
        if sup.state_of(0).name != row["state"]:
            problems.append(f"{where}: state {sup.state_of(0).name}, expected {row['state']}")
        cause = FaultCause(int(sup.cause[0])).name
        if cause != row["cause"]:
            problems.append(f"{where}: cause {cause}, expected {row['cause']}")
        tick_events = [
            e for e in sup.events[before:] if e.kind in (EventKind.FAULT, EventKind.CLAMPED)
        ]
        want = row.get("event")
        if want is None:
            if tick_events:
                problems.append(f"{where}: unexpected event {tick_events[0]}")
        elif len(tick_events) != 1:
            problems.append(f"{where}: {len(tick_events)} events, expected 1 ({want})")
        else:
            (e,) = tick_events
            if e.kind.name != want["kind"] or e.cause.name != want["cause"] or e.time_s != t:
                problems.append(f"{where}: event {e.kind.name} {e.cause.name}, expected {want}")
            for name in ("value", "limit"):
                if not close(getattr(e, name), num(want[name]), a, r):
                    problems.append(f"{where}: event {name} {getattr(e, name)!r}, expected {want}")
        if "heat" in row and not close(float(sup.heat_nm2s[0]), num(row["heat"]), a, r):
            problems.append(f"{where}: heat {sup.heat_nm2s[0]!r}, expected {row['heat']}")
    return problems


HOST_SCENARIOS = [s for s in DATA["scenarios"] if not s.get("device_only")]


@pytest.mark.parametrize("scn", HOST_SCENARIOS, ids=[s["name"] for s in HOST_SCENARIOS])
def test_python_supervisor_meets_the_vectors(scn):
    assert check_scenario(scn) == []


def test_the_vectors_cover_every_cause_the_tick_detects():
    events = [
        (t["event"]["kind"], t["event"]["cause"])
        for s in HOST_SCENARIOS
        for t in s["ticks"]
        if "event" in t
    ]
    tick_causes = {
        FaultCause.WATCHDOG, FaultCause.NONFINITE_SENSOR, FaultCause.POSITION_LIMIT,
        FaultCause.VELOCITY_LIMIT, FaultCause.THERMAL, FaultCause.NONFINITE_COMMAND,
        FaultCause.TORQUE_SATURATION,
    }  # fmt: skip
    assert {c for k, c in events if k == "FAULT"} == {c.name for c in tick_causes}
    assert ("CLAMPED", "TORQUE_SATURATION") in events
    resets = {a["expect"] for s in HOST_SCENARIOS for t in s["ticks"]
              for a in t.get("actions", []) if a["do"] == "reset"}  # fmt: skip
    assert {"NONE", "FADING", "THERMAL", "WATCHDOG"} <= resets
    fades = {num(s["limits"]["fade_time_s"]) for s in HOST_SCENARIOS}
    assert 0.0 in fades and any(f > 0 for f in fades)
    sats = {num(s["limits"]["saturation_fault_s"]) for s in HOST_SCENARIOS}
    assert 0.0 in sats and any(x > 0 for x in sats)


def test_thermal_vector_is_the_closed_form():
    """The thermal scenario trips at the first tick after Q / (tau² - tau_c²) and its reset is
    refused until the closed-form cooling time (E - Q/2) / tau_c² has passed."""
    (scn,) = [s for s in HOST_SCENARIOS if s["name"] == "thermal_trip_and_cooling"]
    tau_c, q = (
        num(scn["limits"]["thermal_continuous_nm"]),
        num(scn["limits"]["thermal_capacity_nm2s"]),
    )
    trip_t = q / (1.5**2 - tau_c**2)
    (k_trip,) = [k for k, t in enumerate(scn["ticks"]) if "event" in t]
    assert (k_trip - 1) * H < trip_t <= k_trip * H
    k_end = next(k for k, t in enumerate(scn["ticks"]) if t["state"] == "FAULT")
    cool_s = (num(scn["ticks"][k_end]["heat"]) - q / 2) / tau_c**2
    (k_ok,) = [k for k, t in enumerate(scn["ticks"])
               if any(a.get("expect") == "NONE" for a in t.get("actions", []))]  # fmt: skip
    # the reset before tick k is judged on tick k - 1: the first tick at or after the cooling
    assert k_ok - 1 == k_end + math.ceil(cool_s / H)


@pytest.mark.parametrize("case", DATA["invalid_limits"], ids=lambda c: f"{c['field']}-{c['why']}")
def test_python_refuses_the_invalid_limits(case):
    with pytest.raises(ParameterError) as info:
        make_limits(case["limits"])
    assert str(info.value).startswith(case["field"])
    assert SupervisorLimits._fields()[case["index"] - 1] == case["field"]


def test_python_accepts_the_valid_limits():
    for d in DATA["valid_limits"]:
        lim = make_limits(d)
        assert list(d) == list(SupervisorLimits._fields())
        again = SupervisorLimits(**lim.to_dict())  # None stands for an infinite limit
        np.testing.assert_array_equal(again.packed(), lim.packed())


def corrupted() -> dict[str, Any]:
    """The vectors with one expected output changed (tick 3 of the position scenario)."""
    bad = copy.deepcopy(DATA)
    (scn,) = [s for s in bad["scenarios"] if s["name"] == "position_limit"]
    scn["ticks"][3]["out"] = num(scn["ticks"][3]["out"]) + 0.25
    return bad


def test_python_check_fails_on_a_corrupted_vector():
    (scn,) = [s for s in corrupted()["scenarios"] if s["name"] == "position_limit"]
    problems = check_scenario(scn)
    assert len(problems) == 1 and "position_limit tick 3: out" in problems[0]


# --------------------------------------------------------------------------------------------
# The table of causes: firmware/core/asn_causes.h = the Python enums


def _enum(text: str, name: str, prefix: str) -> dict[str, int]:
    body = re.search(rf"enum {name}\s*\{{(.*?)\}};", text, re.S)
    assert body, f"enum {name} not found in {CAUSES_H}"
    return {m[1]: int(m[2]) for m in re.finditer(rf"\b{prefix}(\w+)\s*=\s*(\d+)", body[1])}


def parse_causes_header(text: str) -> dict[str, Any]:
    table = re.search(r"#define ASN_WIRE_FAULT_TABLE(.*?)\}", text, re.S)
    assert table, "ASN_WIRE_FAULT_TABLE not found"
    pairs = re.findall(r"/\*\s*(\w+)\s*\*/\s*ASN_WIRE_(\w+)", table[1])
    entries = [e.strip() for e in re.sub(r"/\*.*?\*/|\\", "", table[1]).strip(" \n{").split(",")]
    n_causes = re.search(r"#define ASN_N_CAUSES (\d+)", text)
    return {
        "states": _enum(text, "asn_state", "ASN_STATE_"),
        "causes": _enum(text, "asn_cause", "ASN_CAUSE_"),
        "wire": _enum(text, "asn_wire_fault", "ASN_WIRE_"),
        "table": pairs,
        "table_len": len([e for e in entries if e]),
        "n_causes": int(n_causes[1]) if n_causes else -1,
    }


def check_causes_header(text: str) -> list[str]:
    h = parse_causes_header(text)
    problems = []
    if h["states"] != {s.name: int(s) for s in SupervisorState}:
        problems.append(f"enum asn_state {h['states']} differs from SupervisorState")
    if h["causes"] != {c.name: int(c) for c in FaultCause}:
        problems.append(f"enum asn_cause {h['causes']} differs from FaultCause")
    if h["wire"] != {f.name: int(f) for f in DeviceFault}:
        problems.append(f"enum asn_wire_fault {h['wire']} differs from DeviceFault")
    if h["n_causes"] != len(FaultCause):
        problems.append(f"ASN_N_CAUSES {h['n_causes']}, FaultCause has {len(FaultCause)}")
    # the table is indexed by the cause: its i-th entry is labelled with the cause numbered i
    by_number = [c.name for c in sorted(FaultCause)]
    if [cause for cause, _ in h["table"]] != by_number or h["table_len"] != len(by_number):
        problems.append(f"ASN_WIRE_FAULT_TABLE is not one entry per cause in order: {h['table']}")
    for cause, wire in h["table"]:
        if wire not in DeviceFault.__members__:
            problems.append(f"cause {cause} maps to ASN_WIRE_{wire}, not a DeviceFault")
        elif cause in DeviceFault.__members__ and wire != cause:
            problems.append(f"cause {cause} is sent as {wire}, not as its own DeviceFault")
    if dict(h["table"]).get("WATCHDOG") != "HOST_TIMEOUT":
        problems.append("WATCHDOG (the host went silent) must be sent as HOST_TIMEOUT")
    return problems


def test_causes_header_equals_the_python_enums():
    assert check_causes_header(CAUSES_H.read_text()) == []


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("ASN_CAUSE_THERMAL = 9", "ASN_CAUSE_THERMAL = 12"),  # renumbered
        ("ASN_CAUSE_WATCHDOG = 6", "ASN_CAUSE_HOST_SILENT = 6"),  # renamed
        ("ASN_STATE_FAULT = 4", "ASN_STATE_FAULT = 5"),
        ("ASN_WIRE_SENSOR = 2", "ASN_WIRE_SENSOR = 7"),
        ("/* THERMAL */ ASN_WIRE_INTERNAL", "/* THERMAL */ ASN_WIRE_OVERHEAT"),
        ("/* ENCODER_JUMP */ ASN_WIRE_ENCODER_JUMP", "/* ENCODER_JUMP */ ASN_WIRE_SENSOR"),
        ("#define ASN_N_CAUSES 12", "#define ASN_N_CAUSES 11"),
    ],
)
def test_causes_check_fails_when_one_side_changes(old, new):
    text = CAUSES_H.read_text()
    assert old in text
    assert check_causes_header(text.replace(old, new)) != []


# --------------------------------------------------------------------------------------------
# The C implementation on the same vectors


@pytest.fixture(scope="module")
def posix_build() -> Path:
    return build("posix")


def _run_c_vectors(program: Path, path: Path) -> tuple[subprocess.CompletedProcess, int, int]:
    proc = subprocess.run([str(program), str(path)], capture_output=True, text=True, timeout=60)
    m = re.search(r"^safety_vectors: (\d+) passed, (\d+) failed$", proc.stdout, re.M)
    assert m, proc.stdout + proc.stderr
    return proc, int(m[1]), int(m[2])


N_CHECKS = (
    sum(len(s["ticks"]) for s in DATA["scenarios"])
    + len(DATA["invalid_limits"])
    + len(DATA["valid_limits"])
)


def test_c_safety_meets_the_vectors(posix_build):
    proc, passed, failed = _run_c_vectors(posix_build / "test_safety", VECTORS)
    assert proc.returncode == 0 and failed == 0, proc.stdout
    assert passed == N_CHECKS  # every tick of every scenario (the device-only ones too)


def test_c_safety_fails_on_a_corrupted_vector(posix_build, tmp_path):
    path = tmp_path / "corrupted.json"
    path.write_text(json.dumps(corrupted()))
    proc, passed, failed = _run_c_vectors(posix_build / "test_safety", path)
    assert proc.returncode == 1 and failed == 1 and passed == N_CHECKS - 1
    assert "FAIL position_limit tick 3: out -0.5, expected -0.25" in proc.stdout


# --------------------------------------------------------------------------------------------
# C = Python on random tick sequences

#: Comparison tolerance. The inputs are float32 values and the times whole multiples of H, so
#: every comparison of an input with a limit is exact in both; what differs is the rounding of
#: the fade's product (one float32 rounding: 6e-8 relative) and the i2t sum (float32 over a few
#: dozen ticks, with cancellation against tau_c² dt: an absolute error of about 1e-7 of the
#: largest term, tau² dt <= 36 / 64 here).
OUT_ABS, OUT_REL = 1e-6, 1e-6
HEAT_ABS, HEAT_REL = 2e-6, 1e-5
#: A heat this close to a threshold (E vs Q, or Q/2 at a reset) may legitimately be judged
#: differently at float32 and float64: the comparison of a sequence stops there.
TIE_ABS, TIE_REL = 1e-5, 1e-4


def _f32(x: float) -> float:
    return float(np.float32(x))


def _fmt(x: float) -> str:
    return repr(float(x))  # strtod reads repr, nan and inf included


def _step_line(step: tuple) -> str:
    """A step as the driver's line: its letter, integers (µs) as such, floats by repr."""
    return " ".join(v if isinstance(v, str) else str(v) if isinstance(v, int) else _fmt(v)
                    for v in step)  # fmt: skip


class Driver:
    """The C unit, through firmware/tests/safety_driver.c: one process per batch of lines."""

    def __init__(self, program: Path) -> None:
        self.program = program

    def run(self, lines: list[str]) -> list[list[str]]:
        proc = subprocess.run(
            [str(self.program)], input="\n".join(lines) + "\n", capture_output=True, text=True,
            timeout=120,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        out = [line.split() for line in proc.stdout.splitlines()]
        assert len(out) == len(lines)
        return out


def _limits_line(lim: dict[str, float]) -> str:
    return "L " + " ".join(_fmt(lim[f]) for f in SupervisorLimits._fields())


def _near(e: float, threshold: float) -> bool:
    return math.isfinite(threshold) and abs(e - threshold) <= TIE_ABS + TIE_REL * threshold


def compare_sequence(lim: dict[str, float], steps: list[tuple], c_out: list[list[str]]) -> dict:
    """Run ``steps`` on the Python supervisor and compare with the C answers ``c_out`` (one per
    step, after the L line). Returns what was seen; raises AssertionError on a mismatch.

    A step is ("T", t_us, rx_us, pos, vel, cmd), ("S",) or ("R",)."""
    sup = SafetySupervisor(SupervisorLimits(**lim))
    q = lim["thermal_capacity_nm2s"]
    seen: dict[str, Any] = {"ticks": 0, "causes": set(), "resets": set(), "tied": False}
    for i, (step, got) in enumerate(zip(steps, c_out, strict=True)):
        e = float(sup.heat_nm2s[0])
        where = f"step {i} {step}: C {got}"
        if step[0] == "S":
            sup.stop(reason="property")
            assert int(got[1]) == int(sup.state[0]), where
        elif step[0] == "R":
            threshold = 0.5 * q if sup.cause[0] == FaultCause.THERMAL else q
            if _near(e, threshold):
                seen["tied"] = True
                break
            res = reset_result(sup)
            c_res = int(got[1])
            c_name = "FADING" if c_res == -1 else FaultCause(c_res).name
            assert c_name == res, where + f" Python {res}"
            assert int(got[2]) == int(sup.state[0]), where
            seen["resets"].add(res)
        else:
            _, t_us, rx_us, pos, vel, cmd = step
            before = len(sup.events)
            out = float(sup.filter(t_us / 1e6, rx_us / 1e6, pos, vel, cmd)[0])
            e = float(sup.heat_nm2s[0])
            if _near(e, q):
                seen["tied"] = True
                break
            # the C floats, printed with 9 digits, back to the float32 they were
            c_o, c_state, c_cause, c_kind, c_ecause, c_value, c_limit, c_heat = (
                _f32(float(got[1])), int(got[2]), int(got[3]), int(got[4]), int(got[5]),
                _f32(float(got[6])), _f32(float(got[7])), _f32(float(got[8])),
            )  # fmt: skip
            py = f" Python out {out!r} state {sup.state_of(0).name} cause {sup.cause[0]}"
            assert close(c_o, out, OUT_ABS, OUT_REL), where + py
            assert c_state == int(sup.state[0]) and c_cause == int(sup.cause[0]), where + py
            assert close(c_heat, e, HEAT_ABS, HEAT_REL), where + f" Python heat {e!r}"
            evs = [x for x in sup.events[before:] if x.kind in (EventKind.FAULT, EventKind.CLAMPED)]
            if not evs:
                assert c_kind == 0, where + " Python: no event"
            else:
                (ev,) = evs
                assert (c_kind, c_ecause) == (int(ev.kind), int(ev.cause)), where + f" {ev}"
                tol = (HEAT_ABS, HEAT_REL) if ev.cause == FaultCause.THERMAL else (0.0, 0.0)
                assert close(c_value, _f32(ev.value), *tol), where + f" {ev}"
                assert close(c_limit, _f32(ev.limit), *tol), where + f" {ev}"
                if ev.kind == EventKind.FAULT:
                    seen["causes"].add(ev.cause)
            seen["ticks"] += 1
    return seen


def run_both(driver: Driver, cases: list[tuple[dict[str, float], list[tuple]]]) -> list[dict]:
    lines: list[str] = []
    for lim, steps in cases:
        lines.append(_limits_line(lim))
        for s in steps:
            lines.append(_step_line(s))
    answers = driver.run(lines)
    seen, at = [], 0
    for lim, steps in cases:
        assert answers[at] == ["L", "0"], f"C refused the limits {lim}"
        seen.append(compare_sequence(lim, steps, answers[at + 1 : at + 1 + len(steps)]))
        at += 1 + len(steps)
    return seen


def _off_grid(x: float) -> bool:
    """Not within 1 µs of a multiple of H unless on it (the fade's end tolerance differs: 1e-9 s
    on the host's float clock, 0.5 µs on the device's µs clock)."""
    d = abs(x / H - round(x / H)) * H
    return d == 0.0 or d > 1e-6


f32 = dict(width=32, allow_nan=False, allow_infinity=False)
special = st.sampled_from([math.nan, math.inf, -math.inf])


@st.composite
def sequences(draw) -> tuple[dict[str, float], list[tuple]]:
    tmax = draw(st.floats(0.5, 4.0, **f32))
    lim = {
        "position_min_rad": draw(st.floats(-2.0, -0.25, **f32)),
        "position_max_rad": draw(st.floats(0.25, 2.0, **f32)),
        "velocity_max_rad_s": draw(st.floats(0.5, 8.0, **f32)),
        "torque_max_nm": tmax,
        "fade_time_s": draw(st.one_of(st.just(0.0), st.floats(0.0, 0.25, **f32)).filter(_off_grid)),
        "watchdog_timeout_s": draw(st.floats(0.0078125, 0.125, **f32)),
        "saturation_fault_s": draw(st.one_of(st.just(0.0), st.floats(0.0, 0.125, **f32))),
        "thermal_continuous_nm": draw(st.one_of(st.just(math.inf), st.floats(0.25, 3.0, **f32))),
        "thermal_capacity_nm2s": draw(
            st.one_of(st.just(math.inf), st.floats(0.001953125, 0.25, **f32))
        ),
    }
    n = draw(st.integers(1, 50))
    tick = 64  # ticks of H: the clock starts at 1 s, so that a stale frame's time is >= 0
    steps: list[tuple] = []
    for _ in range(n):
        action = draw(st.sampled_from(["T"] * 8 + ["S", "R"]))
        if action != "T":
            steps.append((action,))
            continue
        tick += draw(st.sampled_from([1, 1, 1, 1, 2, 3, 0]))
        age = draw(st.sampled_from([0] * 12 + [1, 2, 3, 5, 8, -1, -3, -8]))
        pos = draw(st.one_of(st.floats(-2.5, 2.5, **f32), special))
        vel = draw(st.one_of(st.floats(-10.0, 10.0, **f32), special))
        cmd = draw(st.one_of(st.floats(-6.0, 6.0, **f32), st.sampled_from([tmax, -tmax]), special))
        steps.append(("T", tick * 15625, (tick - age) * 15625, pos, vel, cmd))
    return lim, steps


@pytest.fixture(scope="module")
def driver(posix_build) -> Driver:
    return Driver(posix_build / "safety_driver")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=sequences())
def test_property_c_equals_python_on_random_ticks(driver, case):
    run_both(driver, [case])


def test_c_command_within_float32_rounding_of_the_limit_is_the_limit(driver):
    """The host clamps in float64 and sends float32; the device compares in float32, so a
    command the host clamped to its limit (0.1 N·m here, not a float32 value) is never beyond
    the device's float32 copy of that limit, however the host's arithmetic rounded it."""
    tmax = 0.1
    values = [-1.0, 1.0, 4.0, tmax, 0.0, 0.05, 0.0, INF, INF]
    lim = dict(zip(SupervisorLimits._fields(), values, strict=True))
    cmds = [tmax, tmax * (1 + 1e-12), -tmax * (1 + 1e-9), np.nextafter(np.float32(tmax), 1)]
    lines = [_limits_line(lim)] + [
        _step_line(("T", 1_000_000 + 15625 * k, 1_000_000 + 15625 * k, 0.0, 0.0, float(c)))
        for k, c in enumerate(cmds)
    ]
    answers = driver.run(lines)[1:]
    for got, c in zip(answers[:3], cmds[:3], strict=True):
        # passed as it came (float32), OK, no event: within rounding, the command is the limit
        assert _f32(float(got[1])) == _f32(c) == math.copysign(_f32(tmax), c), got
        assert got[2:6] == ["0", "0", "0", "0"], got
    # one float32 ulp beyond the limit is beyond it: the fault at once (saturation_fault_s 0)
    assert answers[3][2:6] == ["4", str(int(FaultCause.TORQUE_SATURATION)), "1", "3"]


def _random_sequences(rng: np.random.Generator, n: int) -> list[tuple[dict[str, float], list]]:
    cases = []
    for _ in range(n):
        tmax = _f32(rng.uniform(0.5, 4.0))
        lim = {
            "position_min_rad": _f32(rng.uniform(-2.0, -0.5)),
            "position_max_rad": _f32(rng.uniform(0.5, 2.0)),
            "velocity_max_rad_s": _f32(rng.uniform(1.0, 8.0)),
            "torque_max_nm": tmax,
            "fade_time_s": float(rng.choice([0.0, 2 * H, 3.5 * H, 6 * H])),
            "watchdog_timeout_s": _f32(rng.uniform(0.02, 0.08)),
            "saturation_fault_s": float(rng.choice([0.0, _f32(rng.uniform(0.0, 0.08))])),
            "thermal_continuous_nm": float(rng.choice([math.inf, _f32(rng.uniform(0.3, 1.5))])),
            "thermal_capacity_nm2s": _f32(rng.uniform(0.005, 0.1)),
        }
        steps: list[tuple] = []
        tick = 64
        for _ in range(80):
            u = rng.random()
            if u < 0.04:
                steps.append(("S",))
                continue
            if u < 0.12:
                steps.append(("R",))
                continue
            tick += int(rng.choice([1, 1, 1, 2, 0]))
            age = int(rng.choice([0] * 30 + [4, 6, -5]))
            pos = _f32(rng.normal(0.0, 0.5))
            vel = _f32(rng.normal(0.0, 2.5))
            cmd = _f32(rng.normal(0.0, 1.5 * tmax))
            if rng.random() < 0.02:
                pos = float(rng.choice([math.nan, math.inf]))
            if rng.random() < 0.02:
                cmd = float(rng.choice([math.nan, -math.inf]))
            steps.append(("T", tick * 15625, (tick - age) * 15625, pos, vel, cmd))
        cases.append((lim, steps))
    return cases


def test_c_equals_python_on_many_sequences_and_every_tick_cause_is_met(driver):
    rng = np.random.default_rng(16)
    cases = _random_sequences(rng, 300)
    seen = run_both(driver, cases)
    ticks = sum(s["ticks"] for s in seen)
    total = sum(sum(1 for step in steps if step[0] == "T") for _, steps in cases)
    assert ticks >= 0.8 * total  # few sequences end early at a thermal near-tie
    causes = set().union(*(s["causes"] for s in seen))
    assert causes == {
        FaultCause.WATCHDOG, FaultCause.NONFINITE_SENSOR, FaultCause.POSITION_LIMIT,
        FaultCause.VELOCITY_LIMIT, FaultCause.THERMAL, FaultCause.NONFINITE_COMMAND,
        FaultCause.TORQUE_SATURATION,
    }  # fmt: skip
    resets = set().union(*(s["resets"] for s in seen))
    assert {"NONE", "FADING", "THERMAL"} <= resets


def test_property_comparison_can_fail(driver):
    """The comparison sees a C answer that differs: one output changed."""
    lim, steps = _random_sequences(np.random.default_rng(3), 1)[0]
    lines = [_limits_line(lim)] + [_step_line(s) for s in steps]
    answers = driver.run(lines)[1:]
    k = next(i for i, s in enumerate(steps) if s[0] == "T")
    answers[k][1] = repr(float(answers[k][1]) + 0.01)
    with pytest.raises(AssertionError, match="step"):
        compare_sequence(lim, steps, answers)

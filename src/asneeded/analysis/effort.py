"""Muscle effort feedback from sEMG: per-trial RMS normalized by the session's AMC.

Delgado & Yihun (2023), sect. 5.4, give the patient feedback on the effort of the biceps as the
root mean square (RMS) of the sEMG of each trial, normalized not by a maximum voluntary
contraction (MVC: unsafe or impossible for many patients in therapy) but by the *acceptable muscle
contraction* (AMC), "taken as the maximum sEMG value presented during the rehabilitation
session". Figs. 20-24 show one bar per trial and a red line at the mean.

"The maximum sEMG value" can be read three ways, so it is a parameter (:class:`EffortParams`):

- ``"trial-rms"`` (default): the largest per-trial RMS of the session. The bars are RMS values,
  so normalizing by the largest of the same quantity keeps every bar in [0, 100] % and puts the
  hardest trial at 100 %; the result does not depend on a window length or on single spikes.
- ``"envelope"``: the largest value of the moving RMS (window ``envelope_window_s``) over the
  session, the usual "normalized windowed RMS" of the sEMG literature the paper cites [30].
  Windows do not span two trials (trials may be separated by pauses). The largest envelope of a
  trial is at least its RMS (see :func:`moving_rms`), so the bars stay within [0, 100] % too.
- ``"raw"``: the largest absolute sample of the session; every bar is then at most 100 %, but
  one artefact spike sets the scale for the whole session.

Which trials the maximum is taken over is a parameter too (``EffortParams.amc_over``): the paper
takes it over "the rehabilitation session", the passive training trials included
(``"session"``, default); ``"attempts"`` (the attempted trials only, asneeded's reading before)
and ``"training"`` are the alternatives.

The RMS is taken of the signal as given (volts): band-pass filtering and offset removal are the
caller's job. The trials are passed in session order with the ``n_training`` training trials
first; the paper's red line is "the mean value for the RMS of the sEMG signals during the
training trials" (``Effort.training_mean_percent``); without training trials the line falls back
to the mean of all trials (``Effort.line_percent``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from asneeded._validation import ParameterError, finite_series, positive_number

__all__ = [
    "AMC_CHOICES",
    "AMC_OVER_CHOICES",
    "Effort",
    "EffortParams",
    "effort_from_stats",
    "moving_rms",
    "rms",
    "session_effort",
]

AMC_CHOICES = ("trial-rms", "envelope", "raw", "mvc")
#: Over which trials the AMC's maximum is taken (sect. 5.4: "during the rehabilitation session").
AMC_OVER_CHOICES = ("session", "attempts", "training")
#: Smallest AMC the effort is normalized by, V: the smallest normal double (below it, the
#: RMS of a signal of subnormal samples rounds to 0 or to a few bits).
TINY_V = float(np.finfo(np.float64).tiny)


def _signal(name: str, x: ArrayLike) -> NDArray[np.float64]:
    """``x`` as a 1-D float array; ParameterError if not numeric, not 1-D, empty or not finite."""
    return finite_series(name, x, what="signal")


def rms(x: ArrayLike) -> float:
    """Root mean square of a 1-D signal, sqrt(mean(x²)), in the signal's unit."""
    arr = _signal("signal", x)
    peak = float(np.max(np.abs(arr)))
    if peak == 0.0:
        return 0.0
    # Scaled by the peak so that squaring neither overflows nor underflows, and rms ≤ peak exactly.
    return peak * float(np.sqrt(np.mean(np.square(arr / peak))))


def moving_rms(x: ArrayLike, window: int) -> NDArray[np.float64]:
    """RMS envelope: RMS over a centred window of ``window`` samples, same length as ``x``.

    Sample i averages x² over indices [i - window // 2, i + (window - 1) // 2]; near the ends the
    window is cut to the samples that exist (no zero padding), so a window longer than the signal
    is allowed. Computed from a cumulative sum of x² (O(n)); its rounding is absolute, about
    n·eps of the peak's square in the mean square, which matters only for stretches far
    quieter than the loudest part of the signal.

    Cut windows matter: any signal can be split into disjoint windows of this family (a cut one
    at each end, whole ones between), so max(moving_rms(x, w)) ≥ rms(x) for every w. Zero padding
    would break this (x = [1, 0, 1], w = 2: envelope 0.71, RMS 0.82).
    """
    arr = _signal("signal", x)
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 1:
        raise ParameterError(f"window must be a positive whole number of samples, got {window!r}")
    n = arr.size
    peak = float(np.max(np.abs(arr)))
    if peak == 0.0:
        return np.zeros(n)
    csum = np.concatenate(([0.0], np.cumsum(np.square(arr / peak))))
    idx = np.arange(n)
    lo = np.maximum(idx - window // 2, 0)
    hi = np.minimum(idx + (window - 1) // 2, n - 1) + 1
    mean_sq = (csum[hi] - csum[lo]) / (hi - lo)
    # Differences of a cumulative sum can round to tiny negatives where the signal is zero.
    return peak * np.sqrt(np.clip(mean_sq, 0.0, 1.0))


@dataclass(frozen=True)
class EffortParams:
    """How the effort is normalized.

    Attributes:
        amc: what "the maximum sEMG value of the session" is: ``"trial-rms"`` (largest per-trial
            RMS), ``"envelope"`` (largest moving RMS) or ``"raw"`` (largest absolute sample);
            or ``"mvc"``: normalize by a maximal voluntary contraction measured apart
            (``mvc_rms_v``, the RMS of that recording) instead of the session's maximum.
        envelope_window_s: window of the moving RMS for ``amc="envelope"`` (s).
        mvc_rms_v: the MVC's sEMG RMS (units of the signal) for ``amc="mvc"``.
        amc_over: the trials the maximum is taken over: ``"session"`` (every trial, the
            passive training included: the paper's), ``"attempts"`` or ``"training"``.
    """

    amc: str = "trial-rms"
    envelope_window_s: float = 0.25
    mvc_rms_v: float | None = None
    amc_over: str = "session"

    def __post_init__(self) -> None:
        if self.amc not in AMC_CHOICES:
            raise ParameterError(
                f"amc must be one of {', '.join(repr(c) for c in AMC_CHOICES)}; got {self.amc!r}"
            )
        try:
            window = float(self.envelope_window_s)
        except (TypeError, ValueError) as exc:
            raise ParameterError(
                f"envelope_window_s must be a number of seconds, got {self.envelope_window_s!r}"
            ) from exc
        if not (math.isfinite(window) and window > 0):
            raise ParameterError(
                f"envelope_window_s must be a finite number of seconds > 0; got {window:g}"
            )
        object.__setattr__(self, "envelope_window_s", window)
        if self.amc_over not in AMC_OVER_CHOICES:
            raise ParameterError(
                f"amc_over must be one of {', '.join(repr(c) for c in AMC_OVER_CHOICES)}; got "
                f"{self.amc_over!r}"
            )
        if self.amc == "mvc":
            if self.mvc_rms_v is None:
                raise ParameterError("amc='mvc' needs mvc_rms_v, the RMS of the MVC recording")
            object.__setattr__(self, "mvc_rms_v", positive_number("mvc_rms_v", self.mvc_rms_v, "V"))
        elif self.mvc_rms_v is not None:
            raise ParameterError("mvc_rms_v is only used with amc='mvc'")


@dataclass(frozen=True, eq=False)
class Effort:
    """Effort of one muscle over the trials of a session (sect. 5.4, Figs. 20-24).

    Attributes:
        rms_v: RMS of each trial's sEMG (V), one value per trial, the training trials first.
        amc_v: acceptable muscle contraction, the normalizer (V).
        percent: effort of each trial, 100 × rms_v / amc_v (% of AMC).
        mean_percent: mean of ``percent`` over all the trials (% of AMC).
        muscle: the muscle the sEMG was recorded from.
        n_training: how many of the trials (the first ones) are training trials.
        amc_over: the trials the AMC was taken over (:attr:`EffortParams.amc_over`).
    """

    rms_v: NDArray[np.float64]
    amc_v: float
    percent: NDArray[np.float64]
    mean_percent: float
    muscle: str
    n_training: int = 0
    amc_over: str = "session"

    @property
    def training_mean_percent(self) -> float:
        """Mean effort of the training trials (% of AMC; NaN without any): the red line."""
        return float(np.mean(self.percent[: self.n_training])) if self.n_training else math.nan

    @property
    def attempts_mean_percent(self) -> float:
        """Mean effort of the trials after the training ones (% of AMC; NaN without any)."""
        rest = self.percent[self.n_training :]
        return float(np.mean(rest)) if rest.size else math.nan

    @property
    def line_percent(self) -> float:
        """Where the figures' red line goes: the training mean, else the mean of all trials."""
        return self.training_mean_percent if self.n_training else self.mean_percent


def session_effort(
    trials: Sequence[ArrayLike],
    sample_rate_hz: float,
    muscle: str = "biceps",
    params: EffortParams = EffortParams(),
    n_training: int = 0,
) -> Effort:
    """Per-trial sEMG RMS (V) of one muscle, normalized by the session's AMC (% of AMC).

    ``trials`` holds one 1-D sEMG signal (V) per trial, sampled at ``sample_rate_hz`` (Hz), in
    session order; the first ``n_training`` are the passive training trials.
    """
    if not isinstance(params, EffortParams):
        raise ParameterError(f"params must be an EffortParams, got {type(params).__name__}")
    if not isinstance(muscle, str) or not muscle.strip():
        raise ParameterError(f"muscle must be a non-empty name, got {muscle!r}")
    try:
        rate = float(sample_rate_hz)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"sample_rate_hz must be a number, got {sample_rate_hz!r}") from exc
    if not (math.isfinite(rate) and rate > 0):
        raise ParameterError(f"sample_rate_hz must be a finite rate > 0 Hz; got {rate:g}")
    if isinstance(trials, np.ndarray) and trials.ndim == 1:
        raise ParameterError(
            "trials must be a sequence of per-trial signals; got one 1-D array "
            "(wrap a single trial as [signal])"
        )
    signals = [_signal(f"trial {i + 1} (of {len(trials)})", t) for i, t in enumerate(trials)]
    if not signals:
        raise ParameterError("trials is empty: the effort needs at least one trial of sEMG")
    if (
        isinstance(n_training, bool)
        or not isinstance(n_training, int | np.integer)
        or not 0 <= n_training <= len(signals)
    ):
        raise ParameterError(
            f"n_training must be a whole number from 0 to the {len(signals)} trials, got "
            f"{n_training!r}"
        )
    rms_v = np.array([rms(s) for s in signals])
    if params.amc == "envelope":
        window = max(1, round(params.envelope_window_s * rate))
        peaks = np.array([float(np.max(moving_rms(s, window))) for s in signals])
    elif params.amc == "raw":
        peaks = np.array([float(np.max(np.abs(s))) for s in signals])
    else:
        peaks = rms_v
    largest = max(float(np.max(np.abs(s))) for s in signals)
    return effort_from_stats(
        rms_v, peaks, muscle, params, int(n_training), largest_sample_v=largest
    )


def effort_from_stats(
    rms_v: ArrayLike,
    peak_v: ArrayLike,
    muscle: str = "biceps",
    params: EffortParams = EffortParams(),
    n_training: int = 0,
    *,
    largest_sample_v: float | None = None,
) -> Effort:
    """The :class:`Effort` from per-trial statistics (as a store keeps them): each trial's RMS
    (V) and its largest value of the AMC's kind (V: the envelope's maximum for ``"envelope"``,
    the largest absolute sample for ``"raw"``; ignored for ``"trial-rms"`` and ``"mvc"``), in
    session order with the ``n_training`` training trials first. ``largest_sample_v``, the
    session's largest absolute sample (V), only words the error of an AMC that is too small."""
    rms_arr = np.array(_signal("rms_v", rms_v), dtype=np.float64)
    peaks = np.array(_signal("peak_v", peak_v), dtype=np.float64)
    if peaks.shape != rms_arr.shape:
        raise ParameterError(
            f"rms_v and peak_v need one value per trial, got {rms_arr.size} and {peaks.size}"
        )
    if params.amc == "trial-rms":
        peaks = rms_arr
    n = rms_arr.size
    if (
        isinstance(n_training, bool)
        or not isinstance(n_training, int | np.integer)
        or not (0 <= n_training <= n)
    ):
        raise ParameterError(
            f"n_training must be a whole number from 0 to the {n} trials, got {n_training!r}"
        )
    n_training = int(n_training)
    index = {"session": slice(0, n), "attempts": slice(n_training, n),
             "training": slice(0, n_training)}[params.amc_over]  # fmt: skip
    over = peaks[index]
    if not over.size and params.amc != "mvc":
        raise ParameterError(
            f"amc_over={params.amc_over!r} but the session has no such trials "
            f"({n_training} training of {n})"
        )
    # "mvc": a maximal voluntary contraction measured apart (may exceed 100 %)
    amc_v = float(params.mvc_rms_v) if params.amc == "mvc" else float(np.max(over))
    if amc_v < TINY_V:
        peak = float(np.max(peaks)) if largest_sample_v is None else largest_sample_v
        if peak == 0.0:
            raise ParameterError(
                f"the AMC ({params.amc}) is 0 V: every sEMG sample of the session is zero, so "
                "the effort cannot be normalized (is the sensor connected?)"
            )
        raise ParameterError(
            f"the AMC ({params.amc}) is {amc_v:.3g} V (largest sample {peak:.3g} V), below "
            f"the resolution of a double ({TINY_V:.3g} V): the effort cannot be normalized (is "
            "the sEMG in volts?)"
        )
    rms_v = rms_arr
    percent = 100.0 * (rms_v / amc_v)  # the ratio first: the largest trial-rms is exactly 100
    rms_v.setflags(write=False)
    percent.setflags(write=False)
    return Effort(
        rms_v=rms_v,
        amc_v=amc_v,
        percent=percent,
        mean_percent=float(np.mean(percent)),
        muscle=muscle,
        n_training=n_training,
        amc_over=params.amc_over,
    )

"""The ``pvid`` command: ``pvid reproduce`` (the seed's analysis) and ``pvid fit`` (your runs).

``pvid reproduce --out DIR`` runs the seed's whole analysis on the embedded simulated data
(the seed's simulated loop of Figs. 7-10 and a 43-run flight-like campaign) and writes
Bode figures like Figs. 7-14, a Table 3-style table and an HTML report into DIR.
``--oe`` adds the continuous-delay output-error fit (about 20 s more on two cores).

``pvid fit DATA --input EXPR --output EXPR ...`` fits a model to every run of a folder of
recordings and prints a summary; ``--json FILE`` writes the numbers, ``--report DIR`` a
report with figures.

Exit codes: 0 success; 1 some run did not converge (unless ``--allow-unconverged``);
2 bad input or options (one line on stderr naming the file and column; no traceback).
Set ``PVID_DEBUG=1`` to see the traceback of an error.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

EXIT_OK = 0
EXIT_UNCONVERGED = 1
EXIT_BAD_INPUT = 2

#: ARX model names: the seed's Table 1 structures fitted by least squares.
ARX_MODELS = tuple(f"arx:{n}" for n in range(1, 9))
#: The first regression row of the ARX ``bic`` reported: Table 1's largest lag, so that
#: every entry's criterion is over the same rows.
ARX_COMMON_ROW = 3
#: Frequency grid (rad/s) of the Bode curves and of the crossover search with a plant.
CURVE_OMEGA = np.geomspace(0.05, 20.0, 300)
#: Runs fitted per output-error chunk (a progress line per chunk on long batches).
CHUNK = 16


class UsageError(ValueError):
    """A bad option value; the message says what was given and what is allowed."""


# --------------------------------------------------------------------------- small helpers


class Progress:
    """One line per stage on a stream, with the elapsed time; silent when disabled."""

    def __init__(self, enabled=True, stream=None):
        self.enabled = enabled
        self.stream = stream
        self.start = time.perf_counter()

    def __call__(self, message: str):
        if self.enabled:
            stream = self.stream or sys.stderr
            print(f"[{time.perf_counter() - self.start:6.1f} s] {message}", file=stream, flush=True)


def _one_line(error: BaseException) -> str:
    text = str(error) or type(error).__name__
    if isinstance(error, KeyError) and text.startswith("'"):
        text = text.strip("'")
    return _option_names(" ".join(text.split()))


def _option_names(text: str) -> str:
    """The loader's keyword hints (dt=, columns=[...], skip_bad=True) written as the command's options."""
    text = re.sub(r"columns=\[([^\]]*)\]",
                  lambda m: "--columns " + ",".join(n.strip().strip("'\"") for n in m.group(1).split(",")), text)
    text = text.replace("skip_bad=True", "--skip-bad")
    text = re.sub(r"\b(dt|columns|delimiter|manifest)=(?=[^\s=])", r"--\1 ", text)
    return re.sub(r"\b(dt|columns|delimiter|manifest)=", r"--\1", text)


def parse_coefficients(text: str, option: str) -> np.ndarray:
    """'1,0.5,2' -> array; a clear UsageError naming the option otherwise."""
    try:
        # an empty field is an error, not a dropped coefficient: '1,,0' is not '1,0'
        values = np.array([float(v) for v in str(text).replace(";", ",").split(",")], dtype=float)
    except ValueError:
        raise UsageError(f"{option} {text!r}: give numbers separated by commas, descending powers of s, "
                         "e.g. 1,0 for s") from None
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise UsageError(f"{option} {text!r}: give finite numbers separated by commas, descending powers of s")
    return values


def parse_frequencies(text: str) -> np.ndarray:
    """--frequencies 'W1,W2,...' in rad/s, or '... hz' in Hz -> rad/s; a UsageError otherwise."""
    body = str(text).strip()
    hz = body.lower().endswith("hz")
    body = body[:-2] if hz else body.removesuffix("rad/s").removesuffix("rad/S")
    try:
        values = np.array([float(v) for v in body.strip().replace(";", ",").split(",")], dtype=float)
    except ValueError:
        values = np.array([np.nan])
    if not np.all(np.isfinite(values) & (values > 0)):
        raise UsageError(f"--frequencies {text!r}: give the forcing's sine frequencies as positive numbers separated "
                         "by commas, in rad/s (e.g. 0.5,1.2,3.1) or in Hz with a final 'hz' (e.g. 0.1,0.15,0.25hz)")
    return values * (2 * np.pi) if hz else values


def parse_window(text: str) -> tuple[float, float | None]:
    """--window 'START:STOP' or 'START:' (s from each run's first sample) -> (start, stop or None)."""
    start_text, colon, stop_text = str(text).partition(":")
    try:
        start = float(start_text)
        stop = float(stop_text) if stop_text.strip() else None
    except ValueError:
        colon = ""
    if not colon or not math.isfinite(start) or start < 0 or (stop is not None and not (math.isfinite(stop)
                                                                                       and stop > start)):
        raise UsageError(f"--window {text!r}: give START:STOP in seconds from each run's first sample, "
                         "0 <= START < STOP (e.g. 5:45), or START: for each run's end")
    return start, stop


def parse_plant(num_text, den_text):
    """(num, den) of the plant Yc from --plant-num/--plant-den, or None when neither is given."""
    if num_text is None and den_text is None:
        return None
    if num_text is None or den_text is None:
        given, missing = ("--plant-num", "--plant-den") if den_text is None else ("--plant-den", "--plant-num")
        raise UsageError(f"{given} was given without {missing}; give both, e.g. --plant-num 1 --plant-den 1,0 for 1/s")
    num = parse_coefficients(num_text, "--plant-num")
    den = parse_coefficients(den_text, "--plant-den")
    if not np.any(den != 0):
        raise UsageError(f"--plant-den {den_text!r}: the plant denominator is zero; give its coefficients in "
                         "descending powers of s, e.g. --plant-den 1,0 for 1/s")
    if not np.any(num != 0):
        raise UsageError(f"--plant-num {num_text!r}: the plant numerator is zero; the plant would have no output")
    num, den = np.trim_zeros(num, "f"), np.trim_zeros(den, "f")
    if num.size > den.size:
        raise UsageError(f"--plant-num {num_text!r} / --plant-den {den_text!r}: an improper plant (numerator degree "
                         f"{num.size - 1} > denominator degree {den.size - 1})")
    return num, den


def parse_delay(text: str) -> str:
    """Delay representation for the output-error fit: cubic, foh, zoh or pade:N."""
    text = str(text).strip().lower()
    if text in ("cubic", "foh", "zoh"):
        return text
    match = re.fullmatch(r"pade:(\d+)", text)
    if match and 1 <= int(match.group(1)) <= 12:
        return text
    raise UsageError(f"--delay {text!r}: allowed are cubic (exact, cubic input between samples; default), foh, zoh, "
                     "or pade:N with N from 1 to 12")


def open_loop_response(model_response: np.ndarray, omega: np.ndarray, plant) -> np.ndarray:
    """The fitted response times the plant Yc(j omega) (when given): the open loop Yp Yc."""
    if plant is None:
        return model_response
    from pvid_jax.sampled import freqresp

    return model_response * freqresp(plant[0], plant[1], omega)


# --------------------------------------------------------------------------- per-run fit summary


@dataclass
class FitSummary:
    """What ``pvid`` reports for one model fitted to a batch of runs (NumPy only).

    Attributes:
        model: the model name; method: "arx" or "oe".
        param_names: parameter names; params, stderr: ``[runs, params]``.
        converged: ``[runs]`` bool. tau: ``[runs]`` delay in s (NaN for ARX, which has none).
        wc (rad/s), phase_margin_deg (deg), tau_e (s): ``[runs]`` crossover of the open loop
            (the model times the plant when one is given).
        vaf (%), r2: ``[runs]``.
        whiteness_p: ``[runs]`` Ljung-Box p-value of the one-step prediction errors (OE:
            ``OEFit.whiteness_p``; ARX: y minus its one-step prediction, 20 lags less the
            fitted a coefficients). Small: the errors are coloured (README, residual analysis).
        independence_p: ``[runs]`` p-value that those errors are independent of the past 20
            input samples (OE: ``OEFit.independence_p``; ARX: the same test on its one-step
            errors). Small: the model leaves input-driven dynamics in the errors.
        omega: ``[freqs]`` rad/s; response: ``[runs, freqs]`` complex open-loop response
            (for ARX at nu' = omega in the w' plane).
        prediction: ``[runs, samples]`` model output (ARX: one-step prediction; OE: simulated),
            NaN where there is none; prediction_label names it.
        messages: ``[runs]`` why a run did not converge ("" when it did).
        coefficients: for ARX, {"a", "b", "bias"} arrays for the Table 3-style table.
        bic: ``[runs]`` OEFit.bic, to compare noise models and structures fitted to the same
            files; for ARX ArxFit.bic of the entry fitted from row 3 (Table 1's largest lag),
            so that entries compare with each other (not with output-error fits, whose
            likelihood is of other errors).
        in_band: ``[runs]`` OEFit.crossover()["in_band"]: a crossover below the Nyquist
            frequency (None for ARX, whose w' reading has no such limit). The statistics by
            condition, the Wilcoxon test and the crossover figure leave the others out.
        delay_identifiable: ``[runs]`` OEFit.delay_identifiable (None for ARX).
        response_at: omega ``[runs, F]`` (rad/s, NaN allowed) -> the open-loop response there,
            a row per run, as ``response`` is on the grid.
    """

    model: str
    method: str
    param_names: list
    params: np.ndarray
    stderr: np.ndarray
    converged: np.ndarray
    tau: np.ndarray
    wc: np.ndarray
    phase_margin_deg: np.ndarray
    tau_e: np.ndarray
    vaf: np.ndarray
    r2: np.ndarray
    whiteness_p: np.ndarray
    independence_p: np.ndarray
    omega: np.ndarray
    response: np.ndarray
    prediction: np.ndarray
    prediction_label: str
    messages: list = field(default_factory=list)
    coefficients: dict | None = None
    bic: np.ndarray | None = None
    in_band: np.ndarray | None = None
    delay_identifiable: np.ndarray | None = None
    response_at: object = None

    def determined(self, values) -> np.ndarray:
        """``values`` (wc, phase margin or tau_e per run) with NaN where the fit did not converge
        or the crossover is out of band: what the statistics and the Wilcoxon test may use."""
        values = np.where(self.converged, np.asarray(values, float), np.nan)
        return values if self.in_band is None else np.where(self.in_band, values, np.nan)


def arx_one_step_prediction(a, b_z, bias, u, y) -> np.ndarray:
    """One-step ARX prediction yhat_n = sum a_i y_{n-i} + sum b_i u_{n-i} + B ``[samples]``.

    ``b_z`` are the z-domain input coefficients (Table 1 entry 2: b_1 T). The first
    max(na, nb) samples have no prediction (NaN).
    """
    a, b_z = np.asarray(a, float), np.asarray(b_z, float)
    lag = max(a.size, b_z.size)
    prediction = np.full(y.shape, np.nan)
    n = y.size
    value = np.full(n - lag, float(bias))
    for i in range(1, a.size + 1):
        value += a[i - 1] * y[lag - i:n - i]
    for i in range(1, b_z.size + 1):
        value += b_z[i - 1] * u[lag - i:n - i]
    prediction[lag:] = value
    return prediction


def fit_arx_summary(runs, *, entry: int, plant=None, omega=CURVE_OMEGA) -> FitSummary:
    """ARX (Table 1 ``entry``, with bias) on every run, read through w', as a :class:`FitSummary`."""
    from pvid_jax._uncertainty import WHITENESS_LAGS, input_independence, ljung_box
    from pvid_jax.analysis import crossover_of
    from pvid_jax.arx import fit_arx
    from pvid_jax.sampled import freqresp, table1

    structure = table1(entry)
    fit = fit_arx(runs, entry=entry)
    bic = fit.bic if max(structure.n_a, structure.n_b) == ARX_COMMON_ROW else fit_arx(
        runs, entry=entry, first_row=ARX_COMMON_ROW).bic
    integrator = structure.fixed_a is not None
    names = ([] if integrator else [f"a{i}" for i in range(1, structure.n_a + 1)])
    names += [f"b{i}" for i in range(1, structure.n_b + 1)] + ["B"]
    params = np.concatenate([fit.a if not integrator else np.zeros((runs.n_runs, 0)), fit.b, fit.bias[:, None]], axis=1)
    stderr = np.full_like(params, np.nan)  # where converged: the fit's (free a's, b's, B: as params)
    vaf = np.full(runs.n_runs, np.nan)
    whiteness = np.full(runs.n_runs, np.nan)
    independence = np.full(runs.n_runs, np.nan)
    prediction = np.full(runs.output.shape, np.nan)
    wc, pm, tau_e = (np.full(runs.n_runs, np.nan) for _ in range(3))
    finite = np.all(np.isfinite(params), axis=1) & np.isfinite(fit.r2)
    full_rank = fit.rank == fit.n_estimated
    converged = finite & full_rank
    messages = []
    for f, full, rank, condition in zip(finite, full_rank, fit.rank, fit.condition_number):
        if not f:
            messages.append("the least-squares solve gave non-finite coefficients")
        elif not full:
            messages.append(f"the regression is rank deficient (rank {rank} of {fit.n_estimated}, condition number "
                            f"{condition:.3g}): the input does not excite this structure, so its coefficients are "
                            "not determined")
        else:
            messages.append("")
    lag = max(structure.n_a, structure.n_b)
    for i in range(runs.n_runs):
        model = fit.model_for(i)
        length = int(runs.lengths[i])
        prediction[i, :length] = arx_one_step_prediction(model.a, model.b, model.bias,
                                                         runs.input[i, :length], runs.output[i, :length])
        if converged[i]:
            stderr[i] = fit.stderr[i]
            vaf[i] = 100.0 * (1.0 - np.var(runs.output[i, lag:length] - prediction[i, lag:length])
                              / np.var(runs.output[i, lag:length]))
            error = (runs.output[i, :length] - prediction[i, :length])[runs.mask[i, :length]]
            independence[i] = input_independence(np.where(np.isfinite(error), error, 0.0), runs.input[i, :length],
                                                 np.isfinite(error), lags=WHITENESS_LAGS, fitted=structure.n_b)
            whiteness[i] = ljung_box(error[np.isfinite(error)], lags=WHITENESS_LAGS,
                                      fitted=0 if integrator else structure.n_a)
            if plant is None:
                c = model.crossover()
            else:
                c = crossover_of(lambda w, m=model: m.frequency_response(w) * freqresp(plant[0], plant[1], w))
            wc[i], pm[i], tau_e[i] = c["wc"], c["phase_margin_deg"], c["tau_e"]
    response = open_loop_response(fit.frequency_response(omega), omega, plant)

    def response_at(rows):
        rows = np.asarray(rows, float)
        model_response = np.stack([fit.model_for(i).frequency_response(rows[i]) for i in range(runs.n_runs)])
        return open_loop_response(model_response, rows, plant)

    return FitSummary(
        model=f"arx:{entry}", method="arx", param_names=names, params=params, stderr=stderr,
        converged=converged, tau=np.full(runs.n_runs, np.nan), wc=wc, phase_margin_deg=pm, tau_e=tau_e,
        vaf=vaf, r2=np.asarray(fit.r2, float), whiteness_p=whiteness, independence_p=independence,
        omega=np.asarray(omega), response=response,
        prediction=prediction, prediction_label=f"ARX entry {entry}, one-step prediction",
        messages=messages, coefficients={"a": fit.a, "b": fit.b, "bias": fit.bias, "converged": converged},
        bic=np.asarray(bic, float), response_at=response_at,
    )


def fit_oe_summary(runs, *, model: str, delay: str = "cubic", starts: int = 8, closed_loop: bool = False,
                   plant=None, noise_model, input_offset: bool = False, omega=CURVE_OMEGA,
                   progress: Progress | None = None, chunk: int = CHUNK) -> FitSummary:
    """The continuous-delay output-error fit (pvid_jax.oe.fit_oe) as a :class:`FitSummary`.

    ``noise_model`` as for fit_oe (:func:`_parse_noise_model` resolves the command's option).
    ``input_offset``: fit_oe's; the offset is then the last parameter, ``"input_offset"``
    (in the input's units, with its standard error).

    Batches longer than ``chunk`` runs are fitted in groups of ``chunk`` runs (fit_oe's
    ``runs_per_call``: one compilation, the same results) with a progress line per group.
    """
    from pvid_jax.oe import fit_oe

    options = dict(model=model, delay=delay, starts=starts, closed_loop=closed_loop, noise_model=noise_model,
                   input_offset=input_offset)
    if plant is not None:
        options["plant"] = plant
    n = runs.n_runs
    if n > chunk and progress is not None:
        options.update(runs_per_call=chunk, progress=lambda done, total: progress(
            f"output-error fit: {done} of {total} runs done"))
    fit = fit_oe(runs, **options)
    names = list(fit.params)
    params = np.stack([np.asarray(fit.params[k], float) for k in names], axis=1)
    stderr = np.stack([np.asarray(fit.stderr[k], float) for k in names], axis=1)
    if input_offset:
        names.append("input_offset")
        params = np.concatenate([params, fit.input_offset[:, None]], axis=1)
        stderr = np.concatenate([stderr, fit.input_offset_stderr[:, None]], axis=1)
    crossover = fit.crossover()
    messages = ["" if ok else f"the solver did not converge (solver result: {result})"
                for ok, result in zip(fit.converged, fit.result)]
    return FitSummary(
        model=model, method="oe", param_names=names, params=params, stderr=stderr,
        converged=np.asarray(fit.converged, bool), tau=np.asarray(fit.tau, float), wc=crossover["wc"],
        phase_margin_deg=crossover["phase_margin_deg"], tau_e=crossover["tau_e"],
        vaf=100.0 * np.asarray(fit.vaf, float), r2=np.asarray(fit.r2, float),  # VAF in %, as for ARX
        whiteness_p=np.asarray(fit.whiteness_p, float), independence_p=np.asarray(fit.independence_p, float),
        omega=np.asarray(omega),
        response=fit.frequency_response(omega),  # the open loop: Yp·Yc with a plant
        prediction=fit.simulated[:, 0], prediction_label=f"output error ({model}), simulated",
        messages=messages, bic=np.asarray(fit.bic, float), in_band=crossover["in_band"],
        delay_identifiable=np.asarray(fit.delay_identifiable, bool), response_at=fit.frequency_response,
    )


# --------------------------------------------------------------------------- Fourier points


@dataclass
class FourierPoints:
    """Fourier-coefficient ratios at the forcing's detected frequencies, aligned across runs.

    omega: ``[runs, freqs]`` rad/s (NaN where a run lacks that sine); ratio: C_out/C_in
    ``[runs, freqs]`` complex (NaN likewise); forcing and output coefficients likewise.
    """

    omega: np.ndarray
    ratio: np.ndarray
    output_coefficients: np.ndarray
    forcing_coefficients: np.ndarray | None


def _align_frequencies(detected: list[np.ndarray], *, tolerance=0.08) -> np.ndarray:
    """Group per-run detected frequencies (rad/s) into columns present in at least half the runs.

    Sorted frequencies from all runs are split where neighbours differ by more than
    ``tolerance`` (relative); each group found in >= half of the runs is a column, and each
    run contributes its member nearest the group's median (NaN if it has none).
    """
    found = [d for d in detected if d.size]
    if not found:  # no run's forcing holds a sine
        return np.zeros((len(detected), 0))
    pooled = np.sort(np.concatenate(found))
    breaks = np.flatnonzero(np.diff(pooled) > tolerance * pooled[1:]) + 1
    columns = []
    for group in np.split(pooled, breaks):
        low, high = group.min(), group.max()
        members = [d[(d >= low) & (d <= high)] for d in detected]
        if sum(m.size > 0 for m in members) * 2 < len(detected):
            continue
        centre = np.median(group)
        columns.append([m[np.argmin(np.abs(m - centre))] if m.size else np.nan for m in members])
    return np.array(columns).T if columns else np.zeros((len(detected), 0))


def fourier_points(runs, *, max_frequency: float | None = None, frequencies=None) -> FourierPoints | None:
    """Fourier ratios C_out/C_in at the forcing's detected frequencies (Eqs. 2-4), per run.

    With ``frequencies`` (rad/s, ``[freqs]``) those are used for every run; otherwise the
    frequencies are detected in each run's forcing (signals.detect_frequencies, the seed's
    salvage of the drifting drive) and aligned across runs. None when there is no forcing.
    """
    from pvid_jax.fourier import fourier_coefficients
    from pvid_jax.signals import detect_frequencies

    if frequencies is None:
        if runs.forcing is None:
            return None
        detected = []
        for i in range(runs.n_runs):
            length = int(runs.lengths[i])
            detected.append(np.asarray(detect_frequencies(runs.forcing[i, :length], runs.dt).frequencies, float))
        per_run = _align_frequencies(detected)
    else:
        per_run = np.broadcast_to(np.asarray(frequencies, float), (runs.n_runs, len(frequencies))).copy()
    if max_frequency is not None and per_run.size:
        keep = np.nanmedian(per_run, axis=0) <= max_frequency
        per_run = per_run[:, keep]
    if per_run.shape[1] == 0:
        return None
    missing = ~np.isfinite(per_run)
    result = fourier_coefficients(runs, frequencies=per_run)  # NaN marks a sine a run lacks
    nan_where = lambda x: None if x is None else np.where(missing, np.nan, np.asarray(x))
    return FourierPoints(
        omega=np.where(missing, np.nan, np.asarray(result.frequencies, float)),
        ratio=nan_where(result.ratio),
        output_coefficients=nan_where(result.output_coefficients),
        forcing_coefficients=nan_where(result.forcing_coefficients),
    )


def _fourier_document(points: FourierPoints, summary: FitSummary, source: str):
    """The JSON's "fourier" section and, per run, the median |difference| in dB and in deg
    between the fitted open loop and the points, over the run's points."""
    from pvid_jax import report

    magnitude_db, phase_deg = report.magnitude_phase(points.ratio, points.omega)  # --frequencies in any order
    with np.errstate(divide="ignore", invalid="ignore"):
        difference = summary.response_at(points.omega) / points.ratio
        db, deg = np.abs(20 * np.log10(np.abs(difference))), np.abs(np.degrees(np.angle(difference)))
    have = np.isfinite(difference)
    median = lambda x: np.array([np.median(row[ok]) if ok.any() else np.nan for row, ok in zip(x, have)])
    section = {
        "source": source,
        "what": "ratio of the output's to the input's Fourier coefficients (Eqs. 2-4, least squares), times the "
                "plant when one is given: the open loop, as the fitted curves; null where a run lacks a sine",
        "frequencies_rad_s": points.omega, "magnitude_db": magnitude_db, "phase_deg": phase_deg,
    }
    return section, (median(db), median(deg))


def _fourier_summary_line(points: FourierPoints, misfit, source: str, converged) -> str:
    """The points' line of the summary; the misfit's median over the runs that converged."""
    n = np.sum(np.any(np.isfinite(points.omega), axis=0))
    converged = np.asarray(converged, bool)
    db, deg = (np.nanmedian(m[converged]) if np.isfinite(m[converged]).any() else np.nan for m in misfit)
    over = "runs" if converged.all() else f"the {converged.sum()} runs that converged"
    return (f"Fourier points at {n} frequencies ({source}); the fitted open loop against them, the median over {over} "
            f"of each run's median |difference|: {db:.2f} dB, {deg:.1f} deg")


def rho_squared(points: FourierPoints, rows) -> np.ndarray | None:
    """rho^2 (Eq. 9) at each point frequency over the runs ``rows`` (>= 2, full columns only)."""
    from pvid_jax.analysis import linear_correlation

    rows = np.asarray(rows)
    if rows.size < 2:
        return None
    out = points.output_coefficients[rows]
    ref = None if points.forcing_coefficients is None else points.forcing_coefficients[rows]
    complete = np.all(np.isfinite(out), axis=0) & (np.all(np.isfinite(ref), axis=0) if ref is not None else True)
    rho = np.full(out.shape[1], np.nan)
    if complete.any():
        rho[complete] = linear_correlation(out[:, complete],
                                           reference_coefficients=None if ref is None else ref[:, complete])
    return rho


# --------------------------------------------------------------------------- statistics by condition


def condition_statistics(summary: FitSummary, conditions) -> dict:
    """Per condition: n, mean and sample std of wc (rad/s), phase margin (deg), tau_e (s), tau (s),
    VAF and R² over the runs that converged, how many did not (``n_not_converged``), and how
    many of those that did have no crossover (none below the Nyquist frequency for an
    output-error fit: left out of the crossover's statistics)."""
    labels = np.asarray(conditions, dtype=object)
    wc = summary.determined(summary.wc)
    converged = np.asarray(summary.converged, bool)
    out = {}
    for name in dict.fromkeys(conditions):
        rows = labels == name
        entry = {"n": int(rows.sum())}
        for key, values in (("wc", wc), ("phase_margin_deg", summary.determined(summary.phase_margin_deg)),
                            ("tau_e", summary.determined(summary.tau_e)), ("tau", summary.tau), ("vaf", summary.vaf),
                            ("r2", summary.r2)):
            v = np.asarray(values, float)[rows & converged]
            v = v[np.isfinite(v)]
            entry[f"{key}_mean"] = float(v.mean()) if v.size else float("nan")
            entry[f"{key}_std"] = float(v.std(ddof=1)) if v.size > 1 else float("nan")
        entry["n_not_converged"] = int(np.sum(rows & ~converged))
        entry["n_without_crossover"] = int(np.sum(~np.isfinite(wc[rows & converged])))
        out[name] = entry
    return out


def compare_crossover(summary: FitSummary, conditions) -> dict | None:
    """Wilcoxon rank-sum of wc between the two conditions; None unless there are exactly two.
    Where the test cannot be made (a condition without a determined crossover), p is None and
    ``reason`` says why."""
    from pvid_jax.analysis import compare_conditions

    if len(set(conditions)) != 2:
        return None
    wc = summary.determined(summary.wc)
    try:
        result = compare_conditions(wc, conditions)
    except ValueError as error:
        pair = list(dict.fromkeys(conditions))
        labels = np.asarray(conditions, dtype=object)
        return {"test": "wilcoxon-rank-sum", "conditions": pair, "statistic": None, "p": None, "method": None,
                "n": [int(np.sum(np.isfinite(wc[labels == c]))) for c in pair], "reason": str(error)}
    return {"test": result["test"], "conditions": list(result["conditions"]), "statistic": result["statistic"],
            "p": result["p"], "method": result["method"], "n": list(result["n"]), "dropped": result["dropped"]}


# --------------------------------------------------------------------------- figures shared by both commands


FIT_FIGURES = ("bode_*.png", "time_*.png", "crossover_by_condition.png")
REPRODUCE_FIGURES = ("fig*.png", "bode_*.png", "time_*.png", "crossover_by_condition.png")
"""The names of the figures each command writes, for a folder whose report predates
:data:`~pvid_jax.report.FIGURE_LIST`."""


def _clear_figures(directory: Path, patterns):
    """Remove the figures an earlier report wrote into ``directory``: those its figure list
    names (any other PNG is left alone, and listed by the report under "Other figures"), or
    without a list (a report before it), those matching ``patterns``."""
    from pvid_jax.report import FIGURE_LIST

    listed = directory / FIGURE_LIST
    if listed.is_file():
        names = [n for n in listed.read_text().splitlines() if n and Path(n).name == n and n.endswith(".png")]
        olds = [directory / n for n in names]
    else:
        olds = [old for pattern in patterns for old in directory.glob(pattern)]
    for old in olds:
        old.unlink(missing_ok=True)


def _check_output(path, option: str, *, folder: bool):
    """Before any fitting: an output path that cannot be written is a usage error (exit 2)."""
    if path is None:
        return
    path = Path(path)
    if folder and path.exists() and not path.is_dir():
        raise UsageError(f"{option} {path}: is a file, not a folder; give a folder for the report")
    if not folder and path.is_dir():
        raise UsageError(f"{option} {path}: is a folder; give a file name, e.g. {path / 'results.json'}")
    parent = path if folder else path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise UsageError(f"{option} {path}: cannot be written ({parent} is not a writable folder)")
    try:  # a folder can pass the access test and still refuse files (/proc, a read-only mount as root)
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as err:
        raise UsageError(f"{option} {path}: cannot be written (a file in {parent}: {err.strerror or err})") from None


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "run"


def condition_bode_figures(directory: Path, summaries: list[FitSummary], runs, *, points: FourierPoints | None,
                           crossover_from: FitSummary, prefix: str, title: str, truth_curve=None,
                           omega_range=(0.1, 10.0), figure_numbers=None) -> list[tuple[str, str]]:
    """One Bode figure per condition (and per summary when ``figure_numbers`` is given).

    Each shows mean +/- std bands of the summaries' responses over the condition's runs,
    the Fourier points with their std, the crossover model with the condition's mean wc and
    tau_e of ``crossover_from``, and, for simulated data, the mean true response.
    Returns (file name, caption) pairs.
    """
    from pvid_jax import report

    written = []
    labels = np.asarray(runs.conditions, dtype=object)
    conditions = list(dict.fromkeys(runs.conditions))
    groups = [[s] for s in summaries] if figure_numbers else [summaries]
    for g, group in enumerate(groups):
        reference = crossover_from if crossover_from in group else group[0]
        statistics = condition_statistics(reference, runs.conditions)
        for k, condition in enumerate(conditions):
            rows = np.flatnonzero(labels == condition)
            fitted = lambda summary: rows[np.asarray(summary.converged, bool)[rows]]  # as the statistics
            bands = []
            for s_index, s in enumerate(group):
                colour = report.condition_colour(k if len(group) == 1 else s_index)
                bands.append(report.Band(_summary_label(s), s.omega, s.response[fitted(s)], colour=colour))
            point_groups = []
            if points is not None:
                point_groups.append(report.Points("Fourier coefficients", points.omega[rows], points.ratio[rows]))
            curves = []
            if truth_curve is not None:
                curves.append(report.Curve("simulation truth (mean over runs)", truth_curve[0],
                                           np.mean(truth_curve[1][rows], axis=0), colour="0.35", style="--"))
            stats = statistics[condition]
            model = {"wc": stats["wc_mean"], "tau_e": stats["tau_e_mean"]}
            used = fitted(reference)
            r2 = np.nanmean(reference.r2[used]) if used.size else np.nan
            note = f"{_summary_label(reference)}: mean R² = {r2:.4f}"
            if points is not None:
                rho = rho_squared(points, rows)
                if rho is not None and np.any(np.isfinite(rho)):
                    note += f"\nρ² at the sines: {np.nanmin(rho):.2f} to {np.nanmax(rho):.2f}"
            heading = f"{title}, {condition or 'all runs'}"
            if figure_numbers:
                heading = f"Fig. {figure_numbers[g][k]}-like: " + heading + f", {_summary_label(group[0])}"
            figure = report.bode_figure(title=heading, curves=curves, bands=bands, points=point_groups,
                                        crossover_model=model, omega_range=omega_range, note=note)
            tag = "_".join(_safe_name(s.model) for s in group)
            number = f"{figure_numbers[g][k]:02d}" if figure_numbers else ""
            name = f"{prefix}{number}_{tag}_{_safe_name(condition or 'all')}.png"
            report.save_figure(figure, directory / name)
            left_out = rows.size - used.size
            over = f"{used.size} runs" + (f" ({left_out} that did not converge left out)" if left_out else "")
            written.append((name, f"{heading}: bands are mean ± std over {over}; the dotted line is the "
                                  f"crossover model with the mean ωc and τe of {_summary_label(reference)}"))
    return written


def _summary_label(summary: FitSummary) -> str:
    if summary.method == "arx":
        return f"ARX entry {summary.model.split(':')[1]} (w′)"
    return f"output error {summary.model}"


def crossover_figure(directory: Path, summaries: list[FitSummary], runs, comparisons: dict, *, name: str,
                     truth=None) -> tuple[str, str]:
    from pvid_jax import report

    labels = np.asarray(runs.conditions, dtype=object)
    conditions = list(dict.fromkeys(runs.conditions))
    values = {_summary_label(s): {c: s.determined(s.wc)[labels == c] for c in conditions} for s in summaries}
    p = {_summary_label(s): (comparisons.get(s.model) or {}).get("p") for s in summaries}
    truth_groups = None if truth is None else {c: truth[labels == c] for c in conditions}
    figure = report.crossover_strip_figure(values, p=p, truth=truth_groups,
                                           title="crossover frequency ωc per run, by condition")
    report.save_figure(figure, directory / name)
    return name, "crossover frequency per run (dots), box = quartiles, bar = mean; Wilcoxon rank-sum p per method"


def time_history_figures(directory: Path, summaries: list[FitSummary], runs, rows, *, prefix: str,
                         ylabel: str = "output", start: float = 0.0) -> list[tuple[str, str]]:
    """``start``: the time (s from each run's first sample) of the runs' first sample, for
    runs cut to a window (``pvid fit --window``)."""
    from pvid_jax import report

    written = []
    for i in rows:
        length = int(runs.lengths[i])
        t = start + np.arange(length) * runs.dt
        predicted = {s.prediction_label: s.prediction[i, :length] for s in summaries
                     if np.any(np.isfinite(s.prediction[i, :length]))}
        if not predicted:
            continue
        forcing = None if runs.forcing is None else runs.forcing[i, :length]
        condition = f" ({runs.conditions[i]})" if runs.conditions[i] else ""
        figure = report.time_history_figure(t, runs.output[i, :length], predicted,
                                            title=f"run {runs.names[i]}{condition}", ylabel=ylabel, forcing=forcing)
        name = f"{prefix}_{i + 1:03d}_{_safe_name(Path(runs.names[i]).stem)}.png"
        report.save_figure(figure, directory / name)
        written.append((name, f"run {runs.names[i]}{condition}: measured and predicted output, and residuals"))
    return written


# --------------------------------------------------------------------------- pvid reproduce


def _truth_separation_text(truth_wc, truth_p: float, conditions) -> str:
    """Why the simulated campaign's Wilcoxon p is far below the flight runs' 0.0075."""
    from pvid_jax import synthetic

    labels = np.asarray(conditions, dtype=object)
    a, b = (np.asarray(truth_wc, float)[labels == c] for c in dict.fromkeys(conditions))
    spread = f"{100 * synthetic.PARAMETER_SPREAD['wc']:.0f} %"
    if a.min() > b.max() or b.min() > a.max():
        how = (f"do not overlap between the conditions, so the truth itself separates them with p = {truth_p:.2g}, "
               "the least the rank-sum test's normal approximation gives for these run counts")
    else:
        how = f"overlap a little between the conditions; the truth separates them with p = {truth_p:.2g}"
    return (f"The simulated pilots' true crossovers, drawn with a spread of {spread} around the seed's condition "
            f"means, {how}, against the flight runs' p = 0.0075: a fitted p this small follows from the simulation, not "
            "from a sharper method.")


def reproduce(out: Path, *, seed: int = 0, with_oe: bool = False, progress: Progress | None = None,
              stream=None) -> dict:
    """The seed's analysis on the embedded data; figures and report into ``out``; returns results.

    Stages: the simulated loop (Figs. 7-10, no noise and white noise); the 43-run campaign:
    ARX entries 5 and 8 (Table 3), crossover per run and per condition with the Wilcoxon
    test, Fourier coefficients at the detected frequencies with rho^2, Bode figures like
    Figs. 11-14; the HTML report. The output-error fit (slow to compile) only with ``with_oe``.
    """
    from pvid_jax import report, synthetic
    from pvid_jax.sampled import freqresp

    progress = progress or Progress(True)
    stream = stream or sys.stdout
    say = lambda text="": print(text, file=stream, flush=True)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _clear_figures(out, REPRODUCE_FIGURES)
    results = {"seed_reported": report.SEED_RESULTS}
    sections = []

    # ---- simulated system (Figs. 7-10)
    progress("stage 1/6: the seed's simulated loop (Fig. 5), no noise and white noise at the pilot output")
    simulated_figures = []
    simulated_rows = []
    table2_frequencies = 2 * np.pi * synthetic.TABLE2_CYCLES / synthetic.RUN_LENGTH
    fig_number = {("none", 5): 7, ("none", 8): 8, ("white", 5): 9, ("white", 8): 10}
    results["simulated"] = {}
    for noise in ("none", "white"):
        runs = synthetic.seed_loop(noise=noise, seed=seed)
        truth = runs.truth[0]
        true_response = (freqresp(*truth["Yp"], CURVE_OMEGA, tau=truth["tau"]) * freqresp(*truth["Yc"], CURVE_OMEGA))
        points = fourier_points(runs, frequencies=table2_frequencies[table2_frequencies < 10.0])
        true_at_points = (freqresp(*truth["Yp"], points.omega[0], tau=truth["tau"])
                          * freqresp(*truth["Yc"], points.omega[0]))
        fourier_error_db = np.max(np.abs(20 * np.log10(np.abs(points.ratio[0] / true_at_points))))
        fourier_error_deg = np.max(np.abs(np.degrees(np.angle(points.ratio[0] / true_at_points))))
        results["simulated"][noise] = {"truth": {k: truth[k] for k in ("wc", "phase_margin_deg", "tau_e")},
                                       "fourier_max_error_db": fourier_error_db,
                                       "fourier_max_error_deg": fourier_error_deg}
        for entry in (5, 8):
            summary = fit_arx_summary(runs, entry=entry)
            label = "no noise" if noise == "none" else "white noise (rms = forcing rms)"
            number = fig_number[(noise, entry)]
            figure = report.bode_figure(
                title=f"Fig. {number}-like: simulated loop of Fig. 5, entry {entry}, {label}",
                curves=[report.Curve("true Yp·Yc (Eqs. 7-8)", CURVE_OMEGA, true_response, colour="0.3", style="--"),
                        report.Curve(f"ARX entry {entry} (w′, ν′ axis)", CURVE_OMEGA, summary.response[0],
                                     colour="tab:red")],
                points=[report.Points("Fourier coefficients (Table 2 sines)", points.omega, points.ratio)]
                if noise == "none" else [],
                crossover_model={"wc": truth["wc"], "tau_e": truth["tau_e"], "source": "truth"},
                omega_range=(0.1, 10.0), note=f"R² = {summary.r2[0]:.4f}",
            )
            name = f"fig{number:02d}_simulated_entry{entry}_{noise}.png"
            report.save_figure(figure, out / name)
            simulated_figures.append((name, f"Fig. {number}-like: entry {entry}, {label}"))
            results["simulated"][noise][f"entry{entry}"] = {
                "r2": summary.r2[0], "wc": summary.wc[0], "phase_margin_deg": summary.phase_margin_deg[0],
                "tau_e": summary.tau_e[0], "a": summary.coefficients["a"][0], "b": summary.coefficients["b"][0],
                "B": summary.coefficients["bias"][0]}
            simulated_rows.append([f"entry {entry}", label, summary.r2[0], summary.wc[0], truth["wc"],
                                   summary.phase_margin_deg[0], truth["phase_margin_deg"]])
    header = ["ARX", "noise", "R²", "wc (rad/s)", "true wc", "PM (deg)", "true PM"]
    say(report.format_table(header, simulated_rows, title="Simulated loop (Figs. 7-10): ARX read through w′ "
                                                         "(the seed reports R² = 0.999 for all four)"))
    none = results["simulated"]["none"]
    say(f"Fourier coefficients vs true Yp·Yc on the noise-free loop: max error "
        f"{none['fourier_max_error_db']:.3g} dB, {none['fourier_max_error_deg']:.3g} deg")
    say()
    sections.append(report.Section(
        "Simulated system (Figs. 7-10)",
        text="The seed's simulated loop (Fig. 5, Eqs. 7-8) driven by the Table 2 sum of sines; ARX entries 5 and 8 "
             "read through the w′ transform against the true Yp·Yc and the Fourier coefficients.",
        tables=[report.format_table_html(header, simulated_rows)], figures=simulated_figures))

    # ---- campaign
    progress("stage 2/6: the 43-run flight-like campaign (33 '3g', 10 'level')")
    runs = synthetic.campaign(seed=seed)
    conditions = list(runs.conditions)
    truth_wc = np.array([t["wc"] for t in runs.truth])
    truth_response = np.array([freqresp(*t["Yp"], CURVE_OMEGA, tau=t["tau"])
                               * freqresp(*t["Yc"], CURVE_OMEGA) for t in runs.truth])

    progress("stage 3/6: ARX least squares, entries 5 and 8, every run (Table 3)")
    arx = {entry: fit_arx_summary(runs, entry=entry) for entry in (5, 8)}
    table3 = report.table3_summary({e: s.coefficients for e, s in arx.items()}, conditions)
    table_text = report.format_table3(
        table3, reference=report.SEED_TABLE3,
        title="Table 3: least-squares identification, mean and (std) over runs; 'seed' columns: the published values")
    say(table_text)
    say()
    results["table3"] = table3
    results["table3_seed"] = report.SEED_TABLE3

    summaries = [arx[5], arx[8]]
    oe_summary = None
    if not with_oe:
        progress("stage 4/6: output-error fit skipped (pvid reproduce --oe runs it; about 20 s on two cores)")
    else:
        progress("stage 4/6: continuous-delay output-error fit (the seed's conclusion 4), every run")
        try:
            oe_summary = fit_oe_summary(runs, model="precision-k/s", progress=progress, **_reproduce_oe_options())
            summaries.append(oe_summary)
            if not oe_summary.converged.all():
                results["oe_unconverged"] = [runs.names[i] for i in np.flatnonzero(~oe_summary.converged)]
        except Exception as error:  # the seed's own analysis is still written; the command then fails
            results["oe_error"] = f"{type(error).__name__}: {_one_line(error)}"
            progress(f"output-error fit failed, left out: {results['oe_error']}")

    progress("stage 5/6: crossover per run (w′), per condition, Wilcoxon rank-sum; Fourier coefficients and rho^2")
    comparisons = {s.model: compare_crossover(s, conditions) for s in summaries}
    statistics = {s.model: condition_statistics(s, conditions) for s in summaries}
    truth_of = lambda key: np.array([t[key] for t in runs.truth])
    truth_stats = {c: {"n": int(np.sum(np.asarray(conditions) == c)),
                       **{f"{key}_mean": float(truth_of(key)[np.asarray(conditions) == c].mean())
                          for key in ("wc", "tau_e", "phase_margin_deg")}}
                   for c in dict.fromkeys(conditions)}
    from pvid_jax.analysis import compare_conditions

    truth_p = compare_conditions(truth_wc, conditions)["p"]
    rows = []
    for c in dict.fromkeys(conditions):
        row = [c, truth_stats[c]["n"], truth_stats[c]["wc_mean"], truth_stats[c]["tau_e_mean"]]
        for s in summaries:
            st = statistics[s.model][c]
            row += [f"{st['wc_mean']:.3f} ± {st['wc_std']:.3f}", st["tau_e_mean"]]
        row.append(report.SEED_RESULTS["entry8_mean_crossover_rad_s"].get(c))
        rows.append(row)
    p_row = ["Wilcoxon p", "", truth_p, ""]
    for s in summaries:
        p_row += [comparisons[s.model]["p"] if comparisons[s.model] else None, ""]
    p_row.append(report.SEED_RESULTS["crossover_difference_wilcoxon_p"])
    rows.append(p_row)
    header = ["condition", "n", "true wc", "true tau_e"]
    for s in summaries:
        short = "ARX" + s.model.split(":")[1] if s.method == "arx" else "OE"
        header += [f"{short} wc mean ± std", f"{short} tau_e"]
    header.append("seed entry-8 wc")
    crossover_text = report.format_table(header, rows, title="Crossover frequency wc (rad/s) and effective delay "
                                                             "tau_e (s), mean per condition")
    say(crossover_text)
    for s in summaries:
        comp = comparisons[s.model]
        if comp and comp["p"] is None:
            say(f"{_summary_label(s)}: no Wilcoxon rank-sum test ({comp['reason']})")
        elif comp:
            a, b = comp["conditions"]
            say(f"{_summary_label(s)}: mean wc {statistics[s.model][a]['wc_mean']:.3f} ({a}) vs "
                f"{statistics[s.model][b]['wc_mean']:.3f} ({b}) rad/s, Wilcoxon rank-sum p = {comp['p']:.2g}")
    say("seed (flight data, entry 8): 1.71 (3g) vs 1.18 (level) rad/s, p = 0.0075")
    if "oe_unconverged" in results:
        say(f"OE: {len(results['oe_unconverged'])} of {runs.n_runs} runs did not converge and are left out of the "
            f"means and the test: {', '.join(results['oe_unconverged'])}")
    say()

    points = fourier_points(runs, max_frequency=10.0)
    rho = {}
    if points is not None:
        for c in dict.fromkeys(conditions):
            r = rho_squared(points, np.flatnonzero(np.asarray(conditions) == c))
            rho[c] = r
        frequencies = np.nanmedian(points.omega, axis=0)
        say("Fourier coefficients at the forcing's detected frequencies (rad/s): "
            + ", ".join(f"{w:.2f}" for w in frequencies)
            + "  (seed's flight record: 0.18, 0.79, 1.00, 1.49, 2.49, 3.23, 5.09, 7.00)")
        for c, r in rho.items():
            if r is not None:
                say(f"rho^2 ({c}): " + ", ".join("–" if not np.isfinite(v) else f"{v:.2f}" for v in r)
                    + ("  (–: a run of this condition lacks that sine)" if not np.all(np.isfinite(r)) else ""))
        say()
    results["crossover"] = {
        "truth": {"per_condition": truth_stats, "wilcoxon_p": truth_p, "wc": truth_wc, "tau_e": truth_of("tau_e"),
                  "phase_margin_deg": truth_of("phase_margin_deg")},
        **{s.model: {"per_condition": statistics[s.model], "comparison": comparisons[s.model],
                     "wc": s.wc, "phase_margin_deg": s.phase_margin_deg, "tau_e": s.tau_e} for s in summaries},
    }
    if points is not None:
        results["fourier"] = {"frequencies_rad_s": np.nanmedian(points.omega, axis=0),
                              "rho_squared": {c: r for c, r in rho.items()},
                              "magnitude_db_mean": {c: np.nanmean(20 * np.log10(np.abs(points.ratio[np.asarray(conditions) == c])), axis=0)
                                                    for c in dict.fromkeys(conditions)}}

    progress("stage 6/6: figures (Figs. 11-14-like Bode plots, crossover, time histories) and the HTML report")
    numbers = [[11, 13], [12, 14]]  # the seed: Fig. 11/13 entry 5 (3g/level), Fig. 12/14 entry 8
    campaign_figures = condition_bode_figures(
        out, [arx[5], arx[8]], runs, points=points, crossover_from=arx[8], prefix="fig", title="campaign",
        truth_curve=(CURVE_OMEGA, truth_response), figure_numbers=numbers)
    extra_figures = []
    if oe_summary is not None:
        extra_figures += condition_bode_figures(out, [oe_summary, arx[8]], runs, points=points, crossover_from=oe_summary,
                                                prefix="bode_oe", title="campaign",
                                                truth_curve=(CURVE_OMEGA, truth_response))
    extra_figures.append(crossover_figure(out, summaries, runs, comparisons, name="crossover_by_condition.png",
                                          truth=truth_wc))
    first_of_each = [conditions.index(c) for c in dict.fromkeys(conditions)]
    extra_figures += time_history_figures(out, summaries[1:], runs, first_of_each, prefix="time",
                                          ylabel="vehicle output β (simulation units)")

    sections.append(report.Section(
        "Table 3: least-squares coefficients",
        text="Means and standard deviations over runs of the ARX coefficients of Table 1 entries 5 and 8 "
             "(with the bias B of Eq. 15), beside the seed's published Table 3 (flight data).",
        tables=[report.format_table3_html(table3, reference=report.SEED_TABLE3)]))
    sections.append(report.Section(
        "Crossover frequency by condition",
        text="Crossover of each run's open loop read through w′ (ARX) or of the continuous model (output error); "
             "simulation truth beside, wc and tau_e; Wilcoxon rank-sum test between the conditions. The remnant "
             "and gusts of these runs bias the ARX delays (entry 8's tau_e falls short of the truth, entry 5's "
             "exceeds it; on the noise-free seed loop entry 8 gives the true tau_e): compare each tau_e with "
             "the true one, not only with the seed's. " + _truth_separation_text(truth_wc, truth_p, conditions),
        preformatted=crossover_text))
    sections.append(report.Section("Bode plots of the campaign (Figs. 11-14)", figures=campaign_figures))
    sections.append(report.Section("Crossover plot, output-error Bode plots and time histories",
                                   figures=extra_figures))
    results["runs"] = [{"name": n, "condition": c} for n, c in zip(runs.names, conditions)]
    report.write_html_report(out, title="pvid reproduce: Hess & Mnich, identification of pilot-vehicle dynamics",
                             sections=sections, results=results,
                             intro="The seed's analysis on the embedded simulated data (pvid_jax.synthetic).")
    results["_figures"] = report.figure_names(sections)
    return results


def _reproduce_oe_options() -> dict:
    """Options of the output-error fit in ``pvid reproduce``: fit_oe's default noise model, 4 starts."""
    return {"starts": 4, "noise_model": _parse_noise_model(None, "precision-k/s")}


# --------------------------------------------------------------------------- pvid fit


def _fit_settings(args, plant) -> dict:
    return {
        "data": list(args.data), "input": args.input, "output": args.output, "forcing": args.forcing,
        "manifest": args.manifest, "columns": args.columns, "dt": args.dt, "delimiter": args.delimiter,
        "model": args.model, "delay": args.delay, "plant": None if plant is None else
        {"num": plant[0].tolist(), "den": plant[1].tolist()}, "closed_loop": args.closed_loop,
        "starts": args.starts, "input_offset": args.input_offset, "allow_unconverged": args.allow_unconverged,
        "skip_bad": args.skip_bad,
        "json": args.json, "report": args.report, "time_histories": args.time_histories,
        "frequencies": args.frequencies, "window": args.window,
    }


def _check_input_offset_option(model: str, *, closed_loop: bool) -> None:
    from pvid_jax.models import get_model
    from pvid_jax.oe import check_input_offset

    if model.startswith("arx:"):
        raise UsageError(f"--input-offset applies to the output-error models; {model}'s constant term is one already")
    try:
        check_input_offset(True, get_model(model), closed_loop=closed_loop)
    except ValueError as error:
        raise UsageError(f"--input-offset: {error}") from None


def _why_not_fitted(runs, model: str, window, input_expr: str, output_expr: str) -> list:
    """Per run, None or why it cannot be fitted: it lacks the --window, or is shorter than the
    model needs (one line naming the file and the columns)."""
    from pvid_jax.runs import DataError

    if model.startswith("arx:"):
        from pvid_jax.sampled import table1

        structure = table1(int(model.split(":")[1]))
        n_params = (0 if structure.fixed_a is not None else structure.n_a) + structure.n_b + 1
        needed = max(structure.n_a, structure.n_b) + 2 * n_params
    else:
        needed = 64
    reasons = []
    for i, name in enumerate(runs.names):
        length = int(runs.lengths[i])
        if window is not None:
            try:
                length = int(runs.select([i]).between(*window).lengths[0])
            except DataError as error:
                reasons.append(str(error))
                continue
        reasons.append(None if length >= needed else (
            f"{name}: columns '{input_expr}' (input) and '{output_expr}' (output) have {length} samples"
            f"{' in the window' if window is not None else ''}; the model {model} needs at least {needed}. Give "
            "longer runs or a smaller model"))
    return reasons


def _parse_noise_model(text, model: str):
    """--noise-model as fit_oe's noise_model: not given -> fit_oe's default (None for ARX);
    "none" -> None (plain output error)."""
    if text is None:
        if model.startswith("arx:"):
            return None
        from pvid_jax.oe import DEFAULT_NOISE_MODEL

        return DEFAULT_NOISE_MODEL
    if model.startswith("arx:"):
        raise UsageError(f"--noise-model applies to the output-error models, not to {model}")
    from pvid_jax._noise import parse_noise_model

    try:
        kind, _, _ = parse_noise_model(text)
    except ValueError:
        raise UsageError(f"--noise-model {text!r} is unknown; give arma:P,Q or ar:P (whole numbers, not both 0, "
                         "e.g. arma:1,1), or none for plain output error") from None
    return None if kind == "none" else text


def fit_command(args) -> int:
    from pvid_jax import __version__, report
    from pvid_jax.loading import SkippedFile, load_runs_report
    from pvid_jax.models import MODEL_NAMES
    from pvid_jax.runs import first_sample_at

    model = args.model or _default_model(args)
    known = list(ARX_MODELS) + list(MODEL_NAMES)
    if model not in known:
        raise UsageError(f"--model {model!r} is unknown; choose one of: {', '.join(known)}")
    plant = parse_plant(args.plant_num, args.plant_den)
    delay = parse_delay(args.delay)
    if args.starts < 1:
        raise UsageError(f"--starts {args.starts}: give a whole number of starting delays >= 1")
    if args.closed_loop and not args.forcing:
        raise UsageError("--closed-loop simulates the whole loop from the forcing function; give --forcing EXPR")
    if args.closed_loop and model.startswith("arx:"):
        raise UsageError(f"--closed-loop applies to the output-error models, not to {model}")
    noise_model = _parse_noise_model(args.noise_model, model)
    if args.input_offset:
        _check_input_offset_option(model, closed_loop=args.closed_loop)
    frequencies = None if args.frequencies is None else parse_frequencies(args.frequencies)
    _check_output(args.json, "--json", folder=False)
    _check_output(args.report, "--report", folder=True)
    window = None if args.window is None else parse_window(args.window)
    if args.dt is not None and not (math.isfinite(args.dt) and args.dt > 0):
        raise UsageError(f"--dt {args.dt}: give the sample time as a positive number of seconds")
    data = args.data[0] if len(args.data) == 1 else list(args.data)
    progress = Progress(not args.quiet)
    runs, skipped = load_runs_report(
        data, input=args.input, output=args.output, forcing=args.forcing, manifest=args.manifest,
        columns=args.columns, dt=args.dt, delimiter=args.delimiter, skip_bad=args.skip_bad)
    skipped = [SkippedFile(item.file, _option_names(item.reason)) for item in skipped]
    reasons = _why_not_fitted(runs, model, window, args.input, args.output)
    unfit = [i for i, reason in enumerate(reasons) if reason]
    if unfit and (not args.skip_bad or len(unfit) == runs.n_runs):
        raise UsageError(reasons[unfit[0]])
    if unfit:
        skipped += [SkippedFile(runs.names[i], reasons[i].removeprefix(f"{runs.names[i]}: ")) for i in unfit]
        runs = runs.select([i for i in range(runs.n_runs) if i not in unfit])
    for item in skipped:
        print(f"pvid fit: skipped {item.file}: {item.reason}", file=sys.stderr)
    if skipped:
        print(f"pvid fit: {len(skipped)} file(s) skipped (--skip-bad); {runs.n_runs} run(s) fitted", file=sys.stderr)
    if window is not None:
        runs = runs.between(*window)
    # before the fit: a frequency a run cannot hold is refused without waiting for it
    points = None
    if frequencies is not None or runs.forcing is not None:
        points = fourier_points(runs, frequencies=frequencies)
        if points is None:
            print(f"pvid fit: no sine stands out in the forcing '{args.forcing}' of at least half the runs: no "
                  "Fourier points (--frequencies gives them)", file=sys.stderr)
    long_batch = runs.n_runs > CHUNK
    if long_batch:
        progress(f"loaded {runs.n_runs} runs (dt = {runs.dt:.6g} s); fitting {model}")
    if model.startswith("arx:"):
        summary = fit_arx_summary(runs, entry=int(model.split(":")[1]), plant=plant)
    else:
        summary = fit_oe_summary(runs, model=model, delay=delay, starts=args.starts, closed_loop=args.closed_loop,
                                 plant=plant, noise_model=noise_model, input_offset=args.input_offset,
                                 progress=progress if long_batch else None)
    conditions = list(runs.conditions)
    statistics = condition_statistics(summary, conditions)
    comparison = compare_crossover(summary, conditions)
    document = {
        "runs": [_run_document(summary, runs, i) for i in range(runs.n_runs)],
        "conditions": statistics,
        "skipped": [{"file": s.file, "reason": s.reason} for s in skipped],
        "settings": {**_fit_settings(args, plant), "model": model, "delay": delay, "dt_s": runs.dt,
                     "noise_model": noise_model},
        "version": __version__,
    }
    if comparison is not None:
        document["comparison"] = comparison
    text = _fit_summary_text(summary, runs, statistics, comparison)
    if points is not None:
        # the points are ratios of the model's output to its input (Yp with a plant): drawn
        # and compared as the open loop, like the fitted curves
        points.ratio = open_loop_response(points.ratio, points.omega, plant)
        document["fourier"], misfit = _fourier_document(points, summary, "given" if frequencies is not None else
                                                        "detected in the forcing")
        for record, db, deg in zip(document["runs"], *misfit):
            record["fourier_misfit_db"], record["fourier_misfit_deg"] = db, deg
        text += "\n" + _fourier_summary_line(points, misfit, document["fourier"]["source"], summary.converged)
    print(text)
    if args.json:
        try:
            report.write_json_atomic(args.json, document)
        except OSError as err:
            raise UsageError(f"--json {args.json}: cannot be written ({err.strerror or err})") from None
        progress(f"wrote {args.json}") if long_batch else None
    if args.report:
        start = 0.0 if window is None else first_sample_at(window[0], runs.dt) * runs.dt
        fit_report(Path(args.report), summary, runs, document, points=points, summary_text=text, start=start,
                   progress=progress if long_batch else None, time_histories=args.time_histories)
        print(f"report: {Path(args.report) / 'index.html'}")
    if summary.in_band is not None and not summary.in_band.all():
        names = ", ".join(runs.names[i] for i in np.flatnonzero(~summary.in_band))
        print(f"pvid fit: {np.sum(~summary.in_band)} of {runs.n_runs} run(s) have no crossover below the Nyquist "
              f"frequency, so their wc and phase margin are not determined by the samples: {names}", file=sys.stderr)
    bad = [runs.names[i] for i in np.flatnonzero(~summary.converged)]
    if bad:
        reasons = "; ".join(f"{runs.names[i]}: {summary.messages[i] or 'did not converge'}"
                            for i in np.flatnonzero(~summary.converged))
        print(f"pvid fit: {len(bad)} of {runs.n_runs} run(s) did not converge: {reasons}", file=sys.stderr)
        if not args.allow_unconverged:
            print("pvid fit: exit code 1; --allow-unconverged accepts these results", file=sys.stderr)
            return EXIT_UNCONVERGED
    return EXIT_OK


def _default_model(args) -> str:
    return "precision" if args.plant_num is not None else "crossover-nm"


def _run_document(summary: FitSummary, runs, i: int) -> dict:
    return {
        "file": runs.names[i], "condition": runs.conditions[i], "converged": bool(summary.converged[i]),
        "message": summary.messages[i],
        "params": dict(zip(summary.param_names, summary.params[i].tolist())),
        "stderr": dict(zip(summary.param_names, summary.stderr[i].tolist())),
        "tau": summary.tau[i], "wc": summary.wc[i], "phase_margin_deg": summary.phase_margin_deg[i],
        "tau_e": summary.tau_e[i], "vaf": summary.vaf[i], "r2": summary.r2[i],
        "whiteness_p": summary.whiteness_p[i], "independence_p": summary.independence_p[i],
        "bic": None if summary.bic is None else summary.bic[i],
        "crossover_in_band": None if summary.in_band is None else bool(summary.in_band[i]),
        "delay_identifiable": None if summary.delay_identifiable is None else bool(summary.delay_identifiable[i]),
        "samples": int(runs.lengths[i]),
    }


NAMED_RUNS = 10
"""The summary's note on unidentifiable delays names at most this many runs (then counts the rest)."""


def _fit_summary_text(summary: FitSummary, runs, statistics: dict, comparison: dict | None) -> str:
    from pvid_jax import report

    header = ["run", "condition", "converged", "wc (rad/s)", "PM (deg)", "tau_e (s)", "tau (s)", "VAF (%)", "R²",
              "white p", "indep p"]
    rows = [[runs.names[i], runs.conditions[i] or "", bool(summary.converged[i]), summary.wc[i],
             summary.phase_margin_deg[i], summary.tau_e[i], summary.tau[i], summary.vaf[i], summary.r2[i],
             summary.whiteness_p[i], summary.independence_p[i]]
            for i in range(runs.n_runs)]
    if "input_offset" in summary.param_names:  # --input-offset: u0 and its standard error, input units
        k = summary.param_names.index("input_offset")
        header += ["u0", "u0 s.e."]
        for row, value, error in zip(rows, summary.params[:, k], summary.stderr[:, k]):
            row += [value, error]
    lines = [report.format_table(header, rows, title=f"pvid fit: model {summary.model}, {runs.n_runs} run(s), "
                                                     f"dt = {runs.dt:.6g} s")]
    header = ["condition", "n", "not conv.", "no wc", "wc mean", "wc std", "PM mean", "tau_e mean", "tau_e std",
              "tau mean"]
    rows = [[c or "(none)", s["n"], s["n_not_converged"], s["n_without_crossover"], s["wc_mean"], s["wc_std"],
             s["phase_margin_deg_mean"], s["tau_e_mean"], s["tau_e_std"], s["tau_mean"]] for c, s in statistics.items()]
    lines += ["", report.format_table(header, rows, title="per condition (wc rad/s, PM deg, tau s; the means leave "
                                                         "out the runs that did not converge, and wc, PM and tau_e "
                                                         "those with no crossover below the Nyquist frequency)")]
    for i in np.flatnonzero(~np.asarray(summary.converged, bool)):
        reason = summary.messages[i] if i < len(summary.messages) else ""
        lines.append(f"{runs.names[i]} did not converge: {reason or 'no reason given'}")
    poor = np.flatnonzero(np.asarray(summary.vaf, float) < 0)
    if poor.size:  # converged or not: the fit is worse than the output's mean
        lines.append(f"{poor.size} run(s) have a negative VAF (the model follows the output less well than the "
                     "output's mean does): check the model, the plant and the columns before reading their "
                     "parameters or crossover: " + ", ".join(f"{runs.names[i]} ({summary.vaf[i]:.1f} %)" for i in poor))
    if summary.delay_identifiable is not None:
        unidentified = np.flatnonzero(~np.asarray(summary.delay_identifiable, bool))
        if unidentified.size:
            named = ", ".join(runs.names[i] for i in unidentified[:NAMED_RUNS])
            more = f" and {unidentified.size - NAMED_RUNS} more" if unidentified.size > NAMED_RUNS else ""
            lines.append(f"tau is not identifiable on {unidentified.size} of {runs.n_runs} run(s) (driven to 0, its "
                         "standard error above half of it, or correlated beyond 0.95 with another parameter; "
                         f"JSON delay_identifiable): read tau_e and the phase margin there, not tau: {named}{more}")
    if comparison is not None:
        a, b = comparison["conditions"]
        if comparison["p"] is None:
            lines.append(f"Wilcoxon rank-sum on wc, {a} vs {b}: not computed ({comparison['reason']})")
        else:
            lines.append(f"Wilcoxon rank-sum on wc, {a} vs {b}: statistic {comparison['statistic']:.3f}, "
                         f"p = {comparison['p']:.3g} ({comparison['method']})")
    return "\n".join(lines)


TIME_HISTORIES = 100
"""``pvid fit --report`` draws the time histories of at most this many runs by default (about
0.3 s each); the report says how many it drew."""


def fit_report(directory: Path, summary: FitSummary, runs, document: dict, *, summary_text: str, points=None,
               start: float = 0.0, progress=None, time_histories: int | None = TIME_HISTORIES):
    """The --report folder: Bode per condition (with the open-loop Fourier ``points``, if any),
    crossover strip plot, time histories (of the first ``time_histories`` runs; None: all),
    table, JSON. ``summary_text``: the terminal's summary, shown as the page's. ``start``: the
    time of the runs' first sample (a window's)."""
    from pvid_jax import report

    directory.mkdir(parents=True, exist_ok=True)
    _clear_figures(directory, FIT_FIGURES)
    if progress:
        progress("writing the report")
    top = float(min(np.pi / runs.dt, CURVE_OMEGA[-1]))
    high = top if points is None else float(min(top, max(2 * np.nanmax(points.omega), 1.0)))
    omega_range = (float(CURVE_OMEGA[0]) if points is None else max(CURVE_OMEGA[0], 0.5 * np.nanmin(points.omega)), high)
    what = "open loop Yp·Yc (model × plant)" if document["settings"]["plant"] is not None else "fitted model"
    bode = condition_bode_figures(directory, [summary], runs, points=points, crossover_from=summary, prefix="bode",
                                  title=what, omega_range=omega_range)
    comparisons = {summary.model: document.get("comparison")}
    strip = [crossover_figure(directory, [summary], runs, comparisons, name="crossover_by_condition.png")]
    output = document["settings"]["output"]
    drawn = runs.n_runs if time_histories is None else min(time_histories, runs.n_runs)
    times = time_history_figures(directory, [summary], runs, range(drawn), prefix="time",
                                 ylabel=f"output {output} (data units)", start=start)
    times_text = "" if drawn == runs.n_runs else (
        f"The first {drawn} of {runs.n_runs} runs (pvid fit --time-histories N or all draws more); every run's "
        "values are in the summary above and in results.json.")
    sections = [report.Section("Summary", preformatted=summary_text)]
    if summary.coefficients is not None:
        table = report.table3_summary({int(summary.model.split(":")[1]): summary.coefficients}, runs.conditions)
        sections.append(report.Section("Table 3-style coefficients", tables=[report.format_table3_html(
            table, caption="ARX coefficients, mean (std) over runs per condition")]))
    else:
        labels = np.asarray(runs.conditions, dtype=object)
        header = ["parameter"] + [f"{c or '(none)'} mean (std)" for c in dict.fromkeys(runs.conditions)]
        rows = []
        for k, name in enumerate(summary.param_names):
            row = [name]
            for c in dict.fromkeys(runs.conditions):
                v = summary.params[(labels == c) & summary.converged, k]
                row.append(f"{v.mean():.4g} ({v.std(ddof=1):.3g})" if v.size > 1 else f"{v.mean():.4g}")
            rows.append(row)
        sections.append(report.Section("Parameters (Table 3 style)", tables=[report.format_table_html(header, rows)]))
    if document.get("skipped"):
        sections.append(report.Section("Skipped files", tables=[report.format_table_html(
            ["file", "reason"], [[s["file"], s["reason"]] for s in document["skipped"]])]))
    sections += [report.Section("Bode plots per condition", figures=bode),
                 report.Section("Crossover frequency by condition", figures=strip),
                 report.Section("Time histories", text=times_text, figures=times)]
    report.write_html_report(directory, title=f"pvid fit: {summary.model}", sections=sections, results=document)


# --------------------------------------------------------------------------- argument parsing and main


def _time_histories(text: str) -> int | None:
    if text.strip().lower() == "all":
        return None
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: give a number of runs (0 or more) or 'all'")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pvid", description="Pilot-vehicle identification from sampled tracking data.",
        epilog="exit codes: 0 success, 1 a run did not converge, 2 bad input or options")
    commands = parser.add_subparsers(dest="command", required=True, metavar="{reproduce,fit}")

    rep = commands.add_parser("reproduce", help="the seed paper's analysis on the embedded simulated data",
                              description="Run the seed's whole analysis (Hess & Mnich) on the embedded simulated "
                                          "data: Table 3, crossover per condition with the Wilcoxon test, Bode "
                                          "figures like Figs. 7-14, an HTML report.")
    rep.add_argument("--out", required=True, help="folder for the figures, index.html and results.json")
    rep.add_argument("--seed", type=int, default=0, help="seed of the simulated data (default 0)")
    rep.add_argument("--oe", action="store_true",
                     help="also fit the continuous-delay output-error model to every run (about 20 s more on two cores)")
    rep.add_argument("--quiet", action="store_true", help="no progress lines")
    rep.set_defaults(handler=reproduce_command)

    fit = commands.add_parser(
        "fit", help="fit a model to every run of a folder of recordings",
        description="Fit a model to every run and print a summary: per run the crossover frequency wc (rad/s), "
                    "phase margin (deg), effective delay tau_e (s), the fitted delay tau (s), VAF (%) and R²; per "
                    "condition the means and, with two conditions, the Wilcoxon rank-sum test.",
        epilog="exit codes: 0 success, 1 a run did not converge (unless --allow-unconverged), 2 bad input or options")
    fit.add_argument("data", nargs="+", metavar="DATA", help="a folder, a glob or files (CSV, NPZ, MAT)")
    fit.add_argument("--input", required=True, metavar="EXPR", help="input column, or 'a - b' (e.g. 'ref - q')")
    fit.add_argument("--output", required=True, metavar="EXPR", help="output column, or 'a - b'")
    fit.add_argument("--forcing", metavar="EXPR", help="forcing-function column (gives Fourier points at the sines "
                                                        "detected in it)")
    fit.add_argument("--frequencies", metavar="W,...",
                     help="the forcing's sine frequencies, rad/s (or Hz with a final 'hz'): Fourier points there, "
                          "not at detected ones; no --forcing needed")
    fit.add_argument("--manifest", metavar="FILE", help="CSV with columns file,condition (default: the folder's runs.csv)")
    fit.add_argument("--columns", metavar="A,B,...", help="names for all columns, when the header is missing or short")
    fit.add_argument("--window", metavar="START:STOP",
                     help="fit (and take Fourier points over) only START <= t < STOP, in s from each run's first "
                          "sample (e.g. 5:45); START: runs to each run's end")
    fit.add_argument("--dt", type=float, metavar="S", help="sample time in s when the files have no time column")
    fit.add_argument("--delimiter", metavar="SEP", help="comma, semicolon, tab or whitespace (default: detected)")
    fit.add_argument("--model", metavar="NAME",
                     help="arx:1 ... arx:8 (Table 1, least squares), or an output-error model: crossover, "
                          "crossover-nm, precision, precision-k/s, table1:N (default: crossover-nm, or precision "
                          "with a plant)")
    fit.add_argument("--delay", default="cubic", metavar="KIND", help="cubic (default), foh, zoh or pade:N")
    fit.add_argument("--plant-num", metavar="C,...", help="plant Yc numerator, descending powers of s")
    fit.add_argument("--plant-den", metavar="C,...", help="plant Yc denominator, descending powers of s (1,0 = 1/s)")
    fit.add_argument("--noise-model", metavar="SPEC",
                     help="output-error models: arma:P,Q or ar:P noise model (default arma:1,1), none = plain output error")
    fit.add_argument("--closed-loop", action="store_true", help="fit the whole loop simulated from the forcing")
    fit.add_argument("--input-offset", action="store_true",
                     help="also estimate a constant added to the input (a pilot's trim ahead of an integrating model)")
    fit.add_argument("--starts", type=int, default=8, metavar="N", help="starting delays per run (default 8)")
    fit.add_argument("--json", metavar="FILE", help="write the results as JSON (atomically)")
    fit.add_argument("--report", metavar="DIR", help="write index.html, figures and results.json into DIR")
    fit.add_argument("--time-histories", type=_time_histories, default=TIME_HISTORIES, metavar="N",
                     help=f"with --report, draw the time histories of the first N runs (default {TIME_HISTORIES}; "
                          "'all' for every run)")
    fit.add_argument("--allow-unconverged", action="store_true", help="exit 0 even when a run did not converge")
    fit.add_argument("--skip-bad", action="store_true", help="skip bad files (each is listed) instead of stopping")
    fit.add_argument("--quiet", action="store_true", help="no progress lines")
    fit.set_defaults(handler=fit_command)
    return parser


def reproduce_command(args) -> int:
    _check_output(args.out, "--out", folder=True)
    start = time.perf_counter()
    results = reproduce(Path(args.out), seed=args.seed, with_oe=args.oe, progress=Progress(not args.quiet))
    print(f"wrote {len(results['_figures'])} figures, index.html and results.json to {args.out} "
          f"in {time.perf_counter() - start:.1f} s")
    if "oe_error" in results:
        print(f"pvid reproduce: the output-error fit (--oe) failed and is not in the report: {results['oe_error']}",
              file=sys.stderr)
        return EXIT_UNCONVERGED
    if "oe_unconverged" in results:
        print(f"pvid reproduce: {len(results['oe_unconverged'])} output-error fit(s) (--oe) did not converge (left "
              f"out of the statistics): {', '.join(results['oe_unconverged'])}", file=sys.stderr)
        return EXIT_UNCONVERGED
    return EXIT_OK


def main(argv=None) -> int:
    """Entry point of the ``pvid`` script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from pvid_jax.runs import DataError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # NaN means of runs without a crossover
            return args.handler(args)
    except (DataError, UsageError, OSError, ValueError) as error:
        if os.environ.get("PVID_DEBUG"):
            raise
        print(f"pvid {args.command}: error: {_one_line(error)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"pvid {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

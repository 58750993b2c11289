"""Figures, tables and the HTML report, from plain arrays.

Everything here works on NumPy arrays (frequencies in rad/s, complex frequency
responses, coefficient arrays ``[runs, n]``), so it does not depend on how they were
estimated. matplotlib is imported inside the figure functions only, through its
object-oriented API with the Agg canvas: importing :mod:`pvid_jax` never needs
matplotlib, and no global pyplot state or backend is touched.

Bode figures follow the seed's Figs. 7-14: magnitude in dB and phase in deg against
frequency in rad/s on a log axis; Fourier-coefficient points with their spread
across runs, model curves as mean +/- std bands, and the crossover model
omega_c/(j omega) e^{-j omega tau_e} drawn.
"""

from __future__ import annotations

import html
import json
import math
import os
import tempfile
import urllib.parse
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pvid_jax.analysis import _unwrapped_phase

__all__ = [
    "SEED_TABLE3",
    "SEED_RESULTS",
    "Curve",
    "Band",
    "Points",
    "Section",
    "magnitude_phase",
    "bode_figure",
    "time_history_figure",
    "crossover_strip_figure",
    "save_figure",
    "table3_summary",
    "format_table3",
    "format_table3_html",
    "format_table",
    "format_table_html",
    "to_jsonable",
    "write_json_atomic",
    "figure_names",
    "write_html_report",
]

# The seed's Table 3 (Hess & Mnich): mean and (std) over runs of the least-squares
# coefficients, model beta_n = sum a_i beta_{n-i} + sum b_i beta_e_{n-i} + B.
# The printed text lost two minus signs (level a2 of entry 5, level a3 of entry 8);
# they are restored here, as in shared/reference/seed_tables.json.
SEED_TABLE3 = {
    5: {
        "3g": {"n": 33, "mean": {"a": [1.50, -0.502], "b": [-0.0849, 0.148], "B": 0.224},
               "std": {"a": [0.221, 0.218], "b": [0.180, 0.197], "B": 0.327}},
        "level": {"n": 10, "mean": {"a": [1.61, -0.611], "b": [-0.0360, 0.0684], "B": 0.189},
                  "std": {"a": [0.125, 0.124], "b": [0.0497, 0.0519], "B": 0.135}},
    },
    8: {
        "3g": {"n": 33, "mean": {"a": [1.28, 0.00666, -0.288], "b": [-0.0858, 0.119, 0.0317], "B": 0.253},
               "std": {"a": [0.211, 0.218, 0.138], "b": [0.160, 0.131, 0.107], "B": 0.361}},
        "level": {"n": 10, "mean": {"a": [1.30, 0.119, -0.422], "b": [-0.0321, 0.0459, 0.0181], "B": 0.204},
                  "std": {"a": [0.119, 0.183, 0.0794], "b": [0.0293, 0.0312, 0.0374], "B": 0.145}},
    },
}

# The seed's reported numbers (entry 8 mean crossover in rad/s, Wilcoxon p, simulated R^2).
SEED_RESULTS = {
    "entry8_mean_crossover_rad_s": {"3g": 1.71, "level": 1.18},
    "crossover_difference_wilcoxon_p": 0.0075,
    "simulated_fit_R2": 0.999,
}

# Fixed colours so a condition or a method looks the same in every figure.
_CONDITION_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def condition_colour(k: int) -> str:
    """The colour of condition (or series) k in every figure."""
    return _CONDITION_COLOURS[k % len(_CONDITION_COLOURS)]


_FIGSIZE_BODE = (7.0, 6.4)
_DPI = 110


@dataclass(frozen=True)
class Curve:
    """One frequency response drawn as a line.

    Attributes:
        label: legend text.
        omega: frequencies in rad/s, ``[freqs]``.
        response: complex response, ``[freqs]``.
        colour, style: matplotlib colour and line style.
    """

    label: str
    omega: np.ndarray
    response: np.ndarray
    colour: str = "black"
    style: str = "-"


@dataclass(frozen=True)
class Band:
    """Responses of several runs drawn as their mean line and a mean +/- std band.

    Attributes:
        label: legend text.
        omega: frequencies in rad/s, ``[freqs]``.
        responses: complex responses, ``[runs, freqs]``. Runs whose response is not
            finite everywhere are left out of the mean and the std.
    """

    label: str
    omega: np.ndarray
    responses: np.ndarray
    colour: str = "tab:blue"
    style: str = "-"


@dataclass(frozen=True)
class Points:
    """Fourier-coefficient points: the mean over runs with std error bars.

    Attributes:
        label: legend text.
        omega: frequencies in rad/s, ``[freqs]`` or ``[runs, freqs]`` (per-run detected
            frequencies; each column is drawn at its mean frequency).
        responses: complex ratios C_out/C_in, ``[runs, freqs]`` (or ``[freqs]`` for one run).
    """

    label: str
    omega: np.ndarray
    responses: np.ndarray
    colour: str = "black"
    marker: str = "o"


def magnitude_phase(response, omega=None) -> tuple[np.ndarray, np.ndarray]:
    """Magnitude in dB and phase in deg of complex responses ``[..., freqs]``.

    The phase is unwrapped along frequency (in ascending ``omega``, ``[..., freqs]`` rad/s;
    None: the responses are in ascending frequency), and each run is put on the branch whose
    lowest-frequency phase lies within 180 deg of the runs' circular mean there, itself
    taken in (-270, 90] deg (loop responses lag), so runs can be averaged.
    """
    response = np.asarray(response, dtype=complex)
    with np.errstate(divide="ignore", invalid="ignore"):
        magnitude_db = 20.0 * np.log10(np.abs(response))
    # over each run's finite entries: a NaN filled in could move the later phases by 360 deg
    phase = np.degrees(_unwrapped_phase(response, omega)) if response.size else np.zeros(response.shape)
    if phase.shape[-1] > 0:
        rows = phase.reshape(-1, phase.shape[-1])
        rank = np.arange(rows.shape[1]) if omega is None else np.broadcast_to(omega, phase.shape).reshape(rows.shape)
        lowest = np.argmin(np.where(np.isfinite(rows), rank, np.inf), axis=1)
        first = rows[np.arange(rows.shape[0]), lowest][:, None]  # NaN: none
        have = np.isfinite(first)
        # circular mean of the first phases, placed in (-270, 90] deg: loops lag
        mean_direction = np.angle(np.sum(np.where(have, np.exp(1j * np.radians(np.where(have, first, 0.0))), 0.0)))
        reference = np.degrees(mean_direction)
        reference = reference - 360.0 if reference > 90.0 else reference
        phase = (rows - np.where(have, 360.0 * np.round((first - reference) / 360.0), 0.0)).reshape(phase.shape)
    return magnitude_db, phase


def _mean_std(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Mean and sample std over the first axis, using only the rows finite everywhere."""
    values = np.atleast_2d(values)
    keep = np.all(np.isfinite(values), axis=-1)
    good = values[keep]
    if good.shape[0] == 0:
        nan = np.full(values.shape[-1], np.nan)
        return nan, nan, 0
    mean = good.mean(axis=0)
    std = good.std(axis=0, ddof=1) if good.shape[0] > 1 else np.zeros_like(mean)
    return mean, std, int(good.shape[0])


def _column_mean_std(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per column: mean and sample std over the finite rows, and their count (a run may lack a sine)."""
    values = np.atleast_2d(values)
    finite = np.isfinite(values)
    count = finite.sum(axis=0)
    filled = np.where(finite, values, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, filled.sum(axis=0) / count, np.nan)
        squares = np.where(finite, (values - mean) ** 2, 0.0).sum(axis=0)
        std = np.where(count > 1, np.sqrt(squares / (count - 1)), 0.0)
    return mean, std, count


def _new_figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=figsize, dpi=_DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def bode_figure(
    *,
    title: str,
    curves: Sequence[Curve] = (),
    bands: Sequence[Band] = (),
    points: Sequence[Points] = (),
    crossover_model: Mapping | None = None,
    omega_range: tuple[float, float] | None = None,
    note: str | None = None,
):
    """A Bode figure like the seed's Figs. 7-14: magnitude (dB) and phase (deg) vs rad/s.

    Args:
        title: figure title.
        curves: single responses drawn as lines (e.g. the true Yp Yc, one ARX fit).
        bands: responses of many runs drawn as mean +/- std (e.g. ARX per condition).
        points: Fourier-coefficient points with their std across runs as error bars (per point
            over the runs that have that sine).
        crossover_model: ``{"wc": rad/s, "tau_e": s}`` and optionally ``"source"`` (legend
            text, e.g. "truth"); draws omega_c/(j omega) e^{-j omega tau_e} (the crossover
            model, Eq. 1) over the plotted range, and marks omega_c.
        omega_range: (low, high) frequency limits in rad/s; by default the span of the data.
            Only data inside it is drawn (so the axes scale to what is shown).
        note: a line of small text under the axes (e.g. R^2 or rho^2).

    Returns:
        a matplotlib ``Figure`` (Agg canvas); save it with :func:`save_figure`.
    """
    figure = _new_figure(_FIGSIZE_BODE)
    ax_mag, ax_phase = figure.subplots(2, 1, sharex=True)

    if omega_range is None:
        spans = [(np.nanmin(o), np.nanmax(o)) for o in
                 [np.asarray(b.omega, float) for b in bands] + [np.asarray(c.omega, float) for c in curves]
                 + [np.nanmean(np.atleast_2d(np.asarray(g.omega, float)), axis=0) for g in points]]
        omega_range = (min(s[0] for s in spans), max(s[1] for s in spans)) if spans else (0.1, 10.0)
    low, high = omega_range
    # draw only the visible range, so the axes scale to what is shown
    inside = lambda w: (w >= low * (1 - 1e-9)) & (w <= high * (1 + 1e-9))

    for band in bands:
        omega = np.asarray(band.omega, float)
        keep = inside(omega)
        magnitude_db, phase = magnitude_phase(np.atleast_2d(band.responses))
        for ax, values in ((ax_mag, magnitude_db), (ax_phase, phase)):
            mean, std, n = _mean_std(values[:, keep])
            if n == 0:
                continue
            label = f"{band.label} (mean ± std, n={n})" if n > 1 else band.label
            ax.plot(omega[keep], mean, band.style, color=band.colour, lw=1.8, label=label)
            if n > 1:
                ax.fill_between(omega[keep], mean - std, mean + std, color=band.colour, alpha=0.2, lw=0)

    for curve in curves:
        omega = np.asarray(curve.omega, float)
        keep = inside(omega)
        magnitude_db, phase = magnitude_phase(curve.response)
        ax_mag.plot(omega[keep], magnitude_db[keep], curve.style, color=curve.colour, lw=1.5, label=curve.label)
        ax_phase.plot(omega[keep], phase[keep], curve.style, color=curve.colour, lw=1.5, label=curve.label)

    for group in points:
        responses = np.atleast_2d(np.asarray(group.responses, complex))
        omega = np.asarray(group.omega, float)
        omega = np.broadcast_to(omega, responses.shape) if omega.ndim == 1 else omega
        omega_mean = np.nanmean(omega, axis=0)
        keep = inside(omega_mean)
        magnitude_db, phase = magnitude_phase(responses)
        for ax, values in ((ax_mag, magnitude_db), (ax_phase, phase)):
            mean, std, count = _column_mean_std(values[:, keep])
            shown = count > 0
            if not shown.any():
                continue
            low_n, high_n = count[shown].min(), count[shown].max()
            n_text = f"n={high_n}" if low_n == high_n else f"n={low_n}–{high_n} per point"
            label = f"{group.label} (mean ± std, {n_text})" if high_n > 1 else group.label
            ax.errorbar(omega_mean[keep][shown], mean[shown], yerr=std[shown] if high_n > 1 else None,
                        fmt=group.marker, color=group.colour, ms=5, capsize=3, lw=1.2, label=label, zorder=5)

    # the crossover model is a reading aid: it keeps the axes the data set (its phase can fall far)
    data_limits = [ax.get_ylim() for ax in (ax_mag, ax_phase)] if (bands or curves or points) else None
    if crossover_model is not None and np.isfinite(crossover_model.get("wc", np.nan)):
        wc = float(crossover_model["wc"])
        tau_e = float(crossover_model.get("tau_e", 0.0))
        omega = np.geomspace(low, high, 200)
        model = wc / (1j * omega) * np.exp(-1j * omega * tau_e)
        magnitude_db, phase = magnitude_phase(model)
        source = crossover_model.get("source")
        label = (f"crossover model{f' ({source})' if source else ''} ωc/s·e^(−τe s): "
                 f"ωc = {wc:.2f} rad/s, τe = {tau_e:.3f} s")
        ax_mag.plot(omega, magnitude_db, ":", color="tab:green", lw=1.8, label=label)
        ax_phase.plot(omega, phase, ":", color="tab:green", lw=1.8, label=label)
        for ax in (ax_mag, ax_phase):
            ax.axvline(wc, color="tab:green", lw=0.8, alpha=0.6)
        if data_limits is not None:
            for ax, (bottom, top) in zip((ax_mag, ax_phase), data_limits):
                ax.set_ylim(bottom, top)

    ax_mag.axhline(0.0, color="0.4", lw=0.8)
    ax_phase.axhline(-180.0, color="0.4", lw=0.8)
    ax_mag.set_xscale("log")
    ax_mag.set_xlim(low, high)
    ax_mag.set_ylabel("magnitude (dB)")
    ax_phase.set_ylabel("phase (deg)")
    ax_phase.set_xlabel("frequency ω, or ν′ for the w′ curves (rad/s)")
    ax_mag.set_title(title, fontsize=11)
    for ax in (ax_mag, ax_phase):
        ax.grid(True, which="both", alpha=0.3)
    ax_mag.legend(fontsize=7.5, loc="lower left")
    if note:
        ax_phase.text(0.99, 0.97, note, transform=ax_phase.transAxes, fontsize=8, ha="right", va="top",
                      bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.9))
    return figure


def time_history_figure(
    t,
    measured,
    predicted: Mapping[str, np.ndarray] | np.ndarray,
    *,
    title: str,
    ylabel: str = "output",
    forcing=None,
):
    """Measured against predicted output, and the residuals, for one run.

    Args:
        t: time in s, ``[samples]``.
        measured: the measured output, ``[samples]``.
        predicted: one prediction ``[samples]`` or ``{label: [samples]}`` for several.
            Non-finite samples (e.g. the first lags of a one-step prediction) are not drawn.
        title: figure title.
        ylabel: name and unit of the output (the data's own unit).
        forcing: optional forcing function ``[samples]`` drawn thin in grey.
    """
    t = np.asarray(t, float)
    measured = np.asarray(measured, float)
    if not isinstance(predicted, Mapping):
        predicted = {"predicted": predicted}
    figure = _new_figure((8.0, 5.2))
    ax_out, ax_res = figure.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    if forcing is not None:
        ax_out.plot(t, np.asarray(forcing, float), color="0.65", lw=0.8, label="forcing")
    ax_out.plot(t, measured, color="black", lw=1.1, label="measured")
    colours = ("tab:red", "tab:blue", "tab:green", "tab:purple")
    for (label, values), colour in zip(predicted.items(), colours):
        values = np.asarray(values, float)
        residual = measured - values
        rms = math.sqrt(np.nanmean(residual**2))
        ax_out.plot(t, values, color=colour, lw=1.0, alpha=0.85, label=label)
        ax_res.plot(t, residual, color=colour, lw=0.8, label=f"{label}: rms {rms:.3g}")
    ax_out.set_ylabel(ylabel)
    ax_res.set_ylabel("residual")
    ax_res.set_xlabel("time (s)")
    ax_out.set_title(title, fontsize=11)
    ax_out.legend(fontsize=8, loc="upper right")
    ax_res.legend(fontsize=8, loc="upper right")
    for ax in (ax_out, ax_res):
        ax.grid(True, alpha=0.3)
    ax_res.axhline(0.0, color="0.4", lw=0.8)
    return figure


def crossover_strip_figure(
    values: Mapping,
    *,
    p: Mapping[str, float] | float | None = None,
    title: str = "crossover frequency per condition",
    ylabel: str = "crossover frequency ωc (rad/s)",
    truth: Mapping[str, np.ndarray] | None = None,
    test: str = "Wilcoxon rank-sum",
):
    """Box and strip plot of a per-run quantity by condition, one panel per method.

    Args:
        values: ``{condition: [runs]}`` for one method, or ``{method: {condition: [runs]}}``.
            Non-finite values are left out and counted in the panel title.
        p: the test's p-value, one float or ``{method: p}``; shown in the panel title.
        truth: optional ``{condition: [runs]}`` of true values (simulated data), drawn as
            hollow diamonds beside each box.
    """
    first = next(iter(values.values()), None)
    nested = isinstance(first, Mapping)
    panels = dict(values) if nested else {"": values}
    p_by_panel = p if isinstance(p, Mapping) else {name: p for name in panels}
    figure = _new_figure((3.2 * len(panels) + 1.0, 4.4))
    axes = np.atleast_1d(figure.subplots(1, len(panels), sharey=True, squeeze=False)[0])
    rng = np.random.default_rng(0)  # jitter only; fixed so the figure is reproducible
    for ax, (method, groups) in zip(axes, panels.items()):
        names = list(groups)
        data, dropped = [], 0
        for name in names:
            v = np.asarray(groups[name], float).ravel()
            dropped += int(np.sum(~np.isfinite(v)))
            data.append(v[np.isfinite(v)])
        positions = np.arange(1, len(names) + 1)
        ax.boxplot([d if d.size else [np.nan] for d in data], positions=positions, widths=0.5,
                   showfliers=False, medianprops=dict(color="black"))
        for k, (pos, d) in enumerate(zip(positions, data)):
            colour = condition_colour(k)
            ax.plot(pos + rng.uniform(-0.12, 0.12, d.size), d, "o", color=colour, ms=4, alpha=0.8,
                    label="per run" if k == 0 else None)
            if d.size:
                ax.plot([pos - 0.3, pos + 0.3], [d.mean()] * 2, "-", color=colour, lw=2.2,
                        label="mean" if k == 0 else None)
            if truth is not None and names[k] in truth:
                tv = np.asarray(truth[names[k]], float)
                ax.plot(np.full(tv.size, pos + 0.38), tv, "d", mfc="none", color="0.3", ms=4,
                        label="simulation truth" if k == 0 else None)
        ax.set_xticks(positions, [f"{n or '(none)'}\nn={d.size}" for n, d in zip(names, data)])
        heading = method
        pv = p_by_panel.get(method)
        if pv is not None and np.isfinite(pv):
            heading = f"{method}\n{test} p = {pv:.2g}" if method else f"{test} p = {pv:.2g}"
        if dropped:
            heading += f"\n({dropped} runs without a crossover left out)"
        ax.set_title(heading, fontsize=9)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0].set_ylabel(ylabel)
    axes[0].legend(fontsize=7.5, loc="best")
    figure.suptitle(title, fontsize=11)
    return figure


def save_figure(figure, path) -> Path:
    """Write a figure as PNG (creating the folder) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, format="png", dpi=_DPI)
    return path


# --------------------------------------------------------------------------- tables


def table3_summary(coefficients: Mapping, conditions: Sequence[str]) -> dict:
    """Means and sample standard deviations of ARX coefficients per condition (Table 3).

    Args:
        coefficients: ``{entry: {"a": [runs, na], "b": [runs, nb], "bias": [runs]}}``, with
            optionally ``"converged": [runs]`` bool: runs whose fit did not converge (their
            coefficients not determined) are left out, as are runs with non-finite ones.
        conditions: the condition label of each run, ``[runs]``.

    Returns:
        ``{entry: {condition: {"n", "left_out", "mean": {"a", "b", "B"}, "std": {"a", "b", "B"}}}}``,
        n the runs averaged and left_out the others, conditions in order of first
        appearance; the std uses ddof=1 (NaN for one run).
    """
    conditions = list(conditions)
    order = list(dict.fromkeys(conditions))
    labels = np.asarray(conditions, dtype=object)
    summary = {}
    for entry, coef in coefficients.items():
        a = np.asarray(coef["a"], float).reshape(len(conditions), -1)
        b = np.asarray(coef["b"], float).reshape(len(conditions), -1)
        bias = np.asarray(coef["bias"], float).reshape(len(conditions))
        usable = np.asarray(coef.get("converged", np.ones(len(conditions), bool)), bool)
        usable = usable & np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1) & np.isfinite(bias)
        summary[entry] = {}
        for name in order:
            rows = (labels == name) & usable
            n = int(rows.sum())
            std = (lambda x: np.std(x, axis=0, ddof=1)) if n > 1 else (lambda x: np.full(np.shape(x)[1:], np.nan))
            summary[entry][name] = {
                "n": n, "left_out": int(np.sum(labels == name)) - n,
                "mean": {"a": a[rows].mean(0).tolist(), "b": b[rows].mean(0).tolist(), "B": float(bias[rows].mean())},
                "std": {"a": np.atleast_1d(std(a[rows])).tolist(), "b": np.atleast_1d(std(b[rows])).tolist(),
                        "B": float(std(bias[rows][:, None])[0])},
            }
    return summary


def _coefficient_rows(summary: Mapping) -> list[tuple[str, str, int | None]]:
    """Row keys (label, group, index) covering every entry's a's, b's and B."""
    na = max(len(c["mean"]["a"]) for entry in summary.values() for c in entry.values())
    nb = max(len(c["mean"]["b"]) for entry in summary.values() for c in entry.values())
    return [(f"a{i + 1}", "a", i) for i in range(na)] + [(f"b{i + 1}", "b", i) for i in range(nb)] + [("B", "B", None)]


def _cell(stats: Mapping | None, group: str, index: int | None, which: str) -> float | None:
    if stats is None:
        return None
    values = stats[which][group]
    if index is None:
        return values
    return values[index] if index < len(values) else None


def _num(value, *, parens=False) -> str:
    """Three significant digits, trailing zeros kept, as the seed prints its tables."""
    if value is None:
        return ""
    if not np.isfinite(value):
        return "–"
    if value == 0 or 1e-4 <= abs(value) < 1e5:
        rounded = float(f"{value:.3g}")
        decimals = 0 if rounded == 0 else max(0, 2 - int(math.floor(math.log10(abs(rounded)))))
        text = f"{rounded:.{decimals}f}"
    else:
        text = f"{value:.2e}"
    return f"({text})" if parens else text


def format_table3(summary: Mapping, *, reference: Mapping | None = None, title: str | None = None) -> str:
    """Table 3 as text, in the seed's layout: a row of means, then a row of (std).

    With ``reference`` (e.g. :data:`SEED_TABLE3`, same structure as ``summary``), each
    column of ours is followed by the reference's value for the same entry and condition,
    headed "seed".
    """
    rows = _coefficient_rows(summary)
    width = 10
    # Columns per entry: ours per condition, each followed by the reference where it has one.
    blocks = []
    for entry, conds in summary.items():
        columns = []
        for cond in conds:
            columns.append((cond, summary[entry][cond], f"{cond or '(none)'}", f"n={conds[cond]['n']}"))
            if reference is not None and cond in reference.get(entry, {}):
                columns.append((cond, reference[entry][cond], "seed", f"n={reference[entry][cond]['n']}"))
        blocks.append((entry, columns))
    label_width = 5
    sep = " |"
    head = [" " * label_width, " " * label_width, " " * label_width]
    for entry, columns in blocks:
        span = width * len(columns)
        head[0] += sep + f"{f'entry {entry}':^{span}}"
        head[1] += sep + "".join(f"{c[2]:>{width}}" for c in columns)
        head[2] += sep + "".join(f"{c[3]:>{width}}" for c in columns)
    lines = [title] if title else []
    lines += [h.rstrip() for h in head]
    lines.append("-" * len(head[1]))
    for label, group, index in rows:
        for which, parens in (("mean", False), ("std", True)):
            line = f"{label if which == 'mean' else '':<{label_width}}"
            for _, columns in blocks:
                line += sep + "".join(f"{_num(_cell(c[1], group, index, which), parens=parens):>{width}}"
                                      for c in columns)
            lines.append(line.rstrip())
    return "\n".join(lines)


def format_table3_html(summary: Mapping, *, reference: Mapping | None = None, caption: str | None = None) -> str:
    """Table 3 as an HTML table: "mean (std)" per cell, reference columns beside ours."""
    rows = _coefficient_rows(summary)
    columns = [(entry, cond) for entry, conds in summary.items() for cond in conds]
    out = ['<table class="coef">']
    if caption:
        out.append(f"<caption>{html.escape(caption)}</caption>")
    head1, head2 = ["<th></th>"], ["<th></th>"]
    for entry in summary:
        span = sum(2 if reference is not None and c in reference.get(entry, {}) else 1 for c in summary[entry])
        head1.append(f'<th colspan="{span}">entry {entry}</th>')
        for cond in summary[entry]:
            head2.append(f"<th>{html.escape(cond or '(none)')} (n={summary[entry][cond]['n']})</th>")
            if reference is not None and cond in reference.get(entry, {}):
                head2.append(f'<th class="ref">seed {html.escape(cond)}</th>')
    out.append("<tr>" + "".join(head1) + "</tr>")
    out.append("<tr>" + "".join(head2) + "</tr>")
    for label, group, index in rows:
        cells = [f"<th>{label}</th>"]
        for entry, cond in columns:
            stats_list = [(summary[entry][cond], "")]
            if reference is not None and cond in reference.get(entry, {}):
                stats_list.append((reference[entry][cond], ' class="ref"'))
            for stats, cls in stats_list:
                mean = _cell(stats, group, index, "mean")
                std = _cell(stats, group, index, "std")
                text = "" if mean is None else f"{_num(mean)} {_num(std, parens=True)}"
                cells.append(f"<td{cls}>{text}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def format_table(header: Sequence[str], rows: Sequence[Sequence], *, title: str | None = None) -> str:
    """A plain text table; floats are printed with 4 significant digits, NaN/None as '–'."""
    def text(value):
        if value is None:
            return "–"
        if isinstance(value, (bool, np.bool_)):
            return "yes" if value else "NO"
        if isinstance(value, (float, np.floating)):
            return "–" if not np.isfinite(value) else f"{value:.4g}"
        return str(value)

    cells = [[text(v) for v in row] for row in rows]
    widths = [max([len(h)] + [len(r[k]) for r in cells]) for k, h in enumerate(header)]
    lines = [title] if title else []
    lines.append("  ".join(f"{h:>{w}}" if k else f"{h:<{w}}" for k, (h, w) in enumerate(zip(header, widths))))
    lines.append("  ".join("-" * w for w in widths))
    for row in cells:
        lines.append("  ".join(f"{c:>{w}}" if k else f"{c:<{w}}" for k, (c, w) in enumerate(zip(row, widths))))
    return "\n".join(lines)


def format_table_html(header: Sequence[str], rows: Sequence[Sequence], *, caption: str | None = None) -> str:
    """The same table as :func:`format_table`, as HTML."""
    def text(value):
        if value is None:
            return "–"
        if isinstance(value, (bool, np.bool_)):
            return "yes" if value else "<b>NO</b>"
        if isinstance(value, (float, np.floating)):
            return "–" if not np.isfinite(value) else f"{value:.4g}"
        return html.escape(str(value))

    out = ["<table>"]
    if caption:
        out.append(f"<caption>{html.escape(caption)}</caption>")
    out.append("<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in header) + "</tr>")
    for row in rows:
        out.append("<tr>" + "".join(f"<td>{text(v)}</td>" for v in row) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


# --------------------------------------------------------------------------- JSON and HTML


def to_jsonable(value):
    """Plain JSON types from NumPy scalars/arrays, tuples and dicts; NaN and inf become None."""
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, (complex, np.complexfloating)):
        return {"re": to_jsonable(value.real), "im": to_jsonable(value.imag)}
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "__array__"):  # a JAX array, say: its numbers, not its repr
        return to_jsonable(np.asarray(value))
    return str(value)


def write_json_atomic(path, document) -> Path:
    """Write ``document`` as JSON to a temporary file beside ``path``, then rename it.

    A reader never sees a half-written file: either the old one or the complete new one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(to_jsonable(document), indent=1, allow_nan=False)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as stream:
            stream.write(text + "\n")
            stream.flush()
            os.fsync(stream.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)  # mkstemp makes it private; a report file is read by others
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise
    return path


@dataclass
class Section:
    """One section of the HTML report: a heading, text, HTML tables and figures."""

    heading: str
    text: str = ""
    tables: list[str] = field(default_factory=list)
    figures: list[tuple[str, str]] = field(default_factory=list)  # (PNG file name in the report folder, caption)
    preformatted: str = ""


_STYLE = """
body { font-family: sans-serif; max-width: 1100px; margin: 2em auto; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; margin-top: 2em; }
figure { display: inline-block; margin: 0.5em; vertical-align: top; }
figure img { max-width: 520px; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; max-width: 520px; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
td.ref, th.ref { color: #777; background: #f7f7f7; }
caption { text-align: left; font-weight: bold; padding-bottom: 0.3em; }
pre { background: #f6f6f6; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
"""


FIGURE_LIST = ".pvid_figures"
"""The file, in a report's folder, naming the figures the report wrote: the next report into
the folder replaces those and leaves every other PNG alone."""


def figure_names(sections: Sequence[Section]) -> list[str]:
    """The figures (file names) that the sections show, each once, sorted."""
    return sorted({name for section in sections for name, _ in section.figures})


def write_html_report(directory, *, title: str, sections: Sequence[Section], results: Mapping,
                      intro: str = "") -> Path:
    """Write ``index.html``, ``results.json`` and :data:`FIGURE_LIST` into ``directory`` (PNGs
    already there).

    Every PNG in the folder is referenced from the page: figures named in no section
    are listed under "Other figures", so nothing written is hidden. ``results.json``
    is written atomically.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    referenced = figure_names(sections)
    missing = [name for name in referenced if not (directory / name).is_file()]
    if missing:
        raise FileNotFoundError(f"the report names figures that are not in {directory}: {', '.join(missing)}")
    (directory / FIGURE_LIST).write_text("".join(f"{name}\n" for name in referenced))
    extra = sorted(p.name for p in directory.glob("*.png") if p.name not in referenced)
    sections = list(sections)
    if extra:
        sections.append(Section("Other figures", figures=[(name, name) for name in extra]))

    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    if intro:
        parts.append(f"<p>{intro}</p>")
    parts.append("<ul>" + "".join(f'<li><a href="#s{k}">{html.escape(s.heading)}</a></li>'
                                  for k, s in enumerate(sections)) + "</ul>")
    for k, section in enumerate(sections):
        parts.append(f'<h2 id="s{k}">{html.escape(section.heading)}</h2>')
        if section.text:
            parts.append(f"<p>{section.text}</p>")
        if section.preformatted:
            parts.append(f"<pre>{html.escape(section.preformatted)}</pre>")
        parts.extend(section.tables)
        for name, caption in section.figures:
            src = html.escape(urllib.parse.quote(name), quote=True)  # '#' or '%' in a file name
            parts.append(f'<figure><a href="{src}"><img src="{src}" alt="{html.escape(caption, quote=True)}"></a>'
                         f"<figcaption>{html.escape(caption)}</figcaption></figure>")
    parts.append('<p><a href="results.json">results.json</a>: every number of this report.</p>')
    parts.append("</body></html>")
    (directory / "index.html").write_text("\n".join(parts), encoding="utf-8")
    write_json_atomic(directory / "results.json", results)
    return directory / "index.html"

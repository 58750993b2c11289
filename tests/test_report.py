"""Tests of pvid_jax.report: figures, tables, JSON and the HTML page, on plain arrays.

References: scipy.signal.bode (magnitude dB / phase deg of a rational H(s)), the analytic
crossover model, NumPy's mean/std, the seed's Table 3 (typed in, tests/seed_tables.py), and the PNG format's own header.
"""

import json
import math
import os
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from seed_tables import TABLE3

from pvid_jax import report


OMEGA = np.geomspace(0.1, 10.0, 120)


def seed_open_loop(omega, *, gain=2.0, tau=0.15):
    """The seed's simulated Yp Yc = 2 e^{-0.15 s}/(((s/10)^2 + 0.04 s + 1) s) (Eqs. 7-8)."""
    s = 1j * np.asarray(omega)
    return gain * np.exp(-tau * s) / (((s / 10) ** 2 + 0.04 * s + 1) * s)


def png_size(path):
    """(width, height) from the PNG signature and IHDR chunk, or raise."""
    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    assert data[-8:-4] == b"IEND", f"{path} is truncated"
    return width, height


def test_import_does_not_load_matplotlib():
    code = "import sys, pvid_jax, pvid_jax.report, pvid_jax.cli; print('matplotlib' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"


def test_magnitude_phase_matches_scipy_bode():
    # H(s) = 2 (s + 1)/((s/10)^2 + 0.04 s + 1)/s, without delay: scipy.signal.bode is the oracle.
    num = [2.0, 2.0]
    den = np.polymul([0.01, 0.04, 1.0], [1.0, 0.0])
    _, mag_ref, phase_ref = scipy.signal.bode((num, den), w=OMEGA)
    response = np.polyval(num, 1j * OMEGA) / np.polyval(den, 1j * OMEGA)
    magnitude_db, phase = report.magnitude_phase(response)
    np.testing.assert_allclose(magnitude_db, mag_ref, atol=1e-9)
    # scipy may report the phase on another 360-degree branch
    shift = 360.0 * np.round((phase_ref[0] - phase[0]) / 360.0)
    np.testing.assert_allclose(phase + shift, phase_ref, atol=1e-9)


def test_magnitude_phase_unwraps_delay_and_aligns_runs():
    # Phase of wc/(j w) e^{-j w tau} is -90 - w tau (180/pi) deg, past -180 without jumps.
    omega = np.geomspace(0.1, 20.0, 400)
    runs = np.stack([1.5 / (1j * omega) * np.exp(-1j * omega * tau) for tau in (0.2, 0.3)])
    _, phase = report.magnitude_phase(runs)
    expected = -90.0 - np.degrees(omega[None, :] * np.array([[0.2], [0.3]]))
    np.testing.assert_allclose(phase, expected, atol=1e-9)
    magnitude_db, _ = report.magnitude_phase(runs[0])
    np.testing.assert_allclose(magnitude_db, 20 * np.log10(1.5 / omega), atol=1e-12)
    # frequencies in any order (pvid fit --frequencies 9.1,0.5,...): unwrapped along ascending
    # frequency (9.1 rad/s came out +61.4 deg instead of -298.6 when unwrapped in the given order)
    sines = np.array([9.1, 0.5, 2.9, 1.3, 5.3])
    _, phase = report.magnitude_phase(2.0 / (1j * sines) * np.exp(-0.4j * sines), sines)
    np.testing.assert_allclose(phase, -90.0 - np.degrees(0.4 * sines), atol=1e-9)
    # Runs either side of the +/-180 deg cut are put on one branch before averaging.
    straddling = np.exp(-1j * np.radians([[179.0, 185.0], [181.0, 186.0]]))
    _, phase = report.magnitude_phase(straddling)
    np.testing.assert_allclose(phase, [[-179.0, -185.0], [-181.0, -186.0]], atol=1e-9)
    # An absent point (NaN) just before the cut: it was filled with phase 0 before unwrapping,
    # which put the later points a turn off (+175 for -185 deg).
    holed = np.exp(-1j * np.radians([170.0, 175.0, 185.0, 190.0]))
    holed[1] = np.nan
    _, phase = report.magnitude_phase(holed)
    np.testing.assert_allclose(phase, [-170.0, np.nan, -185.0, -190.0], atol=1e-9)


def _line(ax, label_start):
    for line in ax.get_lines():
        if line.get_label().startswith(label_start):
            return line
    raise AssertionError(f"no line labelled {label_start!r}; have {[l.get_label() for l in ax.get_lines()]}")


def test_bode_figure_draws_crossover_model_band_mean_and_points(tmp_path):
    rng = np.random.default_rng(3)
    gains = 2.0 * (1 + 0.1 * rng.standard_normal(12))
    band = np.stack([seed_open_loop(OMEGA, gain=g) for g in gains])
    omega_points = np.array([0.18, 0.79, 1.0, 1.49, 2.49, 3.23, 5.09, 7.0])
    points = np.stack([seed_open_loop(omega_points, gain=g) for g in gains])
    figure = report.bode_figure(
        title="entry 8, 3g",
        curves=[report.Curve("true Yp Yc", OMEGA, seed_open_loop(OMEGA))],
        bands=[report.Band("ARX entry 8", OMEGA, band)],
        points=[report.Points("Fourier", omega_points, points)],
        crossover_model={"wc": 1.8, "tau_e": 0.25},
        note="R² = 0.999",
    )
    ax_mag, ax_phase = figure.axes[:2]
    assert ax_mag.get_xscale() == "log"
    assert "dB" in ax_mag.get_ylabel() and "deg" in ax_phase.get_ylabel() and "rad/s" in ax_phase.get_xlabel()
    # The crossover model's magnitude is 0 dB at wc (invariant of wc/(j w)) and its phase is -90 - wc tau_e.
    model = _line(ax_mag, "crossover model")
    w, mag = model.get_data()
    assert np.interp(0.0, -mag, np.log(w)) == pytest.approx(math.log(1.8), abs=1e-3)
    w, phase = _line(ax_phase, "crossover model").get_data()
    np.testing.assert_allclose(phase, -90.0 - np.degrees(w * 0.25), atol=1e-9)
    # The band line is the mean over runs of 20 log10 |L| (NumPy as the reference).
    w, mean_db = _line(ax_mag, "ARX entry 8").get_data()
    np.testing.assert_allclose(mean_db, np.mean(20 * np.log10(np.abs(band)), axis=0), atol=1e-9)
    # Points: mean magnitude in dB, error bars = sample std across runs.
    container = [c for c in ax_mag.containers if c.get_label().startswith("Fourier")][0]
    x, y = container.lines[0].get_data()
    np.testing.assert_allclose(x, omega_points)
    np.testing.assert_allclose(y, np.mean(20 * np.log10(np.abs(points)), axis=0), atol=1e-9)
    segments = container.lines[2][0].get_segments()
    half_heights = np.array([(s[1, 1] - s[0, 1]) / 2 for s in segments])
    np.testing.assert_allclose(half_heights, np.std(20 * np.log10(np.abs(points)), axis=0, ddof=1), atol=1e-9)
    labels = [t.get_text() for t in ax_mag.get_legend().get_texts()]
    assert any("n=12" in t for t in labels)
    path = report.save_figure(figure, tmp_path / "bode.png")
    width, height = png_size(path)
    assert 500 <= width <= 2000 and 500 <= height <= 2000


def test_bode_figure_draws_only_the_frequency_range():
    # curves reaching past the range must not stretch the axes: the seed loop's phase falls
    # far below -400 deg at 30 rad/s, but the axis must end near its value at 10 rad/s
    omega = np.geomspace(0.02, 30.0, 400)
    figure = report.bode_figure(title="t", curves=[report.Curve("L", omega, seed_open_loop(omega))],
                                bands=[report.Band("B", omega, np.stack([seed_open_loop(omega, gain=g) for g in (1.8, 2.2)]))],
                                crossover_model={"wc": 2.0, "tau_e": 0.2, "source": "truth"}, omega_range=(0.1, 10.0))
    ax_mag, ax_phase = figure.axes[:2]
    for ax in (ax_mag, ax_phase):
        for line in ax.get_lines():
            x = np.atleast_1d(line.get_xdata())
            if x.size > 2:
                assert x.min() >= 0.1 * (1 - 1e-9) and x.max() <= 10.0 * (1 + 1e-9), line.get_label()
    _, _, phase_ref = scipy.signal.bode(([2.0], np.polymul([0.01, 0.04, 1.0], [1.0, 0.0])), w=np.geomspace(0.1, 10, 50))
    lowest = phase_ref[-1] - np.degrees(0.15 * 10.0)  # delay phase added to scipy's rational phase at 10 rad/s
    assert ax_phase.get_ylim()[0] == pytest.approx(lowest, abs=40)
    assert _line(ax_mag, "crossover model (truth)").get_label().endswith("ωc = 2.00 rad/s, τe = 0.200 s")


def test_bode_points_per_run_frequencies_are_averaged():
    omega_runs = np.array([[0.18, 0.80], [0.20, 0.78]])
    ratios = seed_open_loop(omega_runs)
    figure = report.bode_figure(title="t", points=[report.Points("Fourier", omega_runs, ratios)])
    container = figure.axes[0].containers[0]
    x, _ = container.lines[0].get_data()
    np.testing.assert_allclose(x, [0.19, 0.79])


def test_bode_points_average_each_sine_over_the_runs_that_have_it():
    # run 3 lacks the second sine (NaN): the other points still average all three runs
    omega = np.array([0.2, 0.8, 2.0])
    ratios = np.stack([seed_open_loop(omega, gain=g) for g in (1.5, 2.0, 2.5)])
    ratios[2, 1] = np.nan
    figure = report.bode_figure(title="t", points=[report.Points("Fourier", omega, ratios)])
    container = figure.axes[0].containers[0]
    _, y = container.lines[0].get_data()
    np.testing.assert_allclose(y, np.nanmean(20 * np.log10(np.abs(ratios)), axis=0), atol=1e-9)
    assert container.get_label() == "Fourier (mean ± std, n=2–3 per point)"


def test_time_history_figure_residual_is_measured_minus_predicted(tmp_path):
    t = np.arange(0, 20, 1 / 12)
    measured = np.sin(t)
    predicted = 0.9 * np.sin(t)
    figure = report.time_history_figure(t, measured, {"ARX": predicted}, title="run 1", ylabel="β (deg)")
    ax_out, ax_res = figure.axes[:2]
    _, residual = _line(ax_res, "ARX").get_data()
    np.testing.assert_allclose(residual, 0.1 * np.sin(t), atol=1e-12)
    rms = math.sqrt(np.mean((0.1 * np.sin(t)) ** 2))
    assert f"rms {rms:.3g}" in _line(ax_res, "ARX").get_label()
    assert ax_res.get_xlabel() == "time (s)" and ax_out.get_ylabel() == "β (deg)"
    width, height = png_size(report.save_figure(figure, tmp_path / "t.png"))
    assert width > 400 and height > 300


def test_crossover_strip_figure_counts_and_p():
    values = {"3g": np.array([1.7, 1.8, 1.9, np.nan]), "level": np.array([1.1, 1.2])}
    figure = report.crossover_strip_figure({"ARX entry 8": values}, p={"ARX entry 8": 0.0075})
    ax = figure.axes[0]
    assert "p = 0.0075" in ax.get_title()
    assert "1 runs without a crossover" in ax.get_title()
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    assert ticks == ["3g\nn=3", "level\nn=2"]
    # mean lines sit at the NumPy means of the finite values
    means = [l.get_ydata()[0] for l in ax.get_lines() if len(l.get_xdata()) == 2 and l.get_linestyle() == "-"
             and l.get_linewidth() > 2]
    np.testing.assert_allclose(sorted(means), [1.15, 1.8])


def test_embedded_seed_table3_equals_reference_file():
    raw = TABLE3
    for entry in (5, 8):
        for cond in ("3g", "level"):
            ref = raw[f"entry{entry}"][cond]
            ours = report.SEED_TABLE3[entry][cond]
            for key in ("a", "b"):
                assert ours["mean"][key] == ref[key]
                assert ours["std"][key] == ref["std"][key]
            assert ours["mean"]["B"] == ref["B"] and ours["std"]["B"] == ref["std"]["B"]


def test_table3_summary_matches_numpy_and_layout():
    rng = np.random.default_rng(0)
    conditions = ["3g"] * 5 + ["level"] * 3
    a = rng.normal(size=(8, 3))
    b = rng.normal(size=(8, 3))
    bias = rng.normal(size=8)
    summary = report.table3_summary({8: {"a": a, "b": b, "bias": bias}}, conditions)
    level = np.array(conditions) == "level"
    stats = summary[8]["level"]
    assert stats["n"] == 3
    np.testing.assert_allclose(stats["mean"]["a"], a[level].mean(0))
    np.testing.assert_allclose(stats["std"]["b"], b[level].std(0, ddof=1))
    assert stats["std"]["B"] == pytest.approx(bias[level].std(ddof=1))
    # a run whose fit did not converge, and one with NaN coefficients, are left out, not averaged
    # in (a rank-deficient run's b = 0 pulled the means down by a third)
    converged = np.ones(8, bool)
    converged[5] = False
    a_nan = a.copy()
    a_nan[6, 0] = np.nan
    kept = level & converged & (np.arange(8) != 6)
    partial = report.table3_summary({8: {"a": a_nan, "b": b, "bias": bias, "converged": converged}}, conditions)
    assert (partial[8]["level"]["n"], partial[8]["level"]["left_out"]) == (1, 2)
    np.testing.assert_allclose(partial[8]["level"]["mean"]["b"], b[kept].mean(0))
    text = report.format_table3(summary, reference={8: report.SEED_TABLE3[8]})
    lines = text.splitlines()
    # a row of means then a row of (std), as in the seed: a1 mean of 3g first, the seed's 1.28 beside it
    a1 = next(l for l in lines if l.startswith("a1"))
    cells = a1.split("|")[1].split()
    assert float(cells[0]) == pytest.approx(a[~level, 0].mean(), rel=5e-3, abs=5e-4)
    assert cells[1] == "1.28"
    std_row = lines[lines.index(a1) + 1].split("|")[1].split()
    assert std_row[1] == "(0.211)"


def test_format_table3_reprints_the_seed_table():
    text = report.format_table3(report.SEED_TABLE3)
    raw = TABLE3
    numbers = [float(x) for x in re.findall(r"-?\d+\.\d+", text)]
    expected = []
    for key, index in [("a", 0), ("a", 1), ("a", 2), ("b", 0), ("b", 1), ("b", 2), ("B", None)]:
        for stat in ("mean", "std"):
            for entry in (5, 8):
                for cond in ("3g", "level"):
                    ref = raw[f"entry{entry}"][cond]
                    values = ref[key] if stat == "mean" else ref["std"][key]
                    if index is None:
                        expected.append(values)
                    elif index < len(values):
                        expected.append(values[index])
    assert numbers == expected
    html_text = report.format_table3_html(report.SEED_TABLE3)
    assert "1.50 (0.221)" in html_text and "-0.422 (0.0794)" in html_text


def test_write_json_atomic_replaces_and_sanitises(tmp_path):
    path = tmp_path / "out" / "r.json"
    report.write_json_atomic(path, {"old": 1})
    report.write_json_atomic(path, {"x": np.float64(np.nan), "y": np.arange(3), "z": (np.float32(1.5), True)})
    assert json.loads(path.read_text()) == {"x": None, "y": [0, 1, 2], "z": [1.5, True]}
    assert sorted(p.name for p in path.parent.iterdir()) == ["r.json"]  # no temporary left behind
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # as open() would make it, not private


def test_write_html_report_references_every_png(tmp_path):
    import matplotlib.image

    figure = report.bode_figure(title="t", curves=[report.Curve("L", OMEGA, seed_open_loop(OMEGA))])
    report.save_figure(figure, tmp_path / "bode.png")
    figure = report.crossover_strip_figure({"3g": [1.7, 1.8], "level": [1.2, 1.3]}, p=0.01)
    report.save_figure(figure, tmp_path / "strip.png")
    sections = [report.Section("Bode", figures=[("bode.png", "open loop")], tables=["<table></table>"])]
    index = report.write_html_report(tmp_path, title="pvid", sections=sections, results={"wc": np.float64(1.8)})
    page = index.read_text()
    referenced = set(re.findall(r'<img src="([^"]+)"', page))
    assert referenced == {"bode.png", "strip.png"}  # the unnamed strip plot is listed, not hidden
    for name in referenced:
        width, height = png_size(tmp_path / name)
        image = matplotlib.image.imread(tmp_path / name)
        assert image.shape[:2] == (height, width) and 300 <= width <= 2500 and 300 <= height <= 2500
        assert image.std() > 0.01  # not blank
    assert json.loads((tmp_path / "results.json").read_text()) == {"wc": 1.8}
    # a '#' or '%' in a figure's name is URL-encoded in the links (it read as a fragment, or a bad escape)
    report.save_figure(figure, tmp_path / "run#1 100%.png")
    page = report.write_html_report(tmp_path, title="pvid", sections=[report.Section(
        "s", figures=[("run#1 100%.png", "odd name")])], results={}).read_text()
    assert 'src="run%231%20100%25.png"' in page
    # a JAX array's numbers in the JSON, not its repr
    import jax.numpy as jnp

    assert report.to_jsonable({"x": jnp.array([1.0, jnp.nan])}) == {"x": [1.0, None]}
    with pytest.raises(FileNotFoundError, match="missing.png"):
        report.write_html_report(tmp_path, title="x", sections=[report.Section("s", figures=[("missing.png", "")])],
                                 results={})

"""End-to-end tests of the ``pvid`` command, in subprocesses (the bad-input cases but one in this process).

References (none of them the library's own code): scipy.stats.ranksums and mannwhitneyu; the simulation
truth of pvid_jax.synthetic; an ARX least-squares fit and its w' crossover written here with
NumPy; the seed loop's analytic crossover; Fourier coefficients of the cphs2017 recordings
computed here with NumPy; an analytic crossover-model response; the PNG format's header.
"""

import contextlib
import io
import json
import os
import re
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.optimize
import scipy.stats

from pvid_jax import Runs, synthetic

# --------------------------------------------------------------------------- helpers


def pvid(*args, cwd=None, timeout=300):
    """Run ``python -m pvid_jax.cli ARGS``; returns the CompletedProcess (text)."""
    env = {k: v for k, v in os.environ.items() if k != "PVID_DEBUG"}
    return subprocess.run([sys.executable, "-m", "pvid_jax.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=timeout)


def write_runs(folder: Path, runs, *, manifest=True) -> Path:
    """One CSV per run (time, e, beta, forcing) and a manifest runs.csv (file,condition)."""
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(runs.n_runs):
        n = int(runs.lengths[i])
        data = np.column_stack([np.arange(n) * runs.dt, runs.input[i, :n], runs.output[i, :n], runs.forcing[i, :n]])
        np.savetxt(folder / f"{runs.names[i]}.csv", data, delimiter=",", header="time,e,beta,forcing",
                   comments="", fmt="%.12g")
    if manifest:
        lines = ["file,condition"] + [f"{n}.csv,{c}" for n, c in zip(runs.names, runs.conditions)]
        (folder / "runs.csv").write_text("\n".join(lines) + "\n")
    return folder


def png_size(path):
    """(width, height) from the PNG signature and IHDR chunk; asserts the file is complete."""
    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    assert data[-8:-4] == b"IEND", f"{path} is truncated"
    return struct.unpack(">II", data[16:24])


def check_report_folder(folder: Path):
    """index.html shows every PNG of the folder, and each is a real, non-blank image of sensible size."""
    import matplotlib.image

    page = (folder / "index.html").read_text(encoding="utf-8")
    shown = set(re.findall(r'<img src="([^"]+)"', page))
    pngs = {p.name for p in folder.glob("*.png")}
    assert pngs and shown == pngs
    for name in pngs:
        width, height = png_size(folder / name)
        assert 400 <= width <= 2500 and 300 <= height <= 2500, (name, width, height)
        image = matplotlib.image.imread(folder / name)
        assert image.shape[:2] == (height, width)
        assert image.std() > 0.01, f"{name} is blank"
    assert 'href="results.json"' in page
    return json.loads((folder / "results.json").read_text())


def arx_least_squares(u, y, n_a, n_b):
    """y_n = sum a_i y_{n-i} + sum b_i u_{n-i} + B by NumPy least squares -> (a, b, B)."""
    lag, n = max(n_a, n_b), len(y)
    columns = [y[lag - i:n - i] for i in range(1, n_a + 1)] + [u[lag - i:n - i] for i in range(1, n_b + 1)]
    x = np.column_stack(columns + [np.ones(n - lag)])
    theta = np.linalg.lstsq(x, y[lag:], rcond=None)[0]
    return theta[:n_a], theta[n_a:n_a + n_b], theta[-1]


def first_crossover(response, low=1e-2, high=1e2):
    """Lowest frequency (rad/s) where |L(j w)| crosses 1: a log grid, then brentq."""
    grid = np.geomspace(low, high, 20000)
    log_gain = lambda w: np.log(np.abs(response(np.atleast_1d(w))))
    values = log_gain(grid)
    k = np.flatnonzero(np.sign(values[:-1]) != np.sign(values[1:]))[0]
    return scipy.optimize.brentq(lambda w: log_gain(w)[0], grid[k], grid[k + 1], xtol=1e-12)


def arx_w_prime(a, b, dt):
    """G(z) = sum b_i z^-i / (1 - sum a_i z^-i) read at w' = j nu (z = (1 + j nu T/2)/(1 - j nu T/2))."""
    def response(nu):
        zi = (1 - 1j * nu * dt / 2) / (1 + 1j * nu * dt / 2)  # 1/z
        num = sum(bi * zi ** (i + 1) for i, bi in enumerate(b))
        return num / (1 - sum(ai * zi ** (i + 1) for i, ai in enumerate(a)))
    return response


def fourier_ratio(x, y, t, omega):
    """DFT ratio Y/X at omega (rad/s) over the samples given (whole periods)."""
    basis = np.exp(-1j * np.outer(omega, t))
    return (basis @ y) / (basis @ x)


# --------------------------------------------------------------------------- pvid reproduce


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "report"
    start = time.perf_counter()
    result = pvid("reproduce", "--out", out)
    return result, out, time.perf_counter() - start


def test_reproduce_writes_figures_and_report(reproduced):
    result, out, elapsed = reproduced
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    # progress lines on stderr, one per stage; the output-error fit is opt-in (--oe)
    for stage in range(1, 7):
        assert f"stage {stage}/6" in result.stderr
    assert "output-error fit skipped (pvid reproduce --oe runs it" in result.stderr
    assert elapsed < 120, f"pvid reproduce took {elapsed:.0f} s"  # about 15 s on 2 cores
    names = {p.name for p in out.glob("*.png")}
    expected = {"fig07_simulated_entry5_none.png", "fig08_simulated_entry8_none.png",
                "fig09_simulated_entry5_white.png", "fig10_simulated_entry8_white.png",
                "fig11_arx_5_3g.png", "fig12_arx_8_3g.png", "fig13_arx_5_level.png", "fig14_arx_8_level.png",
                "crossover_by_condition.png"}
    assert expected <= names
    assert any(n.startswith("time_") for n in names)
    results = check_report_folder(out)
    assert f"wrote {len(names)} figures, index.html and results.json" in result.stdout
    assert set(results) >= {"table3", "crossover", "fourier", "simulated", "runs"}


def test_reproduce_simulated_loop_matches_analytic_crossover(reproduced):
    result, out, _ = reproduced
    # the seed's Yp Yc = 2 e^{-0.15 s}/(((s/10)^2 + 0.04 s + 1) s) (Eqs. 7-8)
    loop = lambda w: 2 * np.exp(-0.15j * w) / (((1j * w / 10) ** 2 + 0.04j * w + 1) * 1j * w)
    wc = first_crossover(loop)
    simulated = json.loads((out / "results.json").read_text())["simulated"]
    assert simulated["none"]["truth"]["wc"] == pytest.approx(wc, rel=1e-6)
    for entry in (5, 8):  # noise-free ARX read through w' recovers the crossover (the seed's Figs. 7-8)
        assert simulated["none"][f"entry{entry}"]["wc"] == pytest.approx(wc, rel=0.015)
        assert simulated["none"][f"entry{entry}"]["r2"] > 0.999  # the seed: R^2 = 0.999
    # the Fourier coefficients equal the true loop at the sines (issue 2: 0.05 dB, 0.5 deg)
    assert simulated["none"]["fourier_max_error_db"] < 0.05 and simulated["none"]["fourier_max_error_deg"] < 0.5
    assert re.search(r"entry 8\s+no noise\s+1\s+2\.0\d+\s+2\.083", result.stdout)


@pytest.fixture(scope="module")
def campaign_truth():
    return synthetic.campaign(seed=0)  # the data pvid reproduce analyses (seed 0)


def test_reproduce_crossover_and_wilcoxon_against_independent_references(reproduced, campaign_truth):
    result, out, _ = reproduced
    runs = campaign_truth
    results = json.loads((out / "results.json").read_text())
    labels = np.array(runs.conditions)
    truth = np.array([t["wc"] for t in runs.truth])
    ours = np.array(results["crossover"]["arx:8"]["wc"], float)
    # per run: ARX entry 8 refitted here with NumPy and read through w' by hand
    independent = []
    for i in range(runs.n_runs):
        n = int(runs.lengths[i])
        a, b, _ = arx_least_squares(runs.input[i, :n], runs.output[i, :n], 3, 3)
        independent.append(first_crossover(arx_w_prime(a, b, runs.dt)))
    np.testing.assert_allclose(ours, independent, rtol=1e-5)

    # printed means and p against NumPy and scipy on the per-run values
    line = re.search(r"ARX entry 8 \(w′\): mean wc ([\d.]+) \(3g\) vs ([\d.]+) \(level\) rad/s, "
                     r"Wilcoxon rank-sum p = ([\d.e+-]+)", result.stdout)
    assert line, result.stdout
    mean_3g, mean_level, p_printed = map(float, line.groups())
    assert mean_3g == pytest.approx(ours[labels == "3g"].mean(), abs=5e-4)
    assert mean_level == pytest.approx(ours[labels == "level"].mean(), abs=5e-4)
    p = scipy.stats.ranksums(ours[labels == "3g"], ours[labels == "level"]).pvalue
    assert results["crossover"]["arx:8"]["comparison"]["p"] == pytest.approx(p, rel=1e-9)
    assert p_printed == pytest.approx(p, rel=0.05)  # printed to 2 digits
    # the report says why the truth's own p is so small: no true crossover of one condition
    # falls among the other's, and scipy's p for that
    assert truth[labels == "3g"].min() > truth[labels == "level"].max()
    truth_p = scipy.stats.ranksums(truth[labels == "3g"], truth[labels == "level"]).pvalue
    page = re.sub(r"\s+", " ", (out / "index.html").read_text())
    assert f"do not overlap between the conditions, so the truth itself separates them with p = {truth_p:.2g}" in page
    # against the simulation truth: ARX least squares is biased by remnant and gusts
    # (measured: +12 % for 3g, 0 % for level), so 15 %; the conditions differ as in truth
    assert mean_3g == pytest.approx(truth[labels == "3g"].mean(), rel=0.15)
    assert mean_level == pytest.approx(truth[labels == "level"].mean(), rel=0.15)
    assert p < 0.01 and scipy.stats.ranksums(truth[labels == "3g"], truth[labels == "level"]).pvalue < 0.01
    true_means = results["crossover"]["truth"]["per_condition"]
    assert true_means["3g"]["wc_mean"] == pytest.approx(truth[labels == "3g"].mean(), rel=1e-9)
    true_tau_e = np.array([t["tau_e"] for t in runs.truth])  # beside the fits' tau_e, which noise biases
    for key in ("tau_e", "phase_margin_deg"):
        expected = np.mean([t[key] for t, c in zip(runs.truth, labels) if c == "level"])
        assert true_means["level"][f"{key}_mean"] == pytest.approx(expected, rel=1e-9)
    assert re.search(rf"3g\s+33\s+{truth[labels == '3g'].mean():.4g}\s+{true_tau_e[labels == '3g'].mean():.4g}\s",
                     result.stdout)


def test_reproduce_table3_and_fourier_frequencies(reproduced, campaign_truth):
    result, out, _ = reproduced
    runs = campaign_truth
    results = json.loads((out / "results.json").read_text())
    labels = np.array(runs.conditions)
    for entry, order in ((5, 2), (8, 3)):
        fits = [arx_least_squares(runs.input[i], runs.output[i], order, order) for i in range(runs.n_runs)]
        for condition in ("3g", "level"):
            rows = [f for f, c in zip(fits, labels) if c == condition]
            table = results["table3"][str(entry)][condition]
            assert table["n"] == len(rows)
            np.testing.assert_allclose(table["mean"]["a"], np.mean([f[0] for f in rows], axis=0), rtol=1e-6)
            np.testing.assert_allclose(table["std"]["b"], np.std([f[1] for f in rows], axis=0, ddof=1), rtol=1e-5)
            assert table["mean"]["B"] == pytest.approx(np.mean([f[2] for f in rows]), rel=1e-5, abs=1e-9)
    assert "Table 3: least-squares identification" in result.stdout
    assert re.search(r"^a1\s+\|\s+\S+\s+1\.50\s", result.stdout, re.M)  # the seed's 1.50 printed beside ours
    # the Fourier points sit at the forcing's true (drifting, rms 3 %) frequencies
    # (all eight, as the seed found in its flight records; before 2026-12-21 the five strongest)
    found = np.array(results["fourier"]["frequencies_rad_s"], float)
    np.testing.assert_allclose(found, synthetic.FLIGHT_FREQUENCIES, rtol=0.03)


# --------------------------------------------------------------------------- pvid fit on simulated CSV files


@pytest.fixture(scope="module")
def clean_campaign():
    # remnant and gusts off: ARX then recovers the true crossover (with them it is biased, up to 40 % per run)
    return synthetic.campaign(n_3g=3, n_level=3, remnant=False, gusts=False)


@pytest.fixture(scope="module")
def campaign_folder(tmp_path_factory, clean_campaign):
    return write_runs(tmp_path_factory.mktemp("fit") / "runs", clean_campaign)


def test_a_forcing_without_sines_gives_no_fourier_points_and_says_so(clean_campaign, tmp_path):
    # a random disturbance channel given as the forcing: no sine stands out in it (before, the
    # empty detection crashed with "need at least one array to concatenate")
    runs = clean_campaign.select([0, 1])
    noise = np.random.default_rng(2).standard_normal(runs.forcing.shape)
    runs = Runs(input=runs.input, output=runs.output, dt=runs.dt, forcing=noise, names=runs.names,
                conditions=runs.conditions)
    folder = write_runs(tmp_path / "noise", runs)
    result = pvid_in_process("fit", folder, "--input", "e", "--output", "beta", "--forcing", "forcing",
                             "--model", "arx:8", "--json", tmp_path / "fit.json")
    assert result.returncode == 0, result.stderr
    assert "no sine stands out in the forcing 'forcing'" in result.stderr
    assert "fourier" not in json.loads((tmp_path / "fit.json").read_text())


def test_fit_json_document_and_report(campaign_folder, clean_campaign, tmp_path):
    runs = clean_campaign
    json_path, report_dir = tmp_path / "out" / "fit.json", tmp_path / "report"
    result = pvid("fit", campaign_folder, "--input", "e", "--output", "beta", "--forcing", "forcing",
                  "--model", "arx:8", "--json", json_path, "--report", report_dir)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""  # a short batch prints no progress
    document = json.loads(json_path.read_text())
    assert set(document) >= {"runs", "conditions", "comparison", "settings", "version", "skipped"}
    assert [r["file"] for r in document["runs"]] == [f"{n}.csv" for n in runs.names]
    assert [r["condition"] for r in document["runs"]] == list(runs.conditions)
    truth = np.array([t["wc"] for t in runs.truth])
    for record, true_wc in zip(document["runs"], truth):
        assert set(record) >= {"file", "condition", "converged", "params", "stderr", "tau", "wc",
                               "phase_margin_deg", "tau_e", "vaf", "r2", "whiteness_p", "independence_p"}
        assert 0.0 <= record["whiteness_p"] <= 1.0 and 0.0 <= record["independence_p"] <= 1.0
        assert record["converged"] is True
        assert list(record["params"]) == ["a1", "a2", "a3", "b1", "b2", "b3", "B"] == list(record["stderr"])
        assert record["tau"] is None  # ARX has no delay
        assert record["crossover_in_band"] is None and record["delay_identifiable"] is None  # ARX
        assert record["wc"] == pytest.approx(true_wc, rel=0.02)  # measured: within 0.9 %
        assert 99.9 < record["vaf"] <= 100 and 0.999 < record["r2"] <= 1
    # coefficients against a NumPy least-squares fit of the same file
    data = np.loadtxt(campaign_folder / "3g_01.csv", delimiter=",", skiprows=1)
    a, b, bias = arx_least_squares(data[:, 1], data[:, 2], 3, 3)
    params = document["runs"][0]["params"]
    np.testing.assert_allclose([params[k] for k in ("a1", "a2", "a3", "b1", "b2", "b3")], [*a, *b], rtol=1e-6)
    # its BIC from the NumPy residuals: -2 log L + k log n, the Gaussian likelihood at the ML variance
    u, y = data[:, 1], data[:, 2]
    residual = y[3:] - sum(a[i] * y[2 - i:-1 - i] + b[i] * u[2 - i:-1 - i] for i in range(3)) - bias
    rows = residual.size
    bic = rows * (np.log(2 * np.pi * np.mean(residual ** 2)) + 1) + 7 * np.log(rows)
    assert document["runs"][0]["bic"] == pytest.approx(bic, rel=1e-6)
    from pvid_jax._uncertainty import input_independence  # its law is tested in test_noise.py

    errors = np.r_[np.zeros(3), residual]
    independence = input_independence(errors, u, np.arange(u.size) >= 3, lags=20, fitted=3)
    assert document["runs"][0]["independence_p"] == pytest.approx(independence, rel=1e-6, abs=1e-12)
    wc = np.array([r["wc"] for r in document["runs"]])
    labels = np.array(runs.conditions)
    for condition, stats in document["conditions"].items():
        assert stats["n"] == 3
        assert stats["wc_mean"] == pytest.approx(wc[labels == condition].mean(), rel=1e-12)
        assert stats["wc_std"] == pytest.approx(wc[labels == condition].std(ddof=1), rel=1e-12)
        assert "tau_e_mean" in stats
    reference = scipy.stats.ranksums(wc[labels == "3g"], wc[labels == "level"])
    comparison = document["comparison"]
    assert comparison["test"] == "wilcoxon-rank-sum" and comparison["conditions"] == ["3g", "level"]
    assert comparison["statistic"] == pytest.approx(reference.statistic, rel=1e-12)
    # 3 runs against 3: the exact p (the normal approximation's is below any the ranks allow)
    exact = scipy.stats.mannwhitneyu(wc[labels == "3g"], wc[labels == "level"], method="exact")
    assert comparison["method"] == "exact" and comparison["p"] == pytest.approx(exact.pvalue, rel=1e-12)
    settings = document["settings"]
    assert settings["model"] == "arx:8" and settings["input"] == "e" and settings["forcing"] == "forcing"
    assert settings["dt_s"] == pytest.approx(runs.dt, rel=1e-9)
    assert isinstance(document["version"], str) and document["version"]
    # the terminal summary: a row per run, the means, the test
    for name in runs.names:
        assert re.search(rf"^{name}\.csv\s+(3g|level)\s+yes\s", result.stdout, re.M)
    assert f"p = {exact.pvalue:.3g} (exact)" in result.stdout
    check_report_folder(report_dir)
    names = {p.name for p in report_dir.glob("*.png")}
    assert {"bode_arx_8_3g.png", "bode_arx_8_level.png", "crossover_by_condition.png"} <= names
    assert sum(n.startswith("time_") for n in names) == runs.n_runs


def test_fit_input_offset_recovers_an_analytic_trim(tmp_path):
    # y = wc/s e^{-tau s}(e + u0): the offset's ramp, in the JSON as the last parameter. Without
    # the offset, on tests/analytic.py's runs (wc 3, u0 0.25): wc 2.74-3.41, VAF 0.20-0.30.
    dt, n, wc, tau, u0 = 0.05, 800, 2.0, 0.25, -0.4
    t = np.arange(n) * dt
    omega = np.array([0.35, 0.9, 1.7, 2.9, 4.6])
    phase = np.random.default_rng(2).uniform(0, 2 * np.pi, omega.size)
    e = np.sin(np.outer(t, omega) + phase) @ (1 / omega)
    y = -wc * np.cos(np.outer(t - tau, omega) + phase) @ (1 / omega**2) + wc * u0 * (t - tau)
    np.savetxt(tmp_path / "a.csv", np.column_stack([t, e, y]), delimiter=",", header="time,e,y", comments="",
               fmt="%.12g")
    json_path = tmp_path / "oe.json"
    result = pvid_in_process("fit", tmp_path / "a.csv", "--input", "e", "--output", "y", "--model", "crossover",
                             "--starts", "2", "--noise-model", "none", "--input-offset", "--json", json_path,
                             "--time-histories", "0")
    assert result.returncode == 0, result.stderr
    document = json.loads(json_path.read_text())
    record = document["runs"][0]
    assert document["settings"]["input_offset"] is True
    assert record["params"]["input_offset"] == pytest.approx(u0, rel=1e-4)
    assert 0 < record["stderr"]["input_offset"] < 1e-4  # noise-free: the fit's rounding
    header, _, row = result.stdout.splitlines()[1:4]
    assert header.split()[-2:] == ["u0", "s.e."] and float(row.split()[-2]) == pytest.approx(u0, rel=1e-3)
    assert record["params"]["wc"] == pytest.approx(wc, rel=1e-4)
    assert record["tau"] == pytest.approx(tau, abs=1e-4)


def test_fit_output_error_crossover_model_recovers_analytic_truth(tmp_path):
    # y = wc/s e^{-tau s} e exactly: e a sum of sines, y its delayed, scaled integral
    dt, n = 0.05, 1200
    t = np.arange(n) * dt
    omega = np.array([0.35, 0.9, 1.7, 2.9, 4.6])
    truth = {"a.csv": (1.5, 0.2), "b.csv": (2.5, 0.3)}
    rng = np.random.default_rng(1)
    for name, (wc, tau) in truth.items():
        phase = rng.uniform(0, 2 * np.pi, omega.size)
        e = np.sin(np.outer(t, omega) + phase) @ (1 / omega)
        y = -wc * np.cos(np.outer(t - tau, omega) + phase) @ (1 / omega**2) + 0.1
        np.savetxt(tmp_path / name, np.column_stack([t, e, y]), delimiter=",", header="time,e,y", comments="",
                   fmt="%.12g")
    json_path = tmp_path / "oe.json"
    given = ",".join(f"{w / (2 * np.pi):.12g}" for w in omega) + "hz"  # the sines, in Hz
    result = pvid("fit", tmp_path / "a.csv", tmp_path / "b.csv", "--input", "e", "--output", "y",
                  "--model", "crossover", "--starts", "2", "--json", json_path, "--report", tmp_path / "report",
                  "--time-histories", "1", "--frequencies", given)
    assert result.returncode == 0, result.stderr
    # the Fourier points at the given sines are wc/(j w) e^{-j w tau}, and so is the fit
    fourier = json.loads(json_path.read_text())["fourier"]
    assert fourier["source"] == "given"
    for k, (wc, tau) in enumerate(truth.values()):
        np.testing.assert_allclose(fourier["frequencies_rad_s"][k], omega, rtol=1e-11)
        np.testing.assert_allclose(fourier["magnitude_db"][k], 20 * np.log10(wc / omega), atol=1e-6)
        np.testing.assert_allclose(fourier["phase_deg"][k], -90 - np.degrees(omega * tau), atol=1e-5)
    assert "Fourier points at 5 frequencies (given)" in result.stdout
    # the first run's time history, measured against the fit's simulated output, and the report says so
    assert sorted(p.name for p in (tmp_path / "report").glob("time_*.png")) == ["time_001_a.png"]
    assert "The first 1 of 2 runs" in (tmp_path / "report" / "index.html").read_text()
    document = json.loads(json_path.read_text())
    for record in document["runs"]:
        wc, tau = truth[record["file"]]
        assert record["converged"] is True
        assert record["params"]["wc"] == pytest.approx(wc, rel=0.01)
        assert record["tau"] == pytest.approx(tau, abs=0.01)
        # invariants of wc/s e^{-tau s}: |L| = 1 at wc, PM = 90 deg - wc tau, tau_e = tau
        assert record["wc"] == pytest.approx(record["params"]["wc"], rel=1e-6)
        assert record["phase_margin_deg"] == pytest.approx(90 - np.degrees(record["wc"] * record["tau"]), abs=1e-3)
        assert record["tau_e"] == pytest.approx(record["tau"], rel=1e-4)
        assert record["crossover_in_band"] is True and record["wc"] < np.pi / dt  # below the Nyquist frequency
        assert record["delay_identifiable"] is True  # 0.2 and 0.3 s in exact data
        assert 99.0 < record["vaf"] <= 100.0  # percent, as for ARX
        assert record["fourier_misfit_db"] < 0.01 and record["fourier_misfit_deg"] < 0.05  # measured 3e-6, 2e-4
    assert document["settings"]["starts"] == 2 and document["settings"]["model"] == "crossover"
    assert document["settings"]["noise_model"] == "arma:1,1"  # fit_oe's default, recorded
    # the library's information criterion, as fit_oe gives it for the same files and options
    from pvid_jax import fit_oe, load_runs

    fit = fit_oe(load_runs([tmp_path / "a.csv", tmp_path / "b.csv"], input="e", output="y"), model="crossover",
                 starts=2)
    np.testing.assert_allclose([r["bic"] for r in document["runs"]], fit.bic, rtol=1e-9)
    np.testing.assert_allclose([r["independence_p"] for r in document["runs"]], fit.independence_p, rtol=1e-6)


# --------------------------------------------------------------------------- bad input


def _bad_files(folder: Path, runs):
    """One bad CSV per case, made from the first clean run; returns {case: file}."""
    n = int(runs.lengths[0])
    clean = np.column_stack([np.arange(n) * runs.dt, runs.input[0, :n], runs.output[0, :n], runs.forcing[0, :n]])
    folder.mkdir(parents=True, exist_ok=True)

    def save(name, data):
        np.savetxt(folder / name, data, delimiter=",", header="time,e,beta,forcing", comments="", fmt="%.12g")
        return folder / name

    x = clean.copy(); x[100, 2] = np.nan
    files = {"nan": save("nan.csv", x)}
    x = clean.copy(); x[200, 1] = np.inf
    files["inf"] = save("inf.csv", x)
    files["gap"] = save("gap.csv", np.delete(clean, 300, axis=0))
    files["short"] = save("short.csv", clean[:16])
    x = clean.copy(); x[:, 1] = 0.25
    files["constant"] = save("constant.csv", x)
    x = clean.copy(); x[:, 0] = np.round(x[:, 0], 3)  # a spreadsheet re-save
    files["rounded"] = save("rounded.csv", x)
    files["clean"] = save("clean.csv", clean)
    return files


BAD_CASES = {
    "missing file": (["{dir}/nope.csv", "--input", "e", "--output", "beta", "--model", "arx:8"],
                     "pvid fit: error: {dir}/nope.csv: file or folder not found; check the path"),
    "unknown column": (["{clean}", "--input", "err", "--output", "beta", "--model", "arx:8"],
                       "pvid fit: error: clean.csv: no column 'err' (input 'err'); available columns: time, e, beta, "
                       "forcing. input, output and forcing are each a column name or a difference 'a - b' of two; "
                       "check the spelling, or name the columns with --columns"),
    "NaN": (["{nan}", "--input", "e", "--output", "beta", "--model", "arx:8"],
            "pvid fit: error: nan.csv: column 'beta' (output 'beta') is NaN at sample 100 (line 102) "
            "(1 non-finite sample(s) in all); remove or fill the bad samples"),
    "inf": (["{inf}", "--input", "e", "--output", "beta", "--model", "arx:8"],
            "pvid fit: error: inf.csv: column 'e' (input 'e') is inf at sample 200 (line 202) "
            "(1 non-finite sample(s) in all); remove or fill the bad samples"),
    "non-uniform time": (["{gap}", "--input", "e", "--output", "beta", "--model", "arx:8"],
                         "pvid fit: error: gap.csv: column 'time' (time) is not uniform: the step to sample 300 "
                         "(line 302) is 0.166666667 s, 99.8 % from the mean step 0.0834147135 s (allowed 0.1 %); "
                         "resample the run to a uniform time or fill the gap."),
    "too short for the model": (["{short}", "--input", "e", "--output", "beta", "--model", "arx:8"],
                                "pvid fit: error: short.csv: columns 'e' (input) and 'beta' (output) have 16 "
                                "samples; the model arx:8 needs at least 17. Give longer runs or a smaller model"),
    "constant input": (["{constant}", "--input", "e", "--output", "beta", "--model", "arx:8"],
                       "pvid fit: error: constant.csv: input 'e' is constant (every sample = 0.25); there is "
                       "nothing to identify: choose a column that varies"),
    "zero plant denominator": (["{clean}", "--input", "e", "--output", "beta", "--model", "arx:8",
                                "--plant-num", "1", "--plant-den", "0,0"],
                               "pvid fit: error: --plant-den '0,0': the plant denominator is zero; give its "
                               "coefficients in descending powers of s, e.g. --plant-den 1,0 for 1/s"),
    "unknown model": (["{clean}", "--input", "e", "--output", "beta", "--model", "arx:9"],
                      "pvid fit: error: --model 'arx:9' is unknown; choose one of: arx:1, arx:2, arx:3, arx:4, "
                      "arx:5, arx:6, arx:7, arx:8, crossover, crossover-nm, precision, precision-k/s, table1:1, "
                      "table1:2, table1:3, table1:4, table1:5, table1:6, table1:7, table1:8"),
    "unknown noise model": (["{clean}", "--input", "e", "--output", "beta", "--model", "crossover",
                             "--noise-model", "arma:x"],
                            "pvid fit: error: --noise-model 'arma:x' is unknown; give arma:P,Q or ar:P (whole "
                            "numbers, not both 0, e.g. arma:1,1), or none for plain output error"),
    "window past a run's end": (["{clean}", "--input", "e", "--output", "beta", "--model", "arx:8",
                                 "--window", "10:100"],
                                "pvid fit: error: run 'clean.csv' has 1026 samples (85.5 s), but the window 10-100 s "
                                "needs 1200; nothing is cut short: give a stop within every run, or none (to each "
                                "run's end)"),
    "window without a colon": (["{clean}", "--input", "e", "--output", "beta", "--model", "arx:8", "--window", "5"],
                               "pvid fit: error: --window '5': give START:STOP in seconds from each run's first "
                               "sample, 0 <= START < STOP (e.g. 5:45), or START: for each run's end"),
    "frequency above Nyquist": (["{clean}", "--input", "e", "--output", "beta", "--model", "arx:8",
                                 "--frequencies", "0.5,40"],
                                "pvid fit: error: run 'clean.csv': frequency 40 rad/s must be positive and below "
                                "the Nyquist frequency 37.6991 rad/s"),
    "frequencies not numbers": (["{clean}", "--input", "e", "--output", "beta", "--model", "arx:8",
                                 "--frequencies", "0.5,x"],
                                "pvid fit: error: --frequencies '0.5,x': give the forcing's sine frequencies as "
                                "positive numbers separated by commas, in rad/s (e.g. 0.5,1.2,3.1) or in Hz with a "
                                "final 'hz' (e.g. 0.1,0.15,0.25hz)"),
    "input offset with ARX": (["{clean}", "--input", "e", "--output", "beta", "--model", "arx:8", "--input-offset"],
                              "pvid fit: error: --input-offset applies to the output-error models; arx:8's constant "
                              "term is one already"),
    "input offset without an integrator": (["{clean}", "--input", "e", "--output", "beta", "--model", "precision",
                                            "--input-offset"],
                                           "pvid fit: error: --input-offset: an input offset is not estimated for "
                                           "model 'precision', which has no integrator: a constant offset settles to "
                                           "a constant there, which the output bias already absorbs"),
    "rounded time": (["{rounded}", "--input", "e", "--output", "beta", "--model", "arx:8"],
                     "pvid fit: error: rounded.csv: column 'time' (time) is not uniform: the step to sample 194 "
                     "(line 196) is 0.084 s, 0.8 % from the mean step 0.0833336585 s (allowed 0.1 %); resample "
                     "the run to a uniform time or fill the gap. The time values look rounded to 3 decimal(s) "
                     "(e.g. by a spreadsheet re-save); re-export them with more digits, or pass --dt (the true "
                     "sample time in s) to check the time column against k*dt within that rounding"),
}


def pvid_in_process(*args):
    """``pvid_jax.cli.main(ARGS)`` in this process, as a CompletedProcess (text)."""
    from pvid_jax import cli

    out, err = io.StringIO(), io.StringIO()
    debug = os.environ.pop("PVID_DEBUG", None)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = cli.main([str(a) for a in args])
            except SystemExit as exit_:  # argparse's usage errors
                code = exit_.code
    finally:
        if debug is not None:
            os.environ["PVID_DEBUG"] = debug
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


@pytest.fixture(scope="module")
def bad_results(tmp_path_factory, clean_campaign):
    """Every bad case: {case: (result, folder)}. One runs the ``pvid`` process, so that its exit
    status and streams are checked end to end; the others call its entry point in this process
    (a new process each costs seconds of imports)."""
    folder = tmp_path_factory.mktemp("bad")
    files = {k: str(v) for k, v in _bad_files(folder, clean_campaign).items()}
    argv = {case: [a.format(dir=folder, **files) for a in args] for case, (args, _) in BAD_CASES.items()}
    argv["rounded time, --dt given"] = argv["rounded time"] + ["--dt", repr(clean_campaign.dt)]
    results = {case: (pvid if case == "missing file" else pvid_in_process)("fit", *args) for case, args in argv.items()}
    return results, folder


@pytest.mark.parametrize("case", list(BAD_CASES))
def test_fit_bad_input_gives_one_clear_line(bad_results, case):
    results, folder = bad_results
    result = results[case]
    expected = BAD_CASES[case][1].format(dir=folder)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert result.stderr.splitlines() == [expected]
    assert result.stdout == ""


def test_fit_rounded_time_is_accepted_with_dt(bad_results):
    result = bad_results[0]["rounded time, --dt given"]
    assert result.returncode == 0, result.stderr
    assert re.search(r"^rounded\.csv\s+yes\s", result.stdout, re.M)


def test_fit_skip_bad_lists_every_skipped_file(campaign_folder, tmp_path):
    folder = tmp_path / "mixed"
    folder.mkdir()
    for name in ("3g_01.csv", "3g_02.csv", "level_01.csv", "level_02.csv"):
        (folder / name).write_bytes((campaign_folder / name).read_bytes())
    text = (campaign_folder / "3g_03.csv").read_text().splitlines()
    text[50] = text[50].split(",")[0] + ",nan,0,0"
    (folder / "3g_03.csv").write_text("\n".join(text) + "\n")
    (folder / "level_03.csv").write_text("\n".join((campaign_folder / "level_03.csv").read_text().splitlines()[:10]))
    (folder / "runs.csv").write_text("file,condition\n" + "".join(
        f"{n}_0{k}.csv,{n}\n" for n in ("3g", "level") for k in (1, 2, 3)))
    json_path = tmp_path / "mixed.json"
    result = pvid("fit", folder, "--input", "e", "--output", "beta", "--model", "arx:8", "--skip-bad",
                  "--json", json_path)
    assert result.returncode == 0, result.stderr
    lines = result.stderr.splitlines()
    assert lines == [
        "pvid fit: skipped 3g_03.csv: column 'e' (input 'e') is NaN at sample 49 (line 51) (1 non-finite sample(s) "
        "in all); remove or fill the bad samples",
        "pvid fit: skipped level_03.csv: has 9 samples; at least 16 are needed. Use a longer run",
        "pvid fit: 2 file(s) skipped (--skip-bad); 4 run(s) fitted",
    ]
    document = json.loads(json_path.read_text())
    assert [s["file"] for s in document["skipped"]] == ["3g_03.csv", "level_03.csv"]
    assert [r["file"] for r in document["runs"]] == ["3g_01.csv", "3g_02.csv", "level_01.csv", "level_02.csv"]
    # without --skip-bad the same folder stops with one line naming the first bad file and counting the rest
    result = pvid("fit", folder, "--input", "e", "--output", "beta", "--model", "arx:8")
    assert result.returncode == 2 and len(result.stderr.splitlines()) == 1
    assert result.stderr.startswith("pvid fit: error: 3g_03.csv: column 'e' (input 'e') is NaN")
    assert "(and 1 more bad file(s): level_03.csv; --skip-bad skips bad files and lists them)" in result.stderr


# --------------------------------------------------------------------------- real recordings (cphs2017)

FO_PRIMES = np.array([2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31])
SO_PRIMES = np.array([2, 3, 5, 7, 11, 13, 17])


def _fourier_crossover(x, plant, primes):
    """Crossover of Yp Yc from the Fourier ratio U/E at the excited sines over t = 5..45 s (README)."""
    t, e, u = x[:, 0], x[:, 2] - x[:, 5], x[:, 3]
    keep = (t >= 5 - 1e-9) & (t < 45 - 1e-9)
    omega = 2 * np.pi * 0.05 * primes
    log_gain = np.log(np.abs(fourier_ratio(e[keep], u[keep], t[keep], omega) * plant(1j * omega)))
    k = np.flatnonzero((log_gain[:-1] > 0) & (log_gain[1:] <= 0))[0]
    fraction = log_gain[k] / (log_gain[k] - log_gain[k + 1])
    return float(np.exp(np.log(omega[k]) + fraction * np.log(omega[k + 1] / omega[k])))


def test_the_summary_names_the_runs_whose_delay_is_not_identifiable():
    # the cphs2017 so trials fit tau at 1e-259 to 0.1 s, with tau_e consistent at 0.65-0.81 s; the
    # table alone read as if those delays were measured
    from types import SimpleNamespace

    from pvid_jax import cli

    n = 13
    identifiable = np.ones(n, bool)
    identifiable[[1, 2, 4, 5, 6, 7, 8, 9, 10, 11, 12]] = False  # 11 flagged: 10 named, 1 counted
    summary = cli.FitSummary(
        model="precision", method="oe", param_names=["tau"], params=np.ones((n, 1)), stderr=np.zeros((n, 1)),
        converged=np.ones(n, bool), tau=np.zeros(n), wc=np.full(n, 2.0), phase_margin_deg=np.full(n, 40.0),
        tau_e=np.full(n, 0.3), vaf=np.full(n, 80.0), r2=np.full(n, 0.8), whiteness_p=np.full(n, 0.5),
        independence_p=np.full(n, 0.5), omega=np.ones(1), response=np.ones((n, 1)), prediction=np.zeros((n, 4)),
        prediction_label="", in_band=np.ones(n, bool), delay_identifiable=identifiable)
    runs = SimpleNamespace(conditions=("",) * n, names=tuple(f"r{i}" for i in range(n)), n_runs=n, dt=0.1)
    statistics = cli.condition_statistics(summary, runs.conditions)
    text = cli._fit_summary_text(summary, runs, statistics, None)
    assert "tau is not identifiable on 11 of 13 run(s)" in text
    assert text.endswith(": r1, r2, r4, r5, r6, r7, r8, r9, r10, r11 and 1 more")
    summary.delay_identifiable = np.ones(n, bool)
    assert "not identifiable" not in cli._fit_summary_text(summary, runs, statistics, None)
    summary.delay_identifiable = None  # ARX: no delay
    assert "not identifiable" not in cli._fit_summary_text(summary, runs, statistics, None)


@pytest.mark.parametrize("kind", ["fo", "so"])
def test_fit_real_recordings(cphs_dir, tmp_path, kind):
    files = sorted(cphs_dir.glob(f"dp/*_{kind}_*p2a1_*.csv")) + sorted(cphs_dir.glob(f"ef/*_{kind}_*p2a1_*.csv"))
    assert len(files) == 4
    columns = "time,realtime,ref,inp,dis,q" + (",dq" if kind == "so" else "")
    plant_den = "1,0" if kind == "fo" else "1,1,0"
    json_path = tmp_path / "real.json"
    result = pvid("fit", *files, "--input", "ref - q", "--output", "inp", "--columns", columns,
                  "--plant-num", "1", "--plant-den", plant_den, "--model", "arx:8", "--json", json_path)
    assert result.returncode == 0, result.stderr
    document = json.loads(json_path.read_text())
    assert [r["file"] for r in document["runs"]] == [f"{f.parent.name}/{f.name}" for f in files]
    assert document["settings"]["plant"] == {"num": [1.0], "den": [float(v) for v in plant_den.split(",")]}
    plant = (lambda s: 1 / s) if kind == "fo" else (lambda s: 1 / (s * (s + 1)))
    for record, path in zip(document["runs"], files):
        data = np.loadtxt(path, delimiter=",", comments="#")
        assert record["converged"] is True and record["samples"] == len(data)  # every row, none dropped
        assert 1.0 < record["wc"] < 8.0 and 0 < record["phase_margin_deg"] < 90
        # the non-parametric reference of the README: measured within 12 %
        reference = _fourier_crossover(data, plant, FO_PRIMES if kind == "fo" else SO_PRIMES)
        assert record["wc"] == pytest.approx(reference, rel=0.2)
    # the README's non-parametric reference from the command itself: the two steady periods
    # (--window) and the excited sines (--frequencies, Hz); the points are U/E times the plant
    primes = FO_PRIMES if kind == "fo" else SO_PRIMES
    result = pvid("fit", *files, "--input", "ref - q", "--output", "inp", "--columns", columns, "--plant-num", "1",
                  "--plant-den", plant_den, "--model", "arx:8", "--json", json_path, "--window", "5:45",
                  "--frequencies", ",".join(f"{0.05 * p:.2f}" for p in primes) + "hz")
    assert result.returncode == 0, result.stderr
    document = json.loads(json_path.read_text())
    omega = 2 * np.pi * 0.05 * primes
    from pvid_jax import fit_arx, load_runs

    steady_runs = load_runs(files, input="ref - q", output="inp", columns=columns).between(5, 45)
    fitted = fit_arx(steady_runs, entry=8).frequency_response(omega) * plant(1j * omega)  # w' reading
    for k, (record, path) in enumerate(zip(document["runs"], files)):
        data = np.loadtxt(path, delimiter=",", comments="#")
        t, e, u = data[:, 0], data[:, 2] - data[:, 5], data[:, 3]
        steady = (t >= 5 - 1e-9) & (t < 45 - 1e-9)
        assert record["samples"] == steady.sum() == 2400
        ratio = np.fft.rfft(u[steady])[2 * primes] / np.fft.rfft(e[steady])[2 * primes] * plant(1j * omega)
        points = 10 ** (np.array(document["fourier"]["magnitude_db"][k]) / 20) * np.exp(
            1j * np.radians(document["fourier"]["phase_deg"][k]))
        np.testing.assert_allclose(points, ratio, rtol=1e-9)
        difference = fitted[k] / ratio
        assert record["fourier_misfit_db"] == pytest.approx(np.median(np.abs(20 * np.log10(np.abs(difference)))))
        assert record["fourier_misfit_deg"] == pytest.approx(np.median(np.abs(np.degrees(np.angle(difference)))))
        if kind == "fo":  # ARX entry 8 follows the fo points (measured 0.46-1.74 dB, 2.3-8.9 deg), not the so ones
            assert record["fourier_misfit_db"] < 3.0 and record["fourier_misfit_deg"] < 20.0


def test_fit_real_so_file_without_columns_names_the_fix(cphs_dir):
    path = sorted(cphs_dir.glob("dp/*_so_*.csv"))[0]
    result = pvid("fit", path, "--input", "ref - q", "--output", "inp", "--model", "arx:8")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.splitlines() == [
        f"pvid fit: error: {path.name}: the header (line 11: '# time,realtime,ref,inp,dis,state...') has 6 names but "
        "the rows have 7 values (line 12) (the header's last name 'state...' seems to stand for 2 columns); columns "
        "are never shifted or dropped: pass --columns with 7 names, e.g. --columns "
        "time,realtime,ref,inp,dis,state1,state2"]


def test_coefficients_with_an_empty_field_are_refused():
    from pvid_jax.cli import UsageError, parse_coefficients

    np.testing.assert_array_equal(parse_coefficients(" 1, 0.5 ;2", "--plant-den"), [1.0, 0.5, 2.0])
    with pytest.raises(UsageError, match="--plant-den '1,,0'"):
        parse_coefficients("1,,0", "--plant-den")  # not silently 1,0


def test_statistics_leave_out_crossovers_above_the_nyquist_frequency():
    # run 2's loop crosses over above pi/dt (in_band False): not in the means, nor in the test
    from pvid_jax.cli import FitSummary, compare_crossover, condition_statistics

    wc = np.array([2.0, 2.4, 44.0, 1.5, 1.7, 1.6])
    conditions = ("3g",) * 3 + ("level",) * 3
    n = wc.size
    summary = FitSummary(
        model="precision-k/s", method="oe", param_names=["tau"], params=np.zeros((n, 1)), stderr=np.zeros((n, 1)),
        converged=np.ones(n, bool), tau=np.full(n, 0.2), wc=wc, phase_margin_deg=np.full(n, 40.0),
        tau_e=np.full(n, 0.3), vaf=np.full(n, 90.0), r2=np.full(n, 0.9), whiteness_p=np.full(n, 0.5),
        independence_p=np.full(n, 0.5), omega=np.ones(1), response=np.ones((n, 1)), prediction=np.zeros((n, 4)), prediction_label="",
        in_band=wc < np.pi * 12)
    statistics = condition_statistics(summary, conditions)
    assert statistics["3g"]["wc_mean"] == pytest.approx(2.2) and statistics["3g"]["n_without_crossover"] == 1
    assert statistics["3g"]["wc_std"] == pytest.approx(np.std([2.0, 2.4], ddof=1))
    assert statistics["level"]["wc_mean"] == pytest.approx(1.6) and statistics["level"]["n_without_crossover"] == 0
    comparison = compare_crossover(summary, conditions)
    reference = scipy.stats.ranksums([2.0, 2.4], [1.5, 1.7, 1.6])
    assert comparison["n"] == [2, 3] and comparison["dropped"] == 1
    assert comparison["statistic"] == pytest.approx(reference.statistic)
    # a condition left with no determined crossover: no test, and the reason
    summary.in_band = np.array([True, True, True, False, False, False])
    comparison = compare_crossover(summary, conditions)
    assert comparison["p"] is None and comparison["n"] == [3, 0] and "no finite values" in comparison["reason"]


def test_skip_bad_skips_a_run_that_lacks_the_window(campaign_folder, tmp_path):
    folder = tmp_path / "window"
    folder.mkdir()
    for name in ("3g_01.csv", "level_01.csv"):
        (folder / name).write_bytes((campaign_folder / name).read_bytes())
    lines = (campaign_folder / "3g_02.csv").read_text().splitlines()
    (folder / "3g_02.csv").write_text("\n".join(lines[:301]) + "\n")  # 300 samples, 25 s
    json_path = tmp_path / "window.json"
    args = ["fit", folder, "--input", "e", "--output", "beta", "--model", "arx:8", "--window", "0:30"]
    result = pvid_in_process(*args, "--skip-bad", "--json", json_path)
    assert result.returncode == 0, result.stderr
    assert result.stderr.splitlines()[0] == ("pvid fit: skipped 3g_02.csv: run '3g_02.csv' has 300 samples (25 s), but "
                                             "the window 0-30 s needs 360; nothing is cut short: give a stop within "
                                             "every run, or none (to each run's end)")
    document = json.loads(json_path.read_text())
    assert [r["file"] for r in document["runs"]] == ["3g_01.csv", "level_01.csv"]
    assert [r["samples"] for r in document["runs"]] == [360, 360] and document["skipped"][0]["file"] == "3g_02.csv"
    result = pvid_in_process(*args)  # without --skip-bad: the one line, exit 2 (it stopped the batch either way)
    assert result.returncode == 2 and result.stderr.startswith("pvid fit: error: run '3g_02.csv' has 300 samples")


def test_statistics_leave_out_runs_that_did_not_converge():
    # runs 1 and 4 did not converge: not in the means (of every quantity), nor in the test
    from pvid_jax.cli import FitSummary, compare_crossover, condition_statistics

    wc = np.array([2.0, 9.0, 2.4, 1.5, 7.0, 1.7])
    conditions = ("3g",) * 3 + ("level",) * 3
    n = wc.size
    converged = np.array([True, False, True, True, False, True])
    summary = FitSummary(
        model="precision-k/s", method="oe", param_names=["tau"], params=np.zeros((n, 1)), stderr=np.zeros((n, 1)),
        converged=converged, tau=np.arange(n) * 0.1, wc=wc, phase_margin_deg=np.full(n, 40.0),
        tau_e=np.full(n, 0.3), vaf=np.arange(n) * 10.0, r2=np.full(n, 0.9), whiteness_p=np.full(n, 0.5),
        independence_p=np.full(n, 0.5), omega=np.ones(1), response=np.ones((n, 1)), prediction=np.zeros((n, 4)),
        prediction_label="", in_band=np.ones(n, bool))
    statistics = condition_statistics(summary, conditions)
    assert statistics["3g"]["wc_mean"] == pytest.approx(2.2) and statistics["level"]["wc_mean"] == pytest.approx(1.6)
    assert statistics["3g"]["tau_mean"] == pytest.approx(0.1) and statistics["level"]["vaf_mean"] == pytest.approx(40.0)
    assert statistics["3g"]["n_not_converged"] == 1 and statistics["3g"]["n_without_crossover"] == 0
    comparison = compare_crossover(summary, conditions)
    # fully separated 2 against 2: the exact p is 2 of the C(4, 2) = 6 arrangements
    assert comparison["n"] == [2, 2] and comparison["p"] == pytest.approx(2 / 6)


def test_the_report_and_summary_leave_out_runs_that_did_not_converge(tmp_path, monkeypatch, empty_figures):
    # the report's Bode band of a condition averaged its unconverged run's response too (a band
    # 18 dB off in a review's case), its caption counted it, and the summary's Fourier line took
    # the median misfit over every run; the summary named no count of runs left out, no reason
    from types import SimpleNamespace

    from pvid_jax import cli, report

    conditions = ("3g",) * 3 + ("level",) * 3
    n = len(conditions)
    converged = np.array([True, False, True, True, True, False])
    summary = cli.FitSummary(
        model="arx:8", method="arx", param_names=["k"], params=np.zeros((n, 1)), stderr=np.zeros((n, 1)),
        converged=converged, tau=np.zeros(n), wc=np.full(n, 2.0), phase_margin_deg=np.full(n, 40.0),
        tau_e=np.full(n, 0.3), vaf=np.full(n, 90.0), r2=np.where(converged, 0.9, 0.1), whiteness_p=np.full(n, 0.5),
        independence_p=np.full(n, 0.5), omega=np.array([1.0, 2.0]), response=np.where(converged, 1.0, 100.0)[:, None]
        * np.ones(2), prediction=np.zeros((n, 4)), prediction_label="", in_band=np.ones(n, bool),
        messages=["", "the regression is rank deficient", "", "", "", "the solve gave NaN"])
    drawn = []
    monkeypatch.setattr(report, "bode_figure", lambda **keywords: drawn.append(keywords))
    runs = SimpleNamespace(conditions=conditions, names=tuple(f"r{i}" for i in range(n)), n_runs=n, dt=0.1)
    written = cli.condition_bode_figures(tmp_path, [summary], runs, points=None, crossover_from=summary,
                                         prefix="bode", title="loop")
    for figure in drawn:  # only the converged runs' responses (1.0), and their R² (0.9)
        np.testing.assert_array_equal(figure["bands"][0].responses, np.ones((2, 2)))
        assert "mean R² = 0.9000" in figure["note"]
    assert [caption.split(": ")[1] for _, caption in written] == [
        "bands are mean ± std over 2 runs (1 that did not converge left out); the dotted line is the crossover model "
        "with the mean ωc and τe of ARX entry 8 (w′)"] * 2
    text = cli._fit_summary_text(summary, runs, cli.condition_statistics(summary, conditions), None)
    assert "r1 did not converge: the regression is rank deficient" in text and "r5 did not converge: the solve" in text
    assert re.search(r"^3g\s+3\s+1\s+0\s+2", text, re.M)  # n, not converged, no crossover, wc mean
    points = SimpleNamespace(omega=np.ones((n, 3)))
    misfit = (np.array([1.0, 50.0, 2.0, 3.0, 4.0, 60.0]), np.array([1.0, 50.0, 2.0, 3.0, 4.0, 60.0]))
    line = cli._fourier_summary_line(points, misfit, "given", converged)
    assert "the median over the 4 runs that converged of each run's median |difference|: 2.50 dB, 2.5 deg" in line


def test_the_summary_names_the_runs_with_a_negative_vaf():
    # a converged fit of the wrong structure (a review's case: "crossover" with a plant 1/s, VAF
    # -268 %) was reported like a good one; a VAF below 0 is worse than the output's mean
    from types import SimpleNamespace

    from pvid_jax import cli

    n = 4
    vaf = np.array([85.0, -268.0, 0.0, -0.5])
    summary = cli.FitSummary(
        model="crossover", method="oe", param_names=["wc"], params=np.ones((n, 1)), stderr=np.zeros((n, 1)),
        converged=np.ones(n, bool), tau=np.zeros(n), wc=np.full(n, 2.0), phase_margin_deg=np.full(n, 40.0),
        tau_e=np.full(n, 0.3), vaf=vaf, r2=np.full(n, 0.9), whiteness_p=np.full(n, 0.5),
        independence_p=np.full(n, 0.5), omega=np.ones(1), response=np.ones((n, 1)), prediction=np.zeros((n, 4)),
        prediction_label="", in_band=np.ones(n, bool))
    runs = SimpleNamespace(conditions=("",) * n, names=tuple(f"r{i}" for i in range(n)), n_runs=n, dt=0.1)
    text = cli._fit_summary_text(summary, runs, cli.condition_statistics(summary, runs.conditions), None)
    assert "2 run(s) have a negative VAF" in text and text.endswith(": r1 (-268.0 %), r3 (-0.5 %)")
    summary.vaf = np.abs(vaf)
    assert "negative VAF" not in cli._fit_summary_text(summary, runs, cli.condition_statistics(summary, runs.conditions),
                                                       None)


def test_a_windows_time_histories_are_drawn_at_the_windows_times(campaign_folder, tmp_path, monkeypatch,
                                                                 empty_figures):
    # pvid fit --window 5:45 drew its time histories from 0 s: every event 5 s early. The
    # campaign's files hold time = k/12 s; the window's first sample is k = 61 (5.0833 s)
    from pvid_jax import report

    times = []
    monkeypatch.setattr(report, "time_history_figure", lambda t, *a, **k: times.append(t))
    folder = tmp_path / "one"
    folder.mkdir()
    (folder / "3g_01.csv").write_bytes((campaign_folder / "3g_01.csv").read_bytes())
    result = pvid_in_process("fit", folder, "--input", "e", "--output", "beta", "--model", "arx:8",
                             "--window", "5.01:45", "--report", tmp_path / "report")
    assert result.returncode == 0, result.stderr
    np.testing.assert_allclose(times[0], (61 + np.arange(479)) / 12.0)  # samples 61 .. 539 (t < 45 s)


@pytest.fixture
def empty_figures(monkeypatch):
    """Figures written as empty files: half of a reproduce's time is PNG encoding, and the tests
    that use this read only its results (the figures are checked by test_reproduce_writes_figures_and_report)."""
    def save(figure, path):
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"")
        return path

    monkeypatch.setattr("pvid_jax.report.save_figure", save)


def test_reproduce_flags_output_error_fits_that_did_not_converge(tmp_path, monkeypatch, capsys, empty_figures):
    # --oe once exited 0 with every OE fit unconverged, its means and Wilcoxon p in the report
    from pvid_jax import cli

    def unconverged(runs, **kwargs):  # the ARX summary, its run 0 marked not converged
        summary = cli.fit_arx_summary(runs, entry=8)
        summary.converged = summary.converged.copy()
        summary.converged[0] = False
        return summary

    monkeypatch.setattr(cli, "fit_oe_summary", unconverged)
    assert cli.main(["reproduce", "--out", str(tmp_path / "report"), "--oe", "--quiet"]) == 1
    captured = capsys.readouterr()
    assert "1 output-error fit(s) (--oe) did not converge" in captured.err
    results = json.loads((tmp_path / "report" / "results.json").read_text())
    assert results["oe_unconverged"] == [results["runs"][0]["name"]]


def test_a_report_replaces_its_own_figures_only_and_bad_output_paths_stop_before_the_fit(tmp_path, campaign_folder):
    from pvid_jax import cli

    report_dir = tmp_path / "report"
    report_dir.mkdir()
    (report_dir / "my_plot.png").write_bytes(b"a figure of the user's")
    (report_dir / "time_999_old.png").write_bytes(b"an earlier report's")
    args = [str(campaign_folder), "--input", "e", "--output", "beta", "--model", "arx:8", "--time-histories", "0"]
    result = pvid_in_process("fit", *args, "--report", report_dir)
    assert result.returncode == 0, result.stderr
    assert (report_dir / "my_plot.png").read_bytes() == b"a figure of the user's"  # used to be deleted
    assert not (report_dir / "time_999_old.png").exists()
    assert "my_plot.png" in (report_dir / "index.html").read_text()  # listed, not hidden
    # once a report has named its figures, only those are replaced: a user's PNG named like a
    # report's (bode_*.png) was deleted too
    result = pvid_in_process("fit", *args[:-1], "1", "--report", report_dir)
    assert result.returncode == 0, result.stderr
    earlier = sorted(p.name for p in report_dir.glob("time_*.png"))
    assert len(earlier) == 1
    (report_dir / "bode_mine.png").write_bytes(b"the user's Bode plot")
    result = pvid_in_process("fit", *args, "--report", report_dir)
    assert result.returncode == 0, result.stderr
    assert (report_dir / "bode_mine.png").read_bytes() == b"the user's Bode plot"
    assert not (report_dir / earlier[0]).exists()  # the earlier report's time history, not written again
    assert "bode_mine.png" in (report_dir / "index.html").read_text()
    for option, target, expected in (
            ("--json", report_dir, f"pvid fit: error: --json {report_dir}: is a folder"),
            ("--report", report_dir / "my_plot.png", f"pvid fit: error: --report {report_dir / 'my_plot.png'}: is a "
                                                    "file, not a folder")):
        result = pvid_in_process("fit", *args, option, target)
        assert result.returncode == 2 and result.stderr.startswith(expected) and result.stdout == ""
    assert cli.main(["reproduce", "--out", str(report_dir / "my_plot.png"), "--quiet"]) == 2
    if Path("/proc").is_dir():  # as root it passes the access test, yet takes no file: that failed after the fit
        result = pvid_in_process("fit", *args, "--json", "/proc/fit.json")
        assert result.returncode == 2 and result.stderr.startswith("pvid fit: error: --json /proc/fit.json: cannot "
                                                                   "be written") and result.stdout == ""


def test_reproduce_with_a_failing_output_error_fit_writes_the_rest_and_fails(tmp_path, monkeypatch, capsys,
                                                                           empty_figures):
    from pvid_jax import cli

    def broken(*args, **kwargs):
        raise RuntimeError("simulated failure")

    monkeypatch.setattr(cli, "fit_oe_summary", broken)
    assert cli.main(["reproduce", "--out", str(tmp_path / "report"), "--oe", "--quiet"]) == 1
    assert "the output-error fit (--oe) failed" in capsys.readouterr().err
    results = json.loads((tmp_path / "report" / "results.json").read_text())
    assert results["oe_error"] == "RuntimeError: simulated failure" and "table3" in results


def test_time_histories_option_takes_a_count_or_all():
    from pvid_jax.cli import build_parser

    parse = lambda value: build_parser().parse_args(["fit", "x.csv", "--input", "e", "--output", "y",
                                                     "--time-histories", value]).time_histories
    assert parse("all") is None and parse("0") == 0 and parse("250") == 250
    with pytest.raises(SystemExit) as excinfo:
        with contextlib.redirect_stderr(io.StringIO()):
            parse("-3")
    assert excinfo.value.code == 2

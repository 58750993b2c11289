"""fit_oe on runs from a simulator written apart from pvid_jax.synthetic (tests/independent.py).

Reference: that simulator's truth, computed from the continuous transfer functions, and ARX
entry 8 on the same runs (issue 3, target 3, on data this library did not generate).
"""

import numpy as np
import pytest

import independent
from pvid_jax import fit_arx, fit_oe

CROSSOVERS = [3.2] * 4 + [2.4] * 4  # rad/s: two conditions of four runs


@pytest.fixture(scope="module")
def runs():
    return independent.campaign(seed=0, crossovers=CROSSOVERS, noise=0.3)


def _truth(runs, name):
    return np.array([t[name] for t in runs.truth])


@pytest.mark.parametrize("closed_loop", [False, True])
def test_precision_loop_from_an_independent_simulator(runs, closed_loop):
    # Measured (seed 0): default crossover |error| median 1.09 %, max 2.60 %, mean -0.05 +- 0.54 %
    # (s.e.), phase margin median 0.57 deg; closed loop 1.68 %, 2.85 %, +0.86 +- 0.66 %, 0.95 deg;
    # ARX entry 8 7.53 % median, 90th percentile 14.5 %. On 43 such runs (33 + 10, seed 0): 0.96 %,
    # p90 3.01 %, 0.78 deg; closed loop 0.94 %, 2.99 %, 0.61 deg; ARX entry 8 7.60 %, 15.3 %.
    fit = fit_oe(runs, model="precision-k/s", closed_loop=closed_loop)
    assert np.all(fit.converged)
    crossover = fit.crossover()
    error = 100.0 * (crossover["wc"] / _truth(runs, "wc") - 1.0)
    arx_error = np.abs(100.0 * (fit_arx(runs, entry=8).crossover()["wc"] / _truth(runs, "wc") - 1.0))
    assert np.median(np.abs(error)) <= 2.5 and np.max(np.abs(error)) <= 5.0
    assert abs(error.mean()) < 2.5 * error.std(ddof=1) / np.sqrt(error.size)
    assert np.median(np.abs(error)) <= np.median(arx_error)
    assert np.percentile(np.abs(error), 90) <= np.percentile(arx_error, 90)
    pm_error = crossover["phase_margin_deg"] - _truth(runs, "phase_margin_deg")
    assert np.median(np.abs(pm_error)) <= 3.0
    assert np.median(np.abs(fit.tau - _truth(runs, "tau"))) <= 0.05

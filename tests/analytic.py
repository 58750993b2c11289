"""Runs written analytically (no simulation), shared by the estimator's tests."""

import numpy as np

from pvid_jax.runs import stack_runs

DT = 1.0 / 12.0


def crossover_runs(wc, tau, seeds, n_samples=600, input_offset=0.0):
    """y = wc/s e^{-tau s} (u + input_offset), written analytically for u a sum of sines (no
    simulation); the offset, there before the record too, adds the ramp wc·offset·(t - tau)."""
    t = np.arange(n_samples) * DT
    signals, truth = [], []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        omega = np.array([0.3, 0.8, 1.7, 3.1, 5.3])
        amplitude, phase = rng.uniform(0.5, 1.0, omega.size), rng.uniform(0, 2 * np.pi, omega.size)
        u = np.sum(amplitude[:, None] * np.sin(omega[:, None] * t + phase[:, None]), axis=0)
        y = wc * np.sum((-amplitude / omega)[:, None] * np.cos(omega[:, None] * (t - tau) + phase[:, None]), axis=0)
        y = y + wc * input_offset * (t - tau)
        signals.append({"input": u, "output": y + 0.3})  # an offset: the x0 / bias fit absorbs it
        truth.append({"wc": wc, "tau": tau})
    return stack_runs(signals, dt=DT, names=[f"r{s}" for s in seeds], conditions=["a"] * len(seeds), truth=truth)

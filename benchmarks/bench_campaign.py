"""The seed-sized job against its scipy peer, in one process, on the same data.

Job: the 43-run synthetic campaign (1026 samples per run at 1/12 s), model "precision-k/s",
the default cubic hold, ARX start, 8 delay starts. Peer: a per-run loop of
scipy.optimize.least_squares with the model simulated by scipy.signal.lsim on the delayed,
cubic-interpolated input, from the same 8 starts, with the initial state and an output bias as
extra parameters.

    python benchmarks/bench_campaign.py [--peer-runs N] [--peer-substeps K] [--clean] [--devices N]

--peer-runs N fits the peer on the first N runs only and scales its time to all runs (all 43
take hours: 5-20 minutes a run on 2 cores). --peer-substeps K: the peer's lsim grid has K
points per sample (default 4; 1 is the sample grid, faster and less accurate: lsim holds its
input linear between grid points, so the cubic-interpolated delayed input is followed only on
a finer grid). --devices N exposes the CPU as N JAX host devices (XLA_FLAGS, set before JAX
starts) and shards pvid_jax's runs over them (fit_oe(devices=N)); the peer stays one process.
pvid_jax's steady state is the median of --repeats calls. Ends with one JSON line (NaN written
as null), with the machine and the versions.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

from _machine import describe, machine


def _host_devices(argv) -> None:
    """--devices N, read before JAX starts: XLA fixes the number of CPU devices then."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--devices", type=int, default=1)
    n = pre.parse_known_args(argv)[0].devices
    if n > 1:
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={n}"


if __name__ == "__main__":
    _host_devices(sys.argv[1:])

import jax  # after XLA_FLAGS
import numpy as np
from scipy import interpolate, optimize, signal

from pvid_jax import oe, synthetic
from pvid_jax.models import get_model

DT = synthetic.DT


def _peer_tf(p):
    wn2 = p["wn"] ** 2
    num = p["Kp"] * wn2 * np.array([p["TL"], 1.0])
    den = np.polymul(np.polymul([p["TI"], 1.0], [1.0, 2 * p["zeta"] * p["wn"], wn2]), [1.0, 0.0])
    return num, den


NAMES = ("Kp", "TL", "TI", "wn", "zeta", "tau")


def _peer_fit_run(u, y, starts, burn_in, substeps):
    """Best of the starts for one run: (params dict, cost)."""
    t = np.arange(u.size) * DT
    spline = interpolate.CubicSpline(t, u)
    fine = np.arange((u.size - 1) * substeps + 1) * DT / substeps
    used = slice(burn_in, None)

    def simulate(theta):
        p = dict(zip(NAMES, theta[:6]))
        system = signal.StateSpace(*signal.tf2ss(*_peer_tf(p)))
        delayed = spline(np.clip(fine - p["tau"], 0.0, t[-1]))
        x0 = theta[6:10]
        _, out, _ = signal.lsim(system, delayed, fine, X0=x0)
        return out[::substeps] + theta[10]

    def residual(theta):
        return (simulate(theta) - y)[used]

    lower = np.r_[np.full(6, 1e-4), np.full(5, -np.inf)]
    best = (None, np.inf)
    for start in starts:
        theta0 = np.r_[[start[n] for n in NAMES], np.zeros(4), np.mean(y)]
        theta0[:6] = np.maximum(theta0[:6], 2e-4)
        try:
            sol = optimize.least_squares(residual, theta0, bounds=(lower, np.inf), x_scale="jac")
        except (ValueError, np.linalg.LinAlgError):
            continue
        if sol.cost < best[1]:
            best = (dict(zip(NAMES, sol.x[:6])), sol.cost)
    return best


def _crossover_errors(params_list, truth):
    from pvid_jax.synthetic import loop_crossover, precision_pilot

    errors = []
    for p, tr in zip(params_list, truth):
        if p is None:
            errors.append(np.nan)
            continue
        pilot = precision_pilot(p["Kp"], p["TL"], p["TI"], p["wn"], p["zeta"])
        try:
            wc = loop_crossover(pilot, synthetic.INTEGRATOR, p["tau"])["wc"]
        except ValueError:
            wc = np.nan
        errors.append(100 * abs(wc / tr["wc"] - 1))
    return np.array(errors)


def _positive_int(text):
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text}")
    return value


def _null_nan(value):
    """A JSON number, or null for NaN (json.dumps would write NaN, which is not JSON)."""
    return None if value is None or not math.isfinite(value) else value


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peer-runs", type=_positive_int, default=43,
                        help="runs fitted by the peer (time scaled to all)")
    parser.add_argument("--peer-substeps", type=_positive_int, default=4, help="peer's lsim grid points per sample")
    parser.add_argument("--clean", action="store_true", help="campaign without remnant and gusts")
    parser.add_argument("--noise-model", default="none",
                        help="fit_oe noise model (default none: plain output error, the peer's cost)")
    parser.add_argument("--devices", type=int, default=1, help="JAX host devices for pvid_jax (runs sharded)")
    parser.add_argument("--repeats", type=_positive_int, default=3, help="steady-state calls of pvid_jax (median)")
    args = parser.parse_args()
    devices = args.devices if args.devices > 1 else None

    record = machine()
    print(describe(record))
    kwargs = dict(remnant=False, gusts=False) if args.clean else {}
    runs = synthetic.campaign(seed=0, **kwargs)
    again = synthetic.campaign(seed=1, **kwargs)  # same shapes, new data: steady state, no recompilation
    truth_wc = np.array([t["wc"] for t in runs.truth])

    noise_model = None if args.noise_model == "none" else args.noise_model
    if noise_model is not None:
        print(f"note: pvid_jax fits noise model {noise_model}, the peer plain output error: the ratio compares "
              "different jobs")
    fit_args = dict(model="precision-k/s", noise_model=noise_model, devices=devices)
    start = time.perf_counter()
    oe.fit_oe(again, **fit_args)
    first_s = time.perf_counter() - start
    times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        fit = oe.fit_oe(runs, **fit_args)  # returns NumPy arrays: the work is done when it returns
        times.append(time.perf_counter() - start)
    pvid_s = float(np.median(times))
    start = time.perf_counter()
    oe.fit_oe(again, **fit_args)  # the first call's data, compiled
    compile_s = max(first_s - (time.perf_counter() - start), 0.0)
    pvid_err = 100 * np.abs(fit.crossover()["wc"] / truth_wc - 1)  # NaN where a fit has no crossing
    print(f"pvid_jax: {pvid_s:.2f} s steady state (median of {args.repeats}: {min(times):.2f}-{max(times):.2f} s), "
          f"~{compile_s:.1f} s compilation, {int(fit.converged.sum())}/{runs.n_runs} converged, median LM steps "
          f"{np.median(fit.n_steps):.0f}; crossover error median {np.nanmedian(pvid_err):.3f} %, "
          f"p90 {np.nanpercentile(pvid_err, 90):.3f} %, {int(np.isnan(pvid_err).sum())} without a crossing")

    # The peer gets the same 8 starts as pvid_jax (its ARX start at each start delay).
    cfg_model = get_model("precision-k/s").sampled_at(runs.dt)
    cfg = oe._Config(model=cfg_model, hold="cubic", pade_order=0, noise=("none", 0, 0), closed_loop=False,
                     forcing_enters="error", plant=None, loop_pade_order=oe.LOOP_PADE_ORDER, dt=runs.dt, ridge=1e-9)
    z0, _, _ = oe._initial_estimates(runs, cfg, init="arx", starts=8, delay_range=oe.DEFAULT_DELAY_RANGE, init_entry=8)
    with jax.enable_x64(True):
        starts = [[{k: float(v) for k, v in cfg_model.to_physical(z).items()} for z in zr] for zr in z0]
    burn_in = fit.settings["burn_in_samples"]
    n_peer = min(args.peer_runs, runs.n_runs)
    start = time.perf_counter()
    peer = []
    for i in range(n_peer):
        peer.append(_peer_fit_run(runs.input[i], runs.output[i], starts[i], burn_in, args.peer_substeps)[0])
        print(f"  peer run {i + 1}/{n_peer}: {time.perf_counter() - start:.1f} s so far", flush=True)
    peer_measured = time.perf_counter() - start
    peer_s = peer_measured * runs.n_runs / n_peer
    peer_err = _crossover_errors(peer, runs.truth[:n_peer])  # NaN where every start failed or no crossing
    pvid_err_same = pvid_err[:n_peer]
    print(f"scipy peer ({args.peer_substeps} lsim points per sample): {peer_measured:.1f} s for {n_peer} runs -> "
          f"{peer_s:.1f} s for {runs.n_runs}; crossover error median {np.nanmedian(peer_err):.3f} % "
          f"(pvid_jax on the same runs: {np.nanmedian(pvid_err_same):.3f} %), "
          f"{int(np.isnan(peer_err).sum())} without a result")
    ratio = peer_s / pvid_s
    print(f"speed ratio peer / pvid_jax: {ratio:.2f}")
    print(json.dumps({"runs": runs.n_runs, "pvid_s": round(pvid_s, 3), "pvid_s_range": [round(min(times), 3),
                      round(max(times), 3)], "compile_s": round(compile_s, 2), "peer_s": round(peer_s, 2),
                      "peer_runs_measured": n_peer, "ratio": round(ratio, 3),
                      "pvid_wc_err_median": _null_nan(round(float(np.nanmedian(pvid_err)), 3)),
                      "pvid_wc_err_median_peer_runs": _null_nan(round(float(np.nanmedian(pvid_err_same)), 3)),
                      "peer_wc_err_median": _null_nan(round(float(np.nanmedian(peer_err)), 3)),
                      "pvid_no_crossing": int(np.isnan(pvid_err).sum()), "peer_failed": int(np.isnan(peer_err).sum()),
                      "clean": bool(args.clean), "noise_model": args.noise_model, "devices": args.devices,
                      "threads": record["cores"], "peer_substeps": args.peer_substeps, "machine": record}))


if __name__ == "__main__":
    main()

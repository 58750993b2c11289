"""The seed-sized job against its scipy peer, in one process, on the same data.

Job: the 43-run synthetic campaign (1026 samples per run at 1/12 s), model "precision-k/s",
the default cubic hold, ARX start, 8 delay starts. Peer: a per-run loop of
scipy.optimize.least_squares with the model simulated by scipy.signal.lsim on the delayed,
cubic-interpolated input, from the same 8 starts, with the initial state and an output bias as
extra parameters.

    python benchmarks/bench_campaign.py [--peer-runs N] [--clean] [--devices N]

--peer-runs N fits the peer on the first N runs only and scales its time to all runs.
--devices N exposes the CPU as N JAX host devices (XLA_FLAGS, set before JAX starts) and
shards pvid_jax's runs over them (fit_oe(devices=N)); the peer stays one process.
Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time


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
import scipy
from scipy import interpolate, optimize, signal

import pvid_jax
from pvid_jax import oe, synthetic
from pvid_jax.models import get_model

DT = synthetic.DT
SUBSTEPS = 4  # lsim grid per sample: lsim interpolates its input linearly between points


def _peer_tf(p):
    wn2 = p["wn"] ** 2
    num = p["Kp"] * wn2 * np.array([p["TL"], 1.0])
    den = np.polymul(np.polymul([p["TI"], 1.0], [1.0, 2 * p["zeta"] * p["wn"], wn2]), [1.0, 0.0])
    return num, den


NAMES = ("Kp", "TL", "TI", "wn", "zeta", "tau")


def _peer_fit_run(u, y, starts, burn_in):
    """Best of the starts for one run: (params dict, cost)."""
    t = np.arange(u.size) * DT
    spline = interpolate.CubicSpline(t, u)
    fine = np.arange((u.size - 1) * SUBSTEPS + 1) * DT / SUBSTEPS
    used = slice(burn_in, None)

    def simulate(theta):
        p = dict(zip(NAMES, theta[:6]))
        system = signal.StateSpace(*signal.tf2ss(*_peer_tf(p)))
        delayed = spline(np.clip(fine - p["tau"], 0.0, t[-1]))
        x0 = theta[6:10]
        _, out, _ = signal.lsim(system, delayed, fine, X0=x0)
        return out[::SUBSTEPS] + theta[10]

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


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peer-runs", type=int, default=43, help="runs fitted by the peer (time scaled to all)")
    parser.add_argument("--clean", action="store_true", help="campaign without remnant and gusts")
    parser.add_argument("--noise-model", default="none",
                        help="fit_oe noise model (default none: plain output error, the peer's cost)")
    parser.add_argument("--devices", type=int, default=1, help="JAX host devices for pvid_jax (runs sharded)")
    args = parser.parse_args()
    devices = args.devices if args.devices > 1 else None

    print(f"machine: {platform.machine()} {platform.processor() or ''} cores={os.cpu_count()} "
          f"python {platform.python_version()} jax {jax.__version__} numpy {np.__version__} scipy {scipy.__version__} "
          f"pvid_jax {pvid_jax.__version__} devices {len(jax.devices())} x {jax.devices()[0].device_kind}")
    kwargs = dict(remnant=False, gusts=False) if args.clean else {}
    runs = synthetic.campaign(seed=0, **kwargs)
    again = synthetic.campaign(seed=1, **kwargs)  # same shapes, new data: steady state, no recompilation
    truth_wc = np.array([t["wc"] for t in runs.truth])

    noise_model = None if args.noise_model == "none" else args.noise_model
    start = time.perf_counter()
    oe.fit_oe(again, model="precision-k/s", noise_model=noise_model, devices=devices)
    first_s = time.perf_counter() - start
    start = time.perf_counter()
    fit = oe.fit_oe(runs, model="precision-k/s", noise_model=noise_model, devices=devices)
    pvid_s = time.perf_counter() - start
    start = time.perf_counter()
    oe.fit_oe(again, model="precision-k/s", noise_model=noise_model, devices=devices)  # the first call's data, compiled
    compile_s = max(first_s - (time.perf_counter() - start), 0.0)
    pvid_err = 100 * np.abs(fit.crossover()["wc"] / truth_wc - 1)
    print(f"pvid_jax: {pvid_s:.2f} s steady state, ~{compile_s:.1f} s compilation, "
          f"{int(fit.converged.sum())}/{runs.n_runs} converged, median LM steps {np.median(fit.n_steps):.0f}; "
          f"crossover error median {np.median(pvid_err):.2f} %, p90 {np.percentile(pvid_err, 90):.2f} %")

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
        peer.append(_peer_fit_run(runs.input[i], runs.output[i], starts[i], burn_in)[0])
        print(f"  peer run {i + 1}/{n_peer}: {time.perf_counter() - start:.1f} s so far", flush=True)
    peer_measured = time.perf_counter() - start
    peer_s = peer_measured * runs.n_runs / n_peer
    peer_err = _crossover_errors(peer, runs.truth[:n_peer])
    print(f"scipy peer: {peer_measured:.1f} s for {n_peer} runs -> {peer_s:.1f} s for {runs.n_runs}; "
          f"crossover error median {np.nanmedian(peer_err):.2f} %, p90 {np.nanpercentile(peer_err, 90):.2f} %")
    ratio = peer_s / pvid_s
    print(f"speed ratio peer / pvid_jax: {ratio:.2f}")
    print(json.dumps({"runs": runs.n_runs, "pvid_s": round(pvid_s, 3), "compile_s": round(compile_s, 2),
                      "peer_s": round(peer_s, 2), "peer_runs_measured": n_peer, "ratio": round(ratio, 3),
                      "pvid_wc_err_median": round(float(np.median(pvid_err)), 3),
                      "peer_wc_err_median": round(float(np.nanmedian(peer_err)), 3),
                      "clean": bool(args.clean), "devices": args.devices}))


if __name__ == "__main__":
    main()

"""Cost of fit_oe as the work grows: runs, samples per run, starts.

Each point runs in its own subprocess, so its peak memory (ru_maxrss) and its compilation
are its own. A point fits campaign data of the given shape twice (two seeds): the first call
includes compilation, the second is the steady-state time. Model "precision-k/s", default
hold, ARX start. Each axis is varied from the base point (43 runs, 1026 samples, 8 starts).

    python benchmarks/bench_scaling.py [--runs 1,43,430,4300] [--samples 1026,10000,100000]
                                       [--starts 1,8,32] [--base-runs 43] [--point-timeout S]

--once fits each point once, for the largest points: its time (first_call_s) then includes
compilation, and no ratios are taken from such times.
--base-runs sets the runs of the base point from which the samples and starts axes are varied
(1: the samples axis for one run, minutes instead of hours on a small machine).

A point that exceeds --point-timeout (s) is reported as such, never left out. Ends with one
JSON line, with the machine and the versions. Long records are fitted with fewer lanes per group
(pvid_jax.oe.lane_chunk, reported per point as lanes_per_group), so memory stays bounded as
samples grow. Peak memory is the point's process peak (ru_maxrss, host memory: both data sets
and the fit).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import textwrap

from _machine import describe, machine

BASE = {"runs": 43, "samples": 1026, "starts": 8}

CHILD = textwrap.dedent(
    """
    import json, resource, sys, time
    import numpy as np
    from pvid_jax import fit_oe, oe, synthetic
    runs, samples, starts, once = (int(v) for v in sys.argv[1:5])
    n_3g = max(1, round(runs * 33 / 43))
    fine = 50 if samples <= 2000 else 10
    def data(seed):
        return synthetic.campaign(seed=seed, n_3g=n_3g, n_level=runs - n_3g, duration=samples * synthetic.DT, fine=fine)
    def timed(runs_):
        t0 = time.perf_counter()
        fit = fit_oe(runs_, model="precision-k/s", starts=starts, noise_model=None)
        return fit, time.perf_counter() - t0
    second = data(0)
    if not once:
        first = data(1)
        _, first_s = timed(first)
    fit, seconds = timed(second)
    # compilation: the first call less a repeat on the same data (the same steps, nothing compiled)
    compile_s = None if once else max(first_s - timed(first)[1], 0.0)
    truth = np.array([t["wc"] for t in second.truth])
    err = 100 * np.abs(fit.crossover()["wc"] / truth - 1)
    print(json.dumps({"first_call_s" if once else "steady_s": seconds, "compile_s": compile_s,
                      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "lanes_per_group": oe.lane_chunk(samples),
                      "converged": int(fit.converged.sum()), "wc_err_median": float(np.nanmedian(err))}))
    """
)


def _point(runs, samples, starts, timeout, once):
    try:
        done = subprocess.run([sys.executable, "-c", CHILD, str(runs), str(samples), str(starts), str(int(once))],
                              capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"status": f"timeout > {timeout:.0f} s"}
    if done.returncode != 0:
        return {"status": "failed: " + done.stderr.strip().splitlines()[-1] if done.stderr.strip() else "failed"}
    out = json.loads(done.stdout.strip().splitlines()[-1])
    out["status"] = "ok"
    return out


def _ints(text):
    return [int(v) for v in text.split(",") if v]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=_ints, default=[1, 43, 430, 4300])
    parser.add_argument("--samples", type=_ints, default=[1026, 10000, 100000])
    parser.add_argument("--starts", type=_ints, default=[1, 8, 32])
    parser.add_argument("--once", action="store_true",
                        help="fit each point once: its time then includes compilation (for the largest points)")
    parser.add_argument("--base-runs", type=int, default=BASE["runs"], help="runs of the base point")
    parser.add_argument("--point-timeout", type=float, default=3600.0, help="seconds per point")
    args = parser.parse_args()
    base = dict(BASE, runs=args.base_runs)

    record = machine()
    print(describe(record))
    points = []
    for axis in ("runs", "samples", "starts"):
        for value in getattr(args, axis):
            shape = dict(base, **{axis: value})
            if any(p["shape"] == shape for p in points):
                continue
            result = _point(shape["runs"], shape["samples"], shape["starts"], args.point_timeout, args.once)
            points.append({"axis": axis, "shape": shape, **result})
            seconds = result.get("first_call_s", result.get("steady_s"))
            steady = f"{seconds:9.2f}" if result["status"] == "ok" else "        -"
            compile_s = "       -" if result.get("compile_s") is None else f"{result['compile_s']:8.1f}"
            extra = (f"{compile_s} {result['peak_rss_mb']:9.0f} {result['converged']:5d} {result['lanes_per_group']:3d}"
                     if result["status"] == "ok" else f"  {result['status']}")
            label = "first_call_s" if args.once else "steady_s"
            print(f"{axis:8s} runs={shape['runs']:5d} samples={shape['samples']:6d} starts={shape['starts']:3d} "
                  f"{label}={steady} compile_s/peak_MB/converged/lanes={extra}", flush=True)

    def steady(**shape):
        for p in points:
            if p["shape"] == dict(base, **shape) and p["status"] == "ok":
                return p.get("steady_s")  # none for --once points: a first call is no steady state
        return None

    ratios = {}
    for name, (a, b) in {"runs_430_over_43": ({"runs": 430}, {"runs": 43}),
                         "samples_100000_over_10000": ({"samples": 100000}, {"samples": 10000})}.items():
        top, bottom = steady(**a), steady(**b)
        ratios[name] = None if top is None or bottom is None else top / bottom
    print(json.dumps({"base": base, "points": points, "ratios": ratios, "once": bool(args.once), "machine": record}))


if __name__ == "__main__":
    main()

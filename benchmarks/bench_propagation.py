"""Forced-response propagation: lax.scan against its alternatives, as the fit uses them.

The recursion x_{k+1} = Φ x_k + w_k of the delayed, cubic-held sampled system is the inner
loop of every fit. ``pvid_jax.delay.forced_response`` offers four ways to run it: ``scan``
(lax.scan), ``associative`` (lax.associative_scan over the affine maps), ``blocked`` (dense
products inside blocks of 16 samples, 32 for records over 16 384, a short scan across blocks:
what ``fit_oe`` uses) and
``fft`` (the impulse response convolved by FFT). Each is timed on a batch of lanes (vmap,
as many as the solver runs together at that length), for the output alone and with forward-mode tangents in six
parameters (the Jacobian of one Levenberg-Marquardt step), and checked against the peer,
``scipy.signal.dlsim`` of the same discrete system, one lane after another.

Each method runs in its own subprocess with a time limit (jaxlib 0.10's batched CPU FFT can
hang; a method that does is printed as a timeout). Ends with one JSON line, with the machine
and the versions.
"""

import argparse
import json
import statistics
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from _machine import describe, machine
from scipy import signal

from pvid_jax import delay, oe, synthetic

METHODS = ("scan", "associative", "blocked", "fft")
TANGENTS = 6


def _system():
    """Campaign run 0's true Yp·Yc (precision model times 1/s) as (A, B, C, D), and its tau."""
    truth = synthetic.campaign(n_3g=1, n_level=0, remnant=False, gusts=False).truth[0]
    p = truth["params"]
    num, den = synthetic.precision_pilot(p["Kp"], p["TL"], p["TI"], p["wn"], p["zeta"])
    A, B, C, D = signal.tf2ss(num, np.polymul(den, synthetic.INTEGRATOR[1]))
    return A, B[:, 0], C[0], float(D[0, 0]), p["tau"]


def _inputs(lanes, n_samples):
    rng = np.random.default_rng(0)
    return signal.lfilter([1.0], [1.0, -0.9], rng.standard_normal((lanes, n_samples)), axis=1)


def _one(method, n_samples, lanes, repeats):
    """Times and error of one method: dict."""
    A, B, C, D, tau = _system()
    dt = synthetic.DT
    u = _inputs(lanes, n_samples)
    with jax.enable_x64(True):
        A_, B_, C_ = (jnp.asarray(v) for v in (A, B, C))

        def output(theta, u_lane):
            # theta: six distinct directions (time scale, gains, direct term, delay, a shift of the poles)
            shifted = A_ * jnp.exp(theta[0]) + theta[5] * jnp.eye(A_.shape[0])
            disc = delay.discretize(shifted, B_ * jnp.exp(theta[1]), C_ * jnp.exp(theta[2]),
                                    D + theta[3], tau + theta[4], dt=dt, method="cubic")
            return delay.forced_response(disc, u_lane, propagation=method)

        def with_tangents(u_lane):
            basis = jnp.eye(TANGENTS)
            return jax.vmap(lambda v: jax.jvp(lambda t: output(t, u_lane), (jnp.zeros(TANGENTS),), (v,)))(basis)

        theta0 = jnp.zeros(TANGENTS)
        primal = jax.jit(jax.vmap(lambda x: output(theta0, x)))
        tangent = jax.jit(jax.vmap(with_tangents))
        uj = jnp.asarray(u)
        result = {"method": method, "samples": n_samples, "lanes": lanes}
        for name, fn in (("primal", primal), ("tangents", tangent)):
            start = time.perf_counter()
            jax.block_until_ready(fn(uj))
            first = time.perf_counter() - start
            times = []
            for _ in range(repeats):
                start = time.perf_counter()
                out = jax.block_until_ready(fn(uj))
                times.append(time.perf_counter() - start)
            result[f"{name}_s"] = statistics.median(times)
            result[f"{name}_compile_s"] = max(first - result[f"{name}_s"], 0.0)
            if name == "primal":
                y = np.asarray(out)
        disc = delay.discretize(A_, B_, C_, D, tau, dt=dt, method="cubic")
        Phi, Gamma, D_taps = (np.asarray(v) for v in (disc.Phi, disc.Gamma, disc.D_taps))
        shifted = [np.asarray(delay._shifted_inputs(disc, jnp.asarray(x))) for x in u]
    # the peer: the same discrete system, x_{k+1} = Φ x_k + Γᵀ s_k, y_k = C x_k + D·s_k
    system = signal.dlti(Phi, Gamma.T, C[None, :], D_taps[None, :], dt=dt)
    start = time.perf_counter()
    reference = np.array([signal.dlsim(system, s)[1][:, 0] for s in shifted])
    result["peer_s"] = time.perf_counter() - start
    result["max_error"] = float(np.max(np.abs(y - reference)) / np.max(np.abs(reference)))
    return result


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", default="1026,10000,100000", help="samples per lane, comma-separated")
    parser.add_argument("--lanes", type=int, default=None,
                        help="lanes vmapped together (default: the solver's, oe.lane_chunk: 32 up to 2048 samples)")
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--timeout", type=float, default=300.0, help="s per method and length")
    parser.add_argument("--one", nargs=2, metavar=("METHOD", "SAMPLES"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        n_samples = int(args.one[1])
        lanes = args.lanes or oe.lane_chunk(n_samples)
        print(json.dumps(_one(args.one[0], n_samples, lanes, args.repeats)))
        return

    record = machine()
    print(describe(record))
    print(f"tangents: {TANGENTS} forward-mode directions; error: max |y - dlsim| / max |dlsim|")
    print(f"{'method':>12} {'samples':>8} {'lanes':>5} {'output':>10} {'+tangents':>10} {'compile':>8} {'dlsim peer':>10} "
          f"{'peer/output':>11} {'error':>9}")
    rows = []
    for n_samples in (int(v) for v in args.samples.split(",") if v):
        for method in (m for m in args.methods.split(",") if m):
            command = [sys.executable, __file__, "--one", method, str(n_samples), "--repeats", str(args.repeats)]
            command += ["--lanes", str(args.lanes)] if args.lanes else []
            try:
                done = subprocess.run(command, capture_output=True, text=True, timeout=args.timeout, check=True)
                row = json.loads(done.stdout.strip().splitlines()[-1])
            except subprocess.TimeoutExpired:
                row = {"method": method, "samples": n_samples, "timeout_s": args.timeout}
                print(f"{method:>12} {n_samples:>8}   timed out after {args.timeout:.0f} s")
                rows.append(row)
                continue
            except subprocess.CalledProcessError as error:
                last = error.stderr.strip().splitlines()  # empty when the child was killed (memory, signal)
                row = {"method": method, "samples": n_samples,
                       "error": last[-1] if last else f"exit status {error.returncode}, no message"}
                print(f"{method:>12} {n_samples:>8}   failed: {row['error']}")
                rows.append(row)
                continue
            rows.append(row)
            print(f"{method:>12} {n_samples:>8} {row['lanes']:>5} {row['primal_s'] * 1e3:>8.1f}ms {row['tangents_s'] * 1e3:>8.1f}ms "
                  f"{row['tangents_compile_s']:>7.1f}s {row['peer_s'] * 1e3:>8.0f}ms "
                  f"{row['peer_s'] / row['primal_s']:>11.1f} {row['max_error']:>9.1e}", flush=True)
    print(json.dumps({"tangents": TANGENTS, "rows": rows, "machine": record}))


if __name__ == "__main__":
    main()

"""fit_oe sharded over two host devices equals the single-device fit, run by run.

XLA fixes the number of CPU devices when JAX starts, so the check runs in a subprocess
with XLA_FLAGS=--xla_force_host_platform_device_count=2.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np

SCRIPT = textwrap.dedent(
    """
    import collections, json, threading, jax, numpy as np
    from pvid_jax import fit_oe, synthetic
    assert len(jax.devices()) == 2, jax.devices()
    compiled = collections.Counter()
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, duration, **kw: compiled.update([(kw.get("fun_name"), threading.current_thread().name)])
        if event == "/jax/core/compile/backend_compile_duration" else None)
    runs = synthetic.seed_loop(noise="white", n_runs=3, seed=4)  # 3 runs: one padded copy
    kw = dict(model="crossover", starts=2, max_steps=40, noise_model=None)  # plain: the cheapest programs
    single = fit_oe(runs, **kw)
    sharded = fit_oe(runs, devices=2, **kw)
    print(json.dumps({"single": {k: v.tolist() for k, v in single.params.items()},
                      "sharded": {k: v.tolist() for k, v in sharded.params.items()},
                      "stderr": [single.stderr["tau"].tolist(), sharded.stderr["tau"].tolist()],
                      "steps": [single.n_steps.tolist(), sharded.n_steps.tolist()],
                      "devices": sharded.settings["devices"], "compiled": [[*key, n] for key, n in compiled.items()]}))
    """
)


def test_sharded_fit_equals_single_device_fit():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    done = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["devices"] == 2
    assert out["steps"][0] == out["steps"][1]
    # each solver compiled once, ahead, in the background thread (oe._compiling_ahead): the
    # sharded call found its program there; the diagnosis came from the solvers
    for name in ("jit(_solve_lanes)", "jit(_solve_sharded)"):
        threads = [(thread.rsplit("_", 1)[0], n) for fun, thread, n in out["compiled"] if fun == name]
        assert threads == [("pvid_jax-compile", 1)], (name, out["compiled"])
    assert not [key for key in out["compiled"] if key[0] == "jit(_diagnose_batch)"], out["compiled"]
    for name, values in out["single"].items():
        np.testing.assert_allclose(out["sharded"][name], values, rtol=1e-9, err_msg=name)
    np.testing.assert_allclose(out["stderr"][1], out["stderr"][0], rtol=1e-6)

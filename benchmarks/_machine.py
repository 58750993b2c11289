"""The machine and the versions a benchmark ran with, for its printout and its JSON line."""

from __future__ import annotations

import os
import platform


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict:
    """CPU model, the cores this process may use (what fit_oe's threads default to), the
    versions and JAX's devices. Imports JAX: call it after any XLA_FLAGS are set."""
    import jax
    import jaxlib
    import numpy as np
    import scipy

    import pvid_jax

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": _cpu_model(), "cores": cores, "python": platform.python_version(), "jax": jax.__version__,
            "jaxlib": jaxlib.__version__, "numpy": np.__version__, "scipy": scipy.__version__,
            "pvid_jax": pvid_jax.__version__, "devices": f"{len(jax.devices())} x {jax.devices()[0].device_kind}"}


def describe(record: dict) -> str:
    return "machine: " + ", ".join(f"{k} {v}" for k, v in record.items())

import os
import shutil
import tempfile
from pathlib import Path

import pytest

# The real recordings live beside the checkout (../shared/data/cphs2017); tests skip without them.
CPHS_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "cphs2017"

# Most of the suite's time is XLA compilation, and many test files (and the CLI's subprocesses)
# compile the same programs. JAX's persistent cache, in a folder made for this session and
# removed after it, lets them compile each once. The variables are read by JAX itself, in the
# worker processes (started after this) and in every subprocess; a user's own cache is kept.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _SESSION_CACHE = os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="pvid-jax-test-cache-")
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
else:
    _SESSION_CACHE = None

# One BLAS thread per worker (there is a worker per core): NumPy's SVDs and least squares,
# two threads each in two workers on two cores, ran several times slower.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def pytest_unconfigure(config):
    if _SESSION_CACHE and not hasattr(config, "workerinput"):  # the controller, after the workers
        shutil.rmtree(_SESSION_CACHE, ignore_errors=True)


@pytest.fixture
def cphs_dir():
    if not CPHS_DIR.is_dir():
        pytest.skip(f"real recordings not found at {CPHS_DIR}")
    return CPHS_DIR

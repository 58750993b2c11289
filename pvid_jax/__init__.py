"""pvid_jax: pilot-vehicle identification from sampled tracking data.

ARX least squares read through the w' transform, Fourier coefficients on a sum of sines,
and continuous-time output-error fits of H(s) e^{-tau s} with a continuous delay, batched
over runs with JAX. The fits and their results run their JAX work in float64 inside a local
context; the global JAX configuration is never changed. The low-level ``delay`` functions,
building blocks for the caller's own JAX code, need float64 there and refuse float32.
"""

from pvid_jax.runs import DataError, Runs

# signals
from pvid_jax.signals import TABLE2, DetectedSines, SumOfSines, detect_frequencies, sum_of_sines

# loading
from pvid_jax.loading import SkippedFile, SkippedFilesWarning, load_runs, load_runs_report

# synthetic
from pvid_jax import synthetic

# sampled-data conversion
from pvid_jax.sampled import TABLE1, Table1Entry, freqresp, table1, w_prime, w_prime_frequency, zoh

# arx
from pvid_jax.arx import ArxFit, ArxModel, arx_model, fit_arx

# fourier
from pvid_jax.fourier import FourierResult, fourier_coefficients

# analysis
from pvid_jax.analysis import (
    compare_conditions,
    crossover,
    crossover_of,
    fit_crossover_model,
    linear_correlation,
    linear_correlation_coherence,
)

# output error
from pvid_jax.oe import FittedModel, OEFit, fit_oe
from pvid_jax.models import Model, get_model, rational_model

__version__ = "0.1.0"

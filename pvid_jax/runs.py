"""A batch of sampled tracking runs: the one data type every method consumes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pvid_jax._numerics import check_dt


class DataError(ValueError):
    """Bad input data. The message names the run (file), the column and what is wrong."""


def _samples(values, column: str) -> np.ndarray:
    """``[runs, samples]`` float64 of real numbers, refusing complex, text and 3-D arrays."""
    array = np.asarray(values)
    if np.iscomplexobj(array):
        raise DataError(f"{column} is complex ({array.dtype}); samples must be real numbers")
    if array.dtype.kind not in "biuf":
        raise DataError(f"{column} must hold numbers, got dtype {array.dtype}")
    if array.ndim > 2:
        raise DataError(f"{column} has shape {array.shape}; it must be [runs, samples]")
    # a copy in C order: NumPy's sums along a strided axis depend on the batch's layout in the
    # last bits, so a run's statistics (and its fit) would differ alone and in its batch
    return np.atleast_2d(np.array(array, dtype=np.float64, order="C"))


def _labels(values, what: str) -> tuple:
    if isinstance(values, (str, bytes)):
        raise DataError(f"{what} must be a sequence with one label per run, not the single string {values!r}")
    try:
        return tuple(values)
    except TypeError:
        raise DataError(f"{what} must be a sequence with one label per run, got {values!r}") from None


def first_sample_at(time: float, dt: float) -> int:
    """The first sample k with k·dt >= time (s), to within rounding: :meth:`Runs.between`'s bound."""
    return int(np.ceil(time / dt - 1e-9))


@dataclass(frozen=True, eq=False)
class Runs:
    """Sampled runs, stacked as ``[runs, samples]`` arrays.

    Attributes:
        input: the identifier's input, e.g. the error e, ``[runs, samples]``.
        output: the identifier's output, e.g. the vehicle output or the stick, ``[runs, samples]``.
        dt: sample time in s, common to all runs.
        names: one name per run (the file name for loaded data).
        conditions: one condition label per run ("" when there is none).
        mask: ``[runs, samples]`` bool, True on real samples. Shorter runs are padded
            at the end with their last value and masked out; nothing is cut. Each run's
            real samples are a prefix (True then False), and must be finite. Whatever the
            masked-out samples held (NaN, say), they become the run's last real value.
        forcing: the forcing function (command or disturbance), ``[runs, samples]``, or None.
        truth: for simulated data, one dict of known true values per run; otherwise None.
    """

    input: np.ndarray
    output: np.ndarray
    dt: float
    names: tuple[str, ...]
    conditions: tuple[str, ...]
    mask: np.ndarray | None = None
    forcing: np.ndarray | None = None
    truth: tuple[dict, ...] | None = field(default=None, repr=False)

    def __post_init__(self):
        u = _samples(self.input, "input")
        y = _samples(self.output, "output")
        if u.shape != y.shape:
            raise DataError(f"input has shape {u.shape} but output has shape {y.shape}; both must be [runs, samples]")
        if u.shape[0] == 0 or u.shape[1] == 0:
            raise DataError(f"input and output have shape {u.shape}: no runs or no samples")
        mask = np.ones(u.shape, bool)
        if self.mask is not None:
            given = np.atleast_2d(np.asarray(self.mask))
            if given.dtype != bool and not (given.dtype.kind in "iu" and np.all((given == 0) | (given == 1))):
                raise DataError(f"mask must be boolean (True on real samples), got dtype {given.dtype}")
            mask = np.array(given, dtype=bool, order="C")
        if mask.shape != u.shape:
            raise DataError(f"mask has shape {mask.shape}, expected {u.shape}")
        forcing = None
        if self.forcing is not None:
            forcing = _samples(self.forcing, "forcing")
            if forcing.shape != u.shape:
                raise DataError(f"forcing has shape {forcing.shape}, expected {u.shape}")
        check_dt(self.dt, DataError)
        object.__setattr__(self, "dt", float(self.dt))
        names = _labels(self.names, "names")
        conditions = _labels(self.conditions, "conditions")
        if len(names) != u.shape[0] or len(conditions) != u.shape[0]:
            raise DataError(f"{u.shape[0]} runs but {len(names)} names and {len(conditions)} conditions")
        if self.truth is not None and len(self.truth) != u.shape[0]:
            raise DataError(f"{u.shape[0]} runs but {len(self.truth)} truth records")
        lengths = mask.sum(axis=1)
        for r in np.flatnonzero(lengths == 0):
            raise DataError(f"run {names[r]!r}: the mask marks none of its samples real; a run needs samples")
        for r in np.flatnonzero(np.any(mask != (np.arange(mask.shape[1]) < lengths[:, None]), axis=1)):
            raise DataError(f"run {names[r]!r}: the mask must be True on the run's first samples and False after "
                            f"(padding at the end), but sample {int(np.argmin(mask[r]))} is masked out before a "
                            "real one; cut a run into runs instead of masking inside it")
        for column, values in (("input", u), ("output", y), ("forcing", forcing)):
            bad = np.zeros(mask.shape, bool) if values is None else mask & ~np.isfinite(values)
            for r in np.flatnonzero(bad.any(axis=1)):
                k = int(np.argmax(bad[r]))
                raise DataError(f"run {names[r]!r}: column {column!r} is {float(values[r, k])!r} at sample {k} "
                                f"(t = {k * float(self.dt):.6g} s), a real sample; every real sample must be finite")
        if not mask.all():  # padding is not data: the last real value, as stack_runs pads
            last = (np.arange(mask.shape[0]), lengths - 1)
            pad = lambda v: None if v is None else np.where(mask, v, v[last][:, None])
            u, y, forcing = pad(u), pad(y), pad(forcing)
        for name, value in (("input", u), ("output", y), ("mask", mask), ("forcing", forcing)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "dt", float(self.dt))
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "conditions", conditions)

    @property
    def n_runs(self) -> int:
        """Number of runs."""
        return self.input.shape[0]

    @property
    def n_samples(self) -> int:
        """Samples per row of the padded arrays (the longest run)."""
        return self.input.shape[1]

    @property
    def lengths(self) -> np.ndarray:
        """Number of real samples in each run."""
        return self.mask.sum(axis=1)

    def __len__(self) -> int:
        return self.n_runs

    def select(self, index) -> "Runs":
        """A sub-batch: ``index`` is an int, a slice, a list of ints or a bool array over runs.

        The result is trimmed to its own longest run, so one run selected alone has
        exactly the arrays it would have had if it had been loaded alone.
        """
        idx = np.atleast_1d(np.arange(self.n_runs)[index])
        if idx.size == 0:
            raise DataError(f"select({index!r}) selects none of the {self.n_runs} runs")
        keep = int(self.mask[idx].sum(axis=1).max())
        pick = lambda a: None if a is None else a[idx, :keep]
        return Runs(
            input=pick(self.input),
            output=pick(self.output),
            dt=self.dt,
            names=tuple(self.names[i] for i in idx),
            conditions=tuple(self.conditions[i] for i in idx),
            mask=pick(self.mask),
            forcing=pick(self.forcing),
            truth=None if self.truth is None else tuple(self.truth[i] for i in idx),
        )

    def between(self, start: float, stop: float | None = None) -> "Runs":
        """Every run's samples with start <= t < stop, t = k·dt from the run's first sample.

        ``stop`` None keeps each run to its end. For a task's steady part, e.g. the two
        periods of the cphs2017 sum of sines after its 5 s ramp-in: ``between(5, 45)``. A run
        that ends before ``stop`` is refused (naming it), not cut short.
        """
        start = float(start)
        if not (np.isfinite(start) and start >= 0):
            raise DataError(f"the window's start must be a time >= 0 s from each run's first sample; got {start!r}")
        first = first_sample_at(start, self.dt)
        if stop is None:
            ends = self.lengths
        else:
            stop = float(stop)
            if not (np.isfinite(stop) and stop > start):
                raise DataError(f"the window's stop must be a time after its start ({start:g} s); got {stop!r}")
            ends = np.full(self.n_runs, first_sample_at(stop, self.dt))
        for r in range(self.n_runs):
            if ends[r] > self.lengths[r]:
                raise DataError(f"run {self.names[r]!r} has {self.lengths[r]} samples ({self.lengths[r] * self.dt:.6g} "
                                f"s), but the window {start:g}-{stop:g} s needs {ends[r]}; nothing is cut short: "
                                "give a stop within every run, or none (to each run's end)")
            if ends[r] <= first:
                raise DataError(f"run {self.names[r]!r}: the window from {start:g} s holds none of its "
                                f"{self.lengths[r]} samples ({self.lengths[r] * self.dt:.6g} s)")
        keep = int(ends.max()) - first
        mask = np.arange(keep) < (ends - first)[:, None]
        pick = lambda a: None if a is None else a[:, first:first + keep]
        return Runs(input=pick(self.input), output=pick(self.output), dt=self.dt, names=self.names,
                    conditions=self.conditions, mask=mask, forcing=pick(self.forcing), truth=self.truth)


def stack_runs(signals, *, dt, names, conditions, truth=None) -> Runs:
    """Stack runs of possibly unequal length into a padded, masked :class:`Runs`.

    ``signals`` is a list of dicts with 1-D arrays under ``"input"``, ``"output"`` and
    optionally ``"forcing"`` (every run's, or none). Within a run they must have one length:
    nothing is cut to fit or padded as if measured. Each run is padded at its end with its
    last value, and its mask is False there.
    """
    names, conditions = _labels(names, "names"), _labels(conditions, "conditions")
    signals = list(signals)
    if not signals:
        raise DataError("no runs to stack")
    if len(names) != len(signals):
        raise DataError(f"{len(signals)} runs but {len(names)} names")
    has_forcing = [s.get("forcing") is not None for s in signals]
    if any(has_forcing) and not all(has_forcing):
        lacking = names[has_forcing.index(False)]
        raise DataError(f"run {lacking!r} has no forcing while other runs have one: give every run a forcing, or none")
    columns = ("input", "output") + (("forcing",) if all(has_forcing) else ())
    runs = []
    for name, run in zip(names, signals):
        arrays = {}
        for column in columns:
            if run.get(column) is None:
                raise DataError(f"run {name!r} has no {column}")
            x = np.asarray(run[column])
            if x.dtype == object:  # numbers held as Python objects
                try:
                    x = x.astype(np.float64)
                except (TypeError, ValueError):
                    raise DataError(f"run {name!r}: {column} must hold numbers") from None
            if x.ndim != 1 or x.size == 0:
                raise DataError(f"run {name!r}: {column} must be 1-D with at least one sample; got shape {x.shape}")
            arrays[column] = x
        if len({x.size for x in arrays.values()}) > 1:
            sizes = ", ".join(f"{column} {x.size}" for column, x in arrays.items())
            raise DataError(f"run {name!r}: its signals differ in length ({sizes} samples); each needs a sample at "
                            "every time of the run, so none is cut or padded to fit")
        runs.append(arrays)
    lengths = [r["input"].size for r in runs]
    n = max(lengths)
    pad = lambda x: np.concatenate([x, np.repeat(x[-1:], n - x.size)])  # Runs checks the dtype
    return Runs(
        input=np.stack([pad(r["input"]) for r in runs]),
        output=np.stack([pad(r["output"]) for r in runs]),
        dt=dt,
        names=names,
        conditions=conditions,
        mask=np.array([np.arange(n) < length for length in lengths]),
        forcing=np.stack([pad(r["forcing"]) for r in runs]) if all(has_forcing) else None,
        truth=None if truth is None else tuple(truth),
    )

"""Loading runs from CSV, NPZ and MATLAB files, with strict validation.

One function, :func:`load_runs`, turns a folder (or glob, file, list of files) of
recordings into a :class:`~pvid_jax.runs.Runs` batch. Every problem with the data
raises a :class:`~pvid_jax.runs.DataError` whose one-line message names the file,
the column, what is wrong and how to fix it. Nothing is silently shifted, dropped
or cut: runs of unequal length are padded and masked by
:func:`~pvid_jax.runs.stack_runs`.

File formats
------------
* **CSV** (``.csv``, ``.tsv``; given explicitly also ``.txt``, ``.dat``): ``#``
  comment lines anywhere; the column names in a plain header row, or in the last
  comment line above the data (``# time,realtime,ref,...``); comma, semicolon, tab
  or whitespace separators (auto-detected from the first data line, or
  ``delimiter=``); with a semicolon or tab separator a decimal comma (``0,25``) is
  read as a decimal point; CRLF or CR line ends; a UTF-8 byte-order mark or a
  UTF-16 file (spreadsheet "Unicode text"). Columns that have neither a name nor
  any value (trailing separators written by a spreadsheet) carry nothing and are
  not columns. A column that has values but no name is an error unless
  ``columns=`` names it. Blank lines carry nothing and are skipped; rows made only
  of separators are skipped at the end of a file, elsewhere they are rows of empty
  (missing) values. Only the columns that are used are parsed as numbers.
* **NPZ** (``numpy.savez``): each 1-D array (after squeezing) is a column under its
  own name; a 2-D array ``x`` of shape ``[samples, k]`` (or ``[k, samples]``, the
  longer axis is samples) gives columns ``x[0]`` ... ``x[k-1]``; a scalar named
  ``dt`` gives the sample time in s.
* **MATLAB** ``.mat`` (``scipy.io.loadmat``, up to v7; v7.3 is HDF5 and is refused
  with a hint): variables exactly as for NPZ; row and column vectors are squeezed.

With NPZ and MATLAB files, ``columns=`` names the columns of the file's single 2-D
variable.

Column names are matched exactly, then case-insensitively; a header name ending in
``...`` (cphs2017's ``state...``) also answers to the name without the dots.

Sample time
-----------
A column named ``time`` or ``t`` (any case; ``time (s)``, ``time [s]``, ``time_s``
are accepted too), in s, gives each run's sample time; it must increase uniformly
(every step within 0.1 % of the mean step). Without a time column ``dt=`` (s) is
required. With both, the time column must agree with ``k·dt`` to 1 % of dt, plus
the rounding of the time values when they look rounded (as a spreadsheet re-save
leaves them): passing ``dt=`` is how rounded time columns are accepted. All runs
must share one sample time (to 0.1 %).

Skipping bad files
------------------
With ``skip_bad=True`` a file that fails (missing, unreadable, bad column, NaN,
non-uniform time, constant signal, too short, a sample time different from the
majority, absent from the manifest) is left out, and every skipped file is listed
with its reason in one :class:`SkippedFilesWarning`. :func:`load_runs_report`
does the same and returns the list instead of warning, for callers (the CLI) that
print it themselves.
"""

from __future__ import annotations

import csv
import glob as globlib
import os
import re
import warnings
import zipfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pvid_jax._numerics import check_dt
from pvid_jax.runs import DataError, Runs, stack_runs

__all__ = [
    "MIN_SAMPLES",
    "SkippedFile",
    "SkippedFilesWarning",
    "load_runs",
    "load_runs_report",
]

#: Fewest real samples a run may have.
MIN_SAMPLES = 16
#: Largest allowed deviation of one time step from the mean step, relative.
TIME_STEP_TOLERANCE = 1e-3
#: Largest allowed relative difference between the sample times of two runs.
DT_AGREEMENT = 1e-3

TABLE_SUFFIXES = (".csv", ".tsv")
TEXT_SUFFIXES = (".txt", ".dat")
EXPLICIT_TABLE_SUFFIXES = TABLE_SUFFIXES + TEXT_SUFFIXES
DATA_SUFFIXES = TABLE_SUFFIXES + (".npz", ".mat")
NAMED_SUFFIXES = EXPLICIT_TABLE_SUFFIXES + (".npz", ".mat")  # read when a glob or a list names them
SPREADSHEET_SUFFIXES = (".xlsx", ".xls", ".xlsm", ".ods", ".numbers")
COMPRESSED_SUFFIXES = (".gz", ".bz2", ".xz", ".zip", ".7z")
MANIFEST_NAME = "runs.csv"

_DELIMITER_NAMES = {
    ",": ",", "comma": ",",
    ";": ";", "semicolon": ";",
    "\t": "\t", "tab": "\t", "\\t": "\t",
    " ": " ", "space": " ", "whitespace": " ",
}
_TIME_NAME = re.compile(r"^(time|t)(\s*[\(\[]\s*(s|sec|secs|seconds?)\s*[\)\]]|_s|_sec)?$", re.IGNORECASE)


@dataclass(frozen=True)
class SkippedFile:
    """A file left out by ``skip_bad=True``: its name and the reason (the error message)."""

    file: str
    reason: str


class SkippedFilesWarning(UserWarning):
    """Issued by :func:`load_runs` with ``skip_bad=True`` when files were skipped; lists each."""


# ---------------------------------------------------------------------------
# public entry points


def load_runs(
    path,
    *,
    input: str,
    output: str,
    forcing: str | None = None,
    manifest=None,
    columns=None,
    dt: float | None = None,
    delimiter: str | None = None,
    skip_bad: bool = False,
) -> Runs:
    """Load tracking runs from files into a padded, masked ``[runs, samples]`` batch.

    Args:
        path: a folder (every ``.csv``, ``.tsv``, ``.npz`` and ``.mat`` file in it,
            sorted by name, not recursive; its ``runs.csv`` is its manifest, never a
            run; its ``.txt``, ``.dat``, compressed and spreadsheet files are reported
            as bad files, not read and not dropped, except ``readme*`` and ``license*``
            (``licence*``)),
            a glob pattern (matches sorted; those file types and ``.txt``, ``.dat``),
            one file, or a list of files (kept in the given order).
        input: the identifier's input: a column name or a difference ``"a - b"`` of
            two columns, e.g. ``"ref - q"`` for the error e.
        output: the identifier's output, a column or ``"a - b"``.
        forcing: the forcing function (command or disturbance), a column or
            ``"a - b"``, or None.
        manifest: a CSV with a header ``file,condition`` (further columns allowed),
            file names relative to the manifest's folder. Every run must be listed,
            and every listed file must exist. Default: the folder's ``runs.csv``
            when ``path`` is a folder (or when a glob or list includes exactly one
            ``runs.csv``); without a manifest every condition is ``""``.
        columns: names for all columns of every file (a list, or one comma-separated
            string), replacing the header; needed when the header is missing or has
            fewer names than the rows have values (cphs2017 ``so`` files).
        dt: sample time in s; required when a file has no time column, checked
            against the time column when it has one.
        delimiter: ``","``, ``";"``, ``"\\t"`` or ``" "`` (any whitespace), or the
            names ``"comma"``, ``"semicolon"``, ``"tab"``, ``"whitespace"``;
            default: detected per file.
        skip_bad: leave out bad files instead of raising, and list them in one
            :class:`SkippedFilesWarning`. Raises when no file is usable.

    Returns:
        :class:`~pvid_jax.runs.Runs` with ``input``, ``output`` (and ``forcing``)
        ``[runs, samples]`` float64, ``dt`` in s, ``names`` (each file's path
        relative to the folder, or to the common folder of the files given),
        ``conditions`` and ``mask`` (True on real samples; shorter runs are padded
        at the end).

    Raises:
        DataError: a one-line message naming the file, the column, what is wrong and
            how to fix it. When several files are bad the first is described and
            the others are counted and named.
    """
    runs, skipped = load_runs_report(
        path, input=input, output=output, forcing=forcing, manifest=manifest,
        columns=columns, dt=dt, delimiter=delimiter, skip_bad=skip_bad,
    )
    if skipped:
        listing = "; ".join(f"{s.file}: {s.reason}" for s in skipped)
        warnings.warn(f"skipped {len(skipped)} bad file(s) (skip_bad=True): {listing}",
                      SkippedFilesWarning, stacklevel=2)
    return runs


def load_runs_report(
    path,
    *,
    input: str,
    output: str,
    forcing: str | None = None,
    manifest=None,
    columns=None,
    dt: float | None = None,
    delimiter: str | None = None,
    skip_bad: bool = False,
) -> tuple[Runs, tuple[SkippedFile, ...]]:
    """:func:`load_runs`, returning ``(runs, skipped)`` and never warning.

    ``skipped`` is a tuple of :class:`SkippedFile` (file name, reason), empty unless
    ``skip_bad=True``. Arguments as for :func:`load_runs`.
    """
    roles = {"input": input, "output": output}
    if forcing is not None:
        roles["forcing"] = forcing
    for role, expr in roles.items():
        if not isinstance(expr, str) or not expr.strip():
            raise DataError(f"{role} must be a column name or 'a - b', got {expr!r}")
    column_names = _check_columns(columns)
    sep = _check_delimiter(delimiter)
    if dt is not None:
        check_dt(dt, DataError)  # as Runs checks it: a string is refused, not parsed
        dt = float(dt)

    selection = _select_files(path)
    if manifest is not None and not isinstance(manifest, (str, os.PathLike)):
        raise DataError(f"manifest must be a path (str or pathlib.Path), got {manifest!r}")
    manifest_path = Path(manifest) if manifest is not None else selection.manifest
    entries = _read_manifest(manifest_path) if manifest_path is not None else None

    problems: list[SkippedFile] = [SkippedFile(name, reason) for name, reason in selection.problems]
    loaded = []  # (name, path, signals, dt)
    for file in selection.files:
        name = selection.display(file)
        try:
            signals, file_dt = _load_file(file, name, roles, column_names, sep, dt)
        except DataError as err:
            problems.append(SkippedFile(name, str(err).removeprefix(f"{name}: ")))
            continue
        loaded.append((name, file, signals, file_dt))

    conditions = {}
    if entries is not None:
        loaded, manifest_problems, conditions = _apply_manifest(
            entries, manifest_path, loaded, selection)
        problems.extend(manifest_problems)

    loaded, dt_problems, common_dt = _agree_on_dt(loaded, dt)
    problems.extend(dt_problems)

    if problems and not skip_bad:
        first = problems[0]
        message = f"{first.file}: {first.reason}"
        if len(problems) > 1:
            others = ", ".join(p.file for p in problems[1:4]) + (", ..." if len(problems) > 4 else "")
            message += (f" (and {len(problems) - 1} more bad file(s): {others}; "
                        "skip_bad=True skips bad files and lists them)")
        raise DataError(message)
    if not loaded:
        listing = "; ".join(f"{p.file}: {p.reason}" for p in problems)
        raise DataError(f"no usable runs: every file was bad ({listing})")

    names = [name for name, *_ in loaded]
    runs = stack_runs(
        [signals for _, _, signals, _ in loaded],
        dt=common_dt,
        names=names,
        conditions=[conditions.get(name, "") for name in names],
    )
    return runs, tuple(problems)


# ---------------------------------------------------------------------------
# options


def _check_columns(columns):
    if columns is None:
        return None
    if isinstance(columns, str):
        names = [c.strip() for c in columns.split(",")]
    else:
        try:
            names = [c.strip() if isinstance(c, str) else c for c in columns]
        except TypeError:
            raise DataError(f"columns must be a list of names or a comma-separated string, got {columns!r}") from None
    for i, c in enumerate(names):
        if not isinstance(c, str) or not c:
            raise DataError(f"columns= has an empty or non-text name at position {i + 1}: {columns!r}")
    dupes = sorted({c for c in names if names.count(c) > 1})
    if dupes:
        raise DataError(f"columns= names {', '.join(map(repr, dupes))} more than once: {columns!r}")
    return names


def _check_delimiter(delimiter):
    if delimiter is None:
        return None
    key = delimiter.lower() if isinstance(delimiter, str) and len(delimiter) > 1 else delimiter
    if not isinstance(delimiter, str) or key not in _DELIMITER_NAMES:
        allowed = "',', ';', '\\t', ' ' (whitespace), 'comma', 'semicolon', 'tab', 'whitespace'"
        raise DataError(f"delimiter must be one of {allowed}, got {delimiter!r}")
    return _DELIMITER_NAMES[key]


# ---------------------------------------------------------------------------
# which files


@dataclass
class _Selection:
    files: list
    root: Path
    manifest: Path | None
    problems: list  # (name, reason) for files the user named that cannot be loaded
    is_folder: bool

    def display(self, file: Path) -> str:
        try:
            return Path(os.path.relpath(file, self.root)).as_posix()
        except ValueError:  # different drives on Windows
            return file.as_posix()


def _is_manifest_name(p: Path) -> bool:
    return p.name.lower() == MANIFEST_NAME


def _select_files(path) -> _Selection:
    if isinstance(path, bytes):
        raise DataError(f"path must be a str, a pathlib.Path or a list of them, not bytes ({path!r})")
    if isinstance(path, (str, os.PathLike)):
        text = os.fspath(path)
        p = Path(text).expanduser()
        if p.is_dir():
            return _select_folder(p)
        if p.exists():
            return _select_list([p], text_given=[text])
        if any(ch in text for ch in "*?["):
            return _select_glob(text)
        raise DataError(f"{text}: file or folder not found; check the path")
    if isinstance(path, Sequence) or hasattr(path, "__iter__"):
        items = list(path)
        if not items:
            raise DataError("path is an empty list; give a folder, a glob or files")
        for item in items:
            if not isinstance(item, (str, os.PathLike)):
                raise DataError(f"path list must hold file names, got {item!r}")
        return _select_list([Path(os.fspath(i)).expanduser() for i in items],
                            text_given=[os.fspath(i) for i in items])
    raise DataError(f"path must be a folder, a glob, a file or a list of files, got {path!r}")


def _select_folder(folder: Path) -> _Selection:
    entries = sorted(folder.iterdir(), key=lambda q: q.name)
    files = [q for q in entries if q.is_file() and q.suffix.lower() in DATA_SUFFIXES and not _is_manifest_name(q)]
    problems = [(q.name, reason) for q in entries if q.is_file() and (reason := _unread_reason(q, folder))]
    problems += [(q.name, f"a broken link (to {os.readlink(q)}, which does not exist); fix or remove it")
                 for q in entries if q.is_symlink() and not q.exists() and q.suffix.lower() in DATA_SUFFIXES]
    manifest = next((q for q in entries if q.is_file() and _is_manifest_name(q)), None)
    if not files and not problems:
        subfolders = [q.name for q in entries if q.is_dir()
                      and any(r.suffix.lower() in DATA_SUFFIXES for r in q.iterdir() if r.is_file())]
        hint = ""
        if subfolders:
            hint = (f" (its subfolders {', '.join(subfolders)} hold data files: pass one of them, "
                    f"or a glob like '{folder.as_posix()}/*/*.csv')")
        raise DataError(f"{folder}: no .csv, .tsv, .npz or .mat files in this folder{hint}")
    return _Selection(files, folder, manifest, problems, is_folder=True)


def _select_glob(pattern: str) -> _Selection:
    matched = sorted(Path(m) for m in globlib.glob(os.path.expanduser(pattern), recursive=True))
    files = [m for m in matched if m.is_file() and m.suffix.lower() in NAMED_SUFFIXES and not _is_manifest_name(m)
             and not (m.suffix.lower() in TEXT_SUFFIXES and _is_note(m))]
    refused = [(m, reason) for m in matched if m.is_file() and (reason := _refused_reason(m))]
    manifests = [m for m in matched if m.is_file() and _is_manifest_name(m)]
    if not files and not refused:
        raise DataError(f"{pattern}: no .csv, .tsv, .txt, .dat, .npz or .mat files match this pattern")
    root = _common_root(files + [m for m, _ in refused])
    _one_manifest(manifests, pattern)
    selection = _Selection(files, root, manifests[0] if manifests else None, [], is_folder=False)
    selection.problems = [(selection.display(m), reason) for m, reason in refused]
    return selection


def _select_list(paths: list, text_given: list) -> _Selection:
    files, problems, manifests = [], [], []
    seen = set()
    existing = [p for p in paths if p.exists()]
    root = _common_root(existing) if existing else Path.cwd()
    for p, text in zip(paths, text_given):
        if _is_manifest_name(p) and p.is_file():
            manifests.append(p)
            continue
        key = os.path.normcase(os.path.abspath(p))
        if key in seen:
            raise DataError(f"{text}: given twice in the list of files; give each file once")
        seen.add(key)
        files.append(p)
    if not files:
        raise DataError(f"{', '.join(text_given)}: no data files given ({MANIFEST_NAME} is a manifest, never a run); "
                        "give the folder or its data files")
    _one_manifest(manifests, ", ".join(text_given))
    selection = _Selection([], root, manifests[0] if manifests else None, problems, is_folder=False)
    for p in files:
        name = selection.display(p) if p.exists() else os.fspath(p)
        if not p.exists():
            problems.append((name, "file not found; check the path"))
        elif p.is_dir():
            problems.append((name, "is a folder; give the folder alone as path, or its files"))
        elif (refused := _refused_reason(p)) is not None:
            problems.append((name, refused))
        elif p.suffix.lower() not in NAMED_SUFFIXES:
            problems.append((name, f"unsupported file type '{p.suffix}'; give .csv, .tsv, .txt, .dat, .npz or .mat"))
        else:
            selection.files.append(p)
    return selection


def _one_manifest(manifests: list, given: str):
    """Several manifests in one selection would each name only some of the runs: refused."""
    if len(manifests) > 1:
        raise DataError(f"{given}: {len(manifests)} manifests ({', '.join(m.as_posix() for m in manifests)}) are "
                        "among the files; each would give conditions to only some runs: merge them into one and "
                        "pass it as manifest=, or load each folder alone")


def _spreadsheet_reason(p: Path) -> str:
    return f"spreadsheet files ({p.suffix}) are not read; export the sheet as CSV"


def _refused_reason(p: Path) -> str | None:
    """Why a spreadsheet or a compressed file is never read as a run; None for other files."""
    suffix = p.suffix.lower()
    if suffix in SPREADSHEET_SUFFIXES:
        return _spreadsheet_reason(p)
    if suffix in COMPRESSED_SUFFIXES:
        return f"compressed files ({p.suffix}) are not read; decompress it"
    return None


def _is_note(p: Path) -> bool:
    """A text file that holds no run (README.txt, LICENSE.txt): never read as one."""
    return p.stem.lower().startswith(("readme", "license", "licence"))


def _unread_reason(p: Path, folder: Path) -> str | None:
    """Why a file in a folder that may hold a run is not read (a folder reads only
    DATA_SUFFIXES): so that it is reported, never dropped. None for a file that is no run's."""
    suffix = p.suffix.lower()
    if (refused := _refused_reason(p)) is not None:
        return refused
    if suffix in TEXT_SUFFIXES and not _is_note(p):
        return (f"a folder's {suffix} files are not read (only .csv, .tsv, .npz and .mat); to read them give a "
                f"glob ('{folder.as_posix()}/*{suffix}') or the files, or rename them .csv")
    return None


def _common_root(paths: list) -> Path:
    parents = [os.path.abspath(p.parent) for p in paths]
    try:
        return Path(os.path.commonpath(parents))
    except ValueError:
        return Path(parents[0])


# ---------------------------------------------------------------------------
# manifest


@dataclass(frozen=True)
class _ManifestEntry:
    file: str
    condition: str
    line: int
    path: Path


def _read_manifest(manifest_path: Path) -> list:
    shown = manifest_path.as_posix()
    if not manifest_path.is_file():
        raise DataError(f"{shown}: manifest not found; check the manifest path")
    text = _decode(manifest_path.read_bytes())
    numbered = [(i, line) for i, line in enumerate(_lines(text), 1)
                if line.strip() and not line.lstrip().startswith("#")]
    if not numbered:
        raise DataError(f"{shown}: the manifest is empty; it needs a header 'file,condition' and one line per run")
    sep = _detect_delimiter(numbered[0][1])
    rows = [(i, _split(line, sep)) for i, line in numbered]
    header_line, header = rows[0]
    lowered = [h.strip().lower() for h in header]
    if "file" not in lowered or "condition" not in lowered:
        raise DataError(f"{shown}: the manifest's header (line {header_line}: {numbered[0][1].strip()!r}) "
                        "must name the columns 'file' and 'condition'")
    for column in ("file", "condition"):
        if lowered.count(column) > 1:
            raise DataError(f"{shown}: the manifest's header (line {header_line}: {numbered[0][1].strip()!r}) "
                            f"names the column '{column}' {lowered.count(column)} times; which one is meant? "
                            "rename or remove the others")
    file_col, cond_col = lowered.index("file"), lowered.index("condition")
    entries, seen = [], {}
    for line_no, row in rows[1:]:
        if not any(cell.strip() for cell in row):
            continue
        if any(cell.strip() for cell in row[len(header):]):
            raise DataError(f"{shown}: line {line_no} has {len(row)} cells but the header has {len(header)}; "
                            "a condition (or file name) holding the separator must be quoted, e.g. "
                            '"gain 1, delay 0.1"')
        file = row[file_col].strip() if file_col < len(row) else ""
        condition = row[cond_col].strip() if cond_col < len(row) else ""
        if not file:
            raise DataError(f"{shown}: line {line_no} has no file name in column 'file'")
        if not condition:
            raise DataError(f"{shown}: line {line_no} gives '{file}' no condition in column 'condition'; "
                            "name one: the manifest gives every run its condition")
        resolved = (manifest_path.parent / file).resolve()
        if resolved in seen:
            raise DataError(f"{shown}: '{file}' is listed twice (lines {seen[resolved]} and {line_no}); list each file once")
        seen[resolved] = line_no
        entries.append(_ManifestEntry(file, condition, line_no, resolved))
    return entries


def _apply_manifest(entries, manifest_path, loaded, selection):
    shown = manifest_path.as_posix()
    by_path = {e.path: e for e in entries}
    problems, kept, conditions = [], [], {}
    for item in loaded:
        name, file = item[0], item[1]
        entry = by_path.get(file.resolve())
        if entry is None:
            try:
                rel = Path(os.path.relpath(file.resolve(), manifest_path.parent.resolve())).as_posix()
            except ValueError:
                rel = name
            problems.append(SkippedFile(name, f"not listed in the manifest {shown}; add a line '{rel},<condition>' "
                                              "to it, or move the file out of the way"))
            continue
        conditions[name] = entry.condition
        kept.append(item)
    considered = {f.resolve() for f in selection.files}
    for entry in entries:
        if not entry.path.exists():
            problems.append(SkippedFile(entry.file, f"listed in the manifest {shown} (line {entry.line}) but the file "
                                                    "does not exist; fix the name or remove the line"))
        elif selection.is_folder and entry.path not in considered and entry.path.is_relative_to(selection.root.resolve()):
            # Every data file directly in the folder is loaded, so a listed file in it or below it
            # that was not is of a kind, or in a place, never read. Files elsewhere belong to
            # other loads of the same manifest.
            problems.append(SkippedFile(entry.file, f"listed in the manifest {shown} (line {entry.line}) but not "
                                                    "loaded: only .csv, .tsv, .npz and .mat files directly in the "
                                                    "folder are read; give the files as a list or a glob instead"))
    return kept, problems, conditions


# ---------------------------------------------------------------------------
# one file -> named columns


class _Table:
    """The columns of one file: names and a lazy float parser per column."""

    def __init__(self, name, names, getter, n_samples, lines=None, dt=None, others=()):
        self.name = name
        self.names = list(names)
        self._getter = getter
        self.n_samples = n_samples
        self.lines = lines  # file line number of each sample (CSV), for messages
        self.dt = dt  # sample time from the file itself (a scalar 'dt' variable), s
        self.others = list(others)  # descriptions of variables that are not columns
        self._cache = {}

    def values(self, index: int, role: str) -> np.ndarray:
        if index not in self._cache:
            self._cache[index] = self._getter(index, role)
        return self._cache[index]

    def where(self, sample: int) -> str:
        if self.lines is not None and 0 <= sample < len(self.lines):
            return f"sample {sample} (line {self.lines[sample]})"
        return f"sample {sample}"

    def available(self) -> str:
        text = ", ".join(self.names) if self.names else "(none)"
        if self.others:
            text += "; other variables, not 1-D signals: " + ", ".join(self.others)
        return text


def _load_file(file: Path, name: str, roles: dict, column_names, sep, dt):
    suffix = file.suffix.lower()
    if suffix == ".npz":
        table = _read_npz(file, name, column_names)
    elif suffix == ".mat":
        table = _read_mat(file, name, column_names)
    else:
        table = _read_text(file, name, column_names, sep)

    time_index = _find_time_column(table)
    terms_of = {role: _resolve_expression(table, expr, role) for role, expr in roles.items()}
    if table.n_samples is None:  # NPZ / MAT: the length of the variables used, which must agree
        used = {index: f"{role} '{roles[role]}'" for role, terms in terms_of.items() for _, index in terms}
        if time_index is not None:
            used.setdefault(time_index, "time")
        lengths = {index: len(table.values(index, role)) for index, role in used.items()}
        first = next(iter(lengths))
        for index, length in lengths.items():
            if length != lengths[first]:
                raise DataError(f"{name}: variable '{table.names[index]}' ({used[index]}) has {length} samples but "
                                f"'{table.names[first]}' ({used[first]}) has {lengths[first]}; all signals of one "
                                "run must have the same length")
        table.n_samples = lengths[first]
    signals = {}
    for role, expr in roles.items():
        terms = terms_of[role]
        value = np.zeros(table.n_samples)
        for sign, index in terms:
            column = table.values(index, f"{role} '{expr}'")
            _check_finite(table, column, index, f"{role} '{expr}'")
            value = value + sign * column
        signals[role] = (expr, value)

    if table.n_samples < MIN_SAMPLES:
        raise DataError(f"{name}: has {table.n_samples} samples; at least {MIN_SAMPLES} are needed. "
                        "Use a longer run")

    file_dt = _sample_time(table, time_index, dt)

    for role, (expr, value) in signals.items():
        spread = float(np.max(value) - np.min(value))
        if spread <= 1e-12 * max(1.0, float(np.max(np.abs(value)))):
            raise DataError(f"{name}: {role} '{expr}' is constant (every sample = {value[0]:.6g}); "
                            "there is nothing to identify: choose a column that varies")
    return {role: value for role, (_, value) in signals.items()}, file_dt


def _check_finite(table: _Table, column: np.ndarray, index: int, role: str):
    bad = np.flatnonzero(~np.isfinite(column))
    if bad.size:
        k = int(bad[0])
        kind = "NaN" if np.isnan(column[k]) else "inf"
        raise DataError(f"{table.name}: column '{table.names[index]}' ({role}) is {kind} at {table.where(k)}"
                        f" ({bad.size} non-finite sample(s) in all); remove or fill the bad samples")


# ---------------------------------------------------------------------------
# column names and expressions


def _match(table: _Table, wanted: str) -> list:
    wanted = wanted.strip()
    exact = [i for i, n in enumerate(table.names) if n == wanted]
    if exact:
        return exact
    folded = wanted.casefold()
    loose = [i for i, n in enumerate(table.names) if n.casefold() == folded]
    if loose:
        return loose
    # A trailing "..." in a header stands for "and the rest", e.g. cphs2017's "state...".
    return [i for i, n in enumerate(table.names) if n.endswith("...") and n[:-3].strip().casefold() == folded]


def _single(table: _Table, wanted: str, role: str, expr: str):
    found = _match(table, wanted)
    if len(found) > 1:
        places = ", ".join(f"column {i + 1} '{table.names[i]}'" for i in found)
        raise DataError(f"{table.name}: column name '{wanted}' ({role} '{expr}') is ambiguous: {places}; "
                        "give unique names with columns=")
    return found[0] if found else None


def _resolve_expression(table: _Table, expr: str, role: str) -> list:
    """``[(sign, column index), ...]`` for a column name or a difference ``a - b``."""
    text = expr.strip()
    whole = _single(table, text, role, expr)
    if whole is not None:
        return [(1.0, whole)]
    splits = []
    for pos, ch in enumerate(text):
        if ch != "-":
            continue
        left, right = text[:pos].strip(), text[pos + 1:].strip()
        if not left or not right:
            continue
        a, b = _match(table, left), _match(table, right)
        if a and b:
            spaced = pos > 0 and text[pos - 1] == " " and pos + 1 < len(text) and text[pos + 1] == " "
            splits.append((spaced, left, right))
    if splits:
        spaced = [s for s in splits if s[0]]
        candidates = spaced if len(spaced) == 1 else splits
        if len(candidates) > 1:
            options = " or ".join(f"'{l}' - '{r}'" for _, l, r in candidates)
            raise DataError(f"{table.name}: {role} '{expr}' can be read as {options}; "
                            "rename the columns with columns= so the difference is unambiguous")
        _, left, right = candidates[0]
        return [(1.0, _single(table, left, role, expr)), (-1.0, _single(table, right, role, expr))]
    # Name the part that is unknown.
    parts = [p.strip() for p in text.split(" - ")] if " - " in text else [text]
    if len(parts) == 2 and all(parts):
        unknown = [p for p in parts if not _match(table, p)]
    else:
        unknown = [text]
    missing = ", ".join(f"'{u}'" for u in unknown)
    raise DataError(f"{table.name}: no column {missing} ({role} '{expr}'); available columns: {table.available()}. "
                    "input, output and forcing are each a column name or a difference 'a - b' of two; "
                    "check the spelling, or name the columns with columns=")


def _find_time_column(table: _Table):
    found = [i for i, n in enumerate(table.names) if _TIME_NAME.match(n.strip())]
    if len(found) > 1:
        names = ", ".join(f"'{table.names[i]}'" for i in found)
        raise DataError(f"{table.name}: more than one time column ({names}); rename all but one with columns=")
    return found[0] if found else None


# ---------------------------------------------------------------------------
# sample time


def _decimals(t: np.ndarray):
    """The number of decimals the values are rounded to (0-6), or None when they are not.

    Judged on the times since the first, within the float64 resolution of the values: an
    epoch clock (t ~ 1.7e9 s) written to the millisecond is rounded to 3 decimals, not 0
    (a tolerance relative to |t| took it for whole seconds, and then a lost sample for rounding).
    """
    since = t - t[0]
    tolerance = max(1e-9 * max(1.0, float(np.max(np.abs(since)))), 16 * np.finfo(float).eps * float(np.max(np.abs(t))))
    for k in range(7):
        q = 10.0 ** -k
        if np.max(np.abs(since / q - np.round(since / q))) * q <= tolerance:
            return k
    return None


def _sample_time(table: _Table, time_index, dt):
    """The run's sample time in s, from its time column, its 'dt' variable or ``dt=``."""
    name = table.name
    if time_index is None:
        if table.dt is not None and dt is not None and abs(table.dt - dt) > DT_AGREEMENT * dt:
            raise DataError(f"{name}: its variable 'dt' = {table.dt:.9g} s but dt={dt:.9g} s was passed; "
                            "they must agree: drop dt= or correct it")
        if table.dt is not None:
            return table.dt
        if dt is None:
            raise DataError(f"{name}: no time column (looked for a column named 'time' or 't') and no dt= given; "
                            "pass dt= (the sample time in s) or name the time column 'time' with columns=")
        return dt

    column = table.names[time_index]
    t = table.values(time_index, "time")
    _check_finite(table, t, time_index, "time")
    steps = np.diff(t)
    mean_step = (t[-1] - t[0]) / (len(t) - 1)
    decimals = _decimals(t)

    problem = None
    back = np.flatnonzero(steps <= 0)
    if back.size:
        k = int(back[0]) + 1
        problem = (f"{name}: column '{column}' (time) does not increase at {table.where(k)}: "
                   f"{t[k - 1]:.9g} s then {t[k]:.9g} s; time must increase by one sample time per row.")
    else:
        deviation = np.abs(steps - mean_step) / mean_step
        worst = int(np.argmax(deviation))
        if deviation[worst] > TIME_STEP_TOLERANCE:
            k = worst + 1
            problem = (f"{name}: column '{column}' (time) is not uniform: the step to {table.where(k)} is "
                       f"{steps[worst]:.9g} s, {100 * deviation[worst]:.3g} % from the mean step {mean_step:.9g} s "
                       f"(allowed {100 * TIME_STEP_TOLERANCE:.2g} %); resample the run to a uniform time "
                       "or fill the gap.")

    if problem is None:
        if table.dt is not None and abs(table.dt - mean_step) > DT_AGREEMENT * mean_step:
            raise DataError(f"{name}: its variable 'dt' = {table.dt:.9g} s but the time column '{column}' steps "
                            f"by {mean_step:.9g} s; they must agree")
        if dt is None:
            return float(mean_step)
        off = np.abs(t - t[0] - dt * np.arange(len(t)))
        if np.max(off) <= 0.01 * dt:
            return dt

    if dt is not None and decimals is not None:
        # Rounded time values: accept them when they are the rounding of a grid with step dt.
        q = 10.0 ** -decimals
        off = t - dt * np.arange(len(t))
        spread = float(np.max(off) - np.min(off))
        allowed = q + 1e-3 * dt
        if spread <= allowed:
            # rounding moves a step by less than q; a lost or repeated sample moves it by dt
            step_off = np.abs(np.diff(t) - dt)
            slip = int(np.argmax(step_off)) + 1
            if step_off[slip - 1] >= q * (1 - 1e-6):
                raise DataError(f"{name}: the time column '{column}' steps by {t[slip] - t[slip - 1]:.9g} s into "
                                f"{table.where(slip)}, which its rounding to {decimals} decimal(s) cannot explain "
                                f"with dt={dt:.9g} s: a sample is missing or repeated there")
            return dt
        worst = int(np.argmax(np.abs(off - np.median(off))))
        raise DataError(f"{name}: the time column '{column}' does not follow k*dt with dt={dt:.9g} s even "
                        f"allowing for its rounding to {decimals} decimal(s): t - k*dt spreads over {spread:.3g} s "
                        f"(allowed {allowed:.3g} s; worst at {table.where(worst)}, t = {t[worst]:.9g} s); "
                        "check dt= against the recording")
    if problem is not None:
        # Blame the rounding only when it could explain the problem: the values are then the
        # rounding of some uniform grid.
        grid_spread = np.ptp(t - mean_step * np.arange(len(t)))
        if decimals is not None and grid_spread <= 1.01 * 10.0 ** -decimals:
            problem += (f" The time values look rounded to {decimals} decimal(s) (e.g. by a spreadsheet "
                        "re-save); re-export them with more digits, or pass dt= (the true sample time in s) "
                        "to check the time column against k*dt within that rounding")
        raise DataError(problem)
    worst = int(np.argmax(off))
    raise DataError(f"{name}: the time column '{column}' steps by {mean_step:.9g} s but dt={dt:.9g} s was passed "
                    f"(at {table.where(worst)} they differ by {off[worst]:.3g} s); "
                    "they must agree: drop dt= or correct it")


def _agree_on_dt(loaded, dt):
    """Keep the runs that share the majority sample time; the others are problems."""
    if not loaded or dt is not None:
        return loaded, [], dt
    values = np.array([item[3] for item in loaded])
    # the largest group whose whole spread, largest over smallest, is within DT_AGREEMENT (every
    # pair of kept runs agrees, not only each with one of them); the earliest such group on a tie
    ordered = np.sort(values)
    ends = np.searchsorted(ordered, ordered * (1 + DT_AGREEMENT), side="right")
    low = ordered[int(np.argmax(ends - np.arange(ordered.size)))]
    keep = (values >= low) & (values <= low * (1 + DT_AGREEMENT))
    reference = int(np.flatnonzero(keep)[0])
    ref_name, ref_dt = loaded[reference][0], values[reference]
    problems = [SkippedFile(item[0], f"sample time {item[3]:.9g} s differs from {ref_dt:.9g} s of {ref_name} "
                                     f"(and {int(keep.sum()) - 1} other run(s)) by more than "
                                     f"{100 * DT_AGREEMENT:g} % across the batch; all runs must share one "
                                     "sample time: load them separately or resample")
                for item, k in zip(loaded, keep) if not k]
    kept = [item for item, k in zip(loaded, keep) if k]
    return kept, problems, float(np.mean(values[keep]))


# ---------------------------------------------------------------------------
# text tables


def _decode(raw: bytes) -> str:
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        return raw.decode("utf-16")
    raw = raw.removeprefix(b"\xef\xbb\xbf")  # a UTF-8 mark before cp1252 text (an editor's) is no text
    for encoding in ("utf-8", "cp1252"):  # cp1252: Windows' (its 0x85 is '…', not a line end)
        try:
            return raw.decode(encoding)
        except UnicodeDecodeError:
            pass
    return raw.decode("latin-1")


def _lines(text: str) -> list:
    """Lines ended by \\n, \\r\\n or \\r only (str.splitlines also ends them at U+0085, U+2028, ...)."""
    return re.split(r"\r\n|\r|\n", text.removesuffix("\n").removesuffix("\r"))


def _detect_delimiter(line: str) -> str:
    if "\t" in line:
        return "\t"
    if ";" in line:
        return ";"
    if "," in line:
        return ","
    return " "


def _split(line: str, sep: str) -> list:
    if sep == " ":
        return line.split()
    return [cell.strip() for cell in next(csv.reader([line], delimiter=sep, skipinitialspace=True), [])]


def _is_number(cell: str, decimal_comma: bool) -> bool:
    if decimal_comma:
        cell = cell.replace(",", ".")
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _read_text(file: Path, name: str, column_names, sep):
    try:
        text = _decode(file.read_bytes())
    except OSError as err:
        raise DataError(f"{name}: cannot be read ({err.strerror or err})") from None
    lines = _lines(text)
    content = []  # (line number, text) of lines that are not comments or blank
    comment_above = None  # the last comment line before the first content line
    for number, line in enumerate(lines, 1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            if not content:
                comment_above = (number, stripped)
            continue
        content.append((number, line))
    if not content:
        raise DataError(f"{name}: holds no data rows (only comments or blank lines)")

    excel = re.fullmatch(r"\s*sep=(.)\s*", content[0][1])  # Excel's line naming the separator
    if excel:
        sep = _check_delimiter(excel.group(1)) if sep is None else sep
        content = content[1:]
        if not content:
            raise DataError(f"{name}: holds no data rows (only its 'sep=' line)")
    if sep is None:
        sep = _detect_delimiter(content[0][1])
    rows = [_split(line, sep) for _, line in content]
    numbers = [n for n, _ in content]
    # A decimal comma is only possible when the comma is not the separator, and only in a cell
    # that is a number when read with it (a name or a note may hold a comma).
    comma = next(((k, cell) for k, row in enumerate(rows) for cell in row
                  if "," in cell and _is_number(cell, True)), None) if sep != "," else None
    decimal_comma = comma is not None
    if decimal_comma:  # unless the file also writes decimal points: then ',' may group thousands (1,017)
        point = next(((k, cell) for k, row in enumerate(rows) for cell in row
                      if "." in cell and (_is_number(cell, False) or _is_number(cell.replace(".", ""), True))),
                     None)
        if point is not None and "," in point[1]:
            raise DataError(f"{name}: line {numbers[point[0]]} writes {point[1]!r}, with '.' grouping thousands; "
                            "re-export the file with one decimal mark and no thousands separators")
        if point is not None:
            raise DataError(f"{name}: line {numbers[comma[0]]} writes {comma[1]!r} and line {numbers[point[0]]} "
                            f"writes {point[1]!r}: the decimal mark is ambiguous (',' may group thousands); "
                            "re-export the file with one decimal mark and no thousands separators")

    first = rows[0]
    header_source = None
    cells = [cell for cell in first if cell]
    # a header when most of its cells are not numbers: a data row with one 'NA' is still data
    header_row = 2 * sum(not _is_number(cell, decimal_comma) for cell in cells) > len(cells)
    if header_row and column_names is not None and any(_is_number(cell, decimal_comma) for cell in cells):
        # columns= replaces a header; this row could as well be a sample with missing values
        raise DataError(f"{name}: line {numbers[0]} ({content[0][1].strip()!r}) holds numbers and text: a header "
                        "(which columns= replaces) or a sample with values missing; make it a # comment or delete "
                        "it if it is a header, fill the values if it is a sample")
    if header_row:
        header, header_source = first, (numbers[0], content[0][1].strip())
        rows, numbers = rows[1:], numbers[1:]
    elif comment_above is not None:
        text = comment_above[1].lstrip("#").strip()
        candidate = _split(text, sep)
        if len([c for c in candidate if c]) < 2 and len(text.split()) == len([c for c in first if c]):
            candidate = text.split()  # '# time u y' above tab- or comma-separated rows, a name per value
        named = [c for c in candidate if c]
        if len(named) >= 2 and not any(_is_number(c, decimal_comma) for c in named):
            header, header_source = candidate, comment_above
    if header_source is None:
        header = None
    if not header_row and len(rows) > 1:
        # an empty cell every other row fills: a header of numbers (a pandas index: ",0,1") or a
        # lost value; read as data, it would add a sample that is not one
        filled = [j for j in range(len(first)) if not first[j] and all(j < len(row) and row[j] for row in rows[1:])]
        if filled:
            raise DataError(f"{name}: line {numbers[0]} ({content[0][1].strip()!r}) has no value in column "
                            f"{filled[0] + 1}, which every other row fills: a header of numbers (e.g. a pandas "
                            "index) or a lost value; delete the row or make it a # comment, or fill the value")
        # the column numbers 0, 1, 2, ... (or 1, 2, 3, ...): a header of numbers (pandas'
        # DataFrame(array).to_csv(index=False)); over whole numbers only from three columns on
        whole = all(cell.isdigit() for cell in rows[1] if cell)
        counted = [int(cell) for cell in first] if all(cell.isdigit() for cell in first) else []
        if (len(counted) >= (3 if whole else 2)
                and counted in (list(range(len(first))), list(range(1, len(first) + 1)))):
            raise DataError(f"{name}: line {numbers[0]} ({content[0][1].strip()!r}) counts the columns, "
                            f"{counted[0]} to {counted[-1]}: a header of numbers (e.g. pandas' to_csv of an unnamed "
                            "frame), not a sample; delete the row or make it a # comment (if it is a sample, put a "
                            "header row naming the columns above it)")

    # Rows of separators only at the end are spreadsheet leftovers.
    while rows and not any(rows[-1]):
        rows.pop()
        numbers.pop()
    if not rows:
        raise DataError(f"{name}: has a header but no data rows")

    widths = [max((i + 1 for i, cell in enumerate(row) if cell), default=0) for row in rows]
    content_width = max(widths)
    raw_width = max(len(row) for row in rows)
    first_data_line = numbers[0]
    if sep == " ":
        short = next((i for i, row in enumerate(rows) if len(row) < content_width), None)
        if short is not None:
            raise DataError(f"{name}: line {numbers[short]} has {len(rows[short])} values but other rows have "
                            f"{content_width}; in a whitespace-separated file a missing value would shift the next "
                            "ones into the wrong columns, so fill it or remove the row")

    def first_line_wider_than(count: int) -> int:
        return next((numbers[i] for i, w in enumerate(widths) if w > count), first_data_line)

    if column_names is not None:
        if not content_width <= len(column_names) <= raw_width:
            raise DataError(f"{name}: columns= gives {len(column_names)} names but the rows have {content_width} "
                            f"values (line {first_line_wider_than(len(column_names))}); give one name per column")
        names = list(column_names)
    elif header is None:
        raise DataError(f"{name}: has no header row (line {first_data_line} holds numbers and no comment line "
                        f"above names the columns); pass columns= with {content_width} names")
    else:
        names = list(header)
        while names and not names[-1]:
            names.pop()
        if len(names) > raw_width:
            raise DataError(
                f"{name}: the header (line {header_source[0]}: {header_source[1]!r}) has {len(names)} names but the "
                f"rows have {raw_width} values (line {first_data_line}); columns are never shifted or dropped: check "
                f"the delimiter, or pass columns= with {raw_width} names")
        unnamed = [j for j in range(content_width) if j >= len(names) or not names[j]]
        if unnamed:
            where = f"line {header_source[0]}: {header_source[1]!r}"
            named = [n for n in names if n]
            if len(names) < content_width:
                extra = content_width - len(names)
                if names and names[-1].endswith("...") and names[-1][:-3].strip():
                    # "state..." stands for the rest of the columns: suggest state1, state2, ...
                    stem = names[-1][:-3].strip()
                    example = names[:-1] + [f"{stem}{i + 1}" for i in range(extra + 1)]
                    hint = f" (the header's last name '{names[-1]}' seems to stand for {extra + 1} columns)"
                else:
                    example = names + [f"name{j + 1}" for j in range(len(names), content_width)]
                    hint = ""
                raise DataError(
                    f"{name}: the header ({where}) has {len(named)} names but the rows have {content_width} values "
                    f"(line {first_line_wider_than(len(names))}){hint}; columns are never shifted or dropped: pass columns= with "
                    f"{content_width} names, e.g. columns={example!r}")
            j = unnamed[0]
            raise DataError(f"{name}: column {j + 1} has values but no name in the header ({where}); "
                            f"pass columns= with {content_width} names")

    kept = [j for j in range(len(names)) if names[j]]
    line_numbers = np.array(numbers)

    def parse(j_local: int, role: str) -> np.ndarray:
        j = kept[j_local]
        written = [row[j] if j < len(row) else "" for row in rows]
        cells = [c.replace(",", ".") for c in written] if decimal_comma else written
        try:
            return np.array(cells, dtype=np.float64)
        except ValueError:
            pass
        out = np.empty(len(cells))
        for k, cell in enumerate(written):
            try:
                out[k] = float(cells[k])
            except ValueError:
                where = f"sample {k} (line {line_numbers[k]})"
                if not cell:
                    raise DataError(f"{name}: column '{names[j]}' ({role}) is empty at {where}; "
                                    "fill the missing value or remove the row") from None
                hint = ("; if that row holds units or a second header, delete it or make it a # comment"
                        if k == 0 else "")
                raise DataError(f"{name}: column '{names[j]}' ({role}) holds {cell!r} at {where}, which is not a "
                                f"number{hint}") from None
        return out

    # Duplicated names are fine until one is used; _single reports the ambiguity then.
    return _Table(name, [names[j] for j in kept], parse, len(rows), lines=line_numbers)


# ---------------------------------------------------------------------------
# NPZ and MATLAB


def _variables_table(name, variables: dict, column_names, kind: str):
    columns, others, matrices = {}, [], []
    file_dt = None
    for key, raw in variables.items():
        value = np.asarray(raw)
        if value.dtype.kind not in "biuf":
            kind_name = "struct or cell" if value.dtype.kind in "OV" else str(value.dtype)
            others.append(f"{key} ({kind_name}, shape {value.shape})")
            continue
        value = np.squeeze(value)
        if value.ndim == 0:
            if key.lower() == "dt":
                file_dt = float(value)
                if not (np.isfinite(file_dt) and file_dt > 0):
                    raise DataError(f"{name}: variable '{key}' = {file_dt!r} is not a positive sample time in s")
            else:
                others.append(f"{key} (scalar)")
        elif value.ndim == 1:
            columns[key] = value.astype(np.float64)
        elif value.ndim == 2:
            matrices.append(key)
            samples_first = value.shape[0] >= value.shape[1]
            block = value if samples_first else value.T
            for i in range(block.shape[1]):
                columns[f"{key}[{i}]"] = block[:, i].astype(np.float64)
        else:
            others.append(f"{key} (shape {value.shape})")

    if column_names is not None:
        if len(matrices) != 1:
            raise DataError(f"{name}: columns= names the columns of a {kind} file's single 2-D variable, but the file "
                            f"has {len(matrices)} 2-D variables; drop columns= and use the variable names")
        key = matrices[0]
        block = [c for c in columns if c.startswith(f"{key}[")]
        if len(block) != len(column_names):
            raise DataError(f"{name}: columns= gives {len(column_names)} names but variable '{key}' has "
                            f"{len(block)} columns; give one name per column")
        clash = sorted(set(column_names) & (set(columns) - set(block)))
        if clash:
            raise DataError(f"{name}: columns= names {clash} for columns of '{key}', but the file has a 1-D variable "
                            "of that name too; choose other names")
        renamed = {}
        for c, value in columns.items():
            renamed[column_names[block.index(c)] if c in block else c] = value
        columns = renamed

    names = list(columns)
    arrays = [columns[n] for n in names]
    # n_samples None: set by the variables the run uses (an unused longer one is no problem)
    return _Table(name, names, lambda index, role: arrays[index], None, dt=file_dt, others=others)


def _read_npz(file: Path, name: str, column_names):
    try:
        with open(file, "rb") as f:
            head = f.read(6)
    except OSError as err:
        raise DataError(f"{name}: cannot be read ({err.strerror or err})") from None
    if head.startswith(b"\x93NUMPY"):
        raise DataError(f"{name}: holds a single .npy array, not an .npz archive of named arrays; "
                        "save it with numpy.savez(file, time=..., u=..., y=...)")
    if not head.startswith(b"PK"):
        raise DataError(f"{name}: is not an NPZ archive (numpy.savez writes a zip file, which this is not); "
                        "a text table should be named .csv")
    try:
        with np.load(file, allow_pickle=False) as data:
            variables = {key: data[key] for key in data.files}
    except ValueError as err:
        if "pickle" in str(err):
            raise DataError(f"{name}: holds Python objects, which are not read; save plain numeric arrays "
                            "with numpy.savez") from None
        raise DataError(f"{name}: cannot be read as NPZ ({err}); is it a numpy.savez file?") from None
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as err:
        raise DataError(f"{name}: is a damaged or truncated NPZ archive ({err}); save or copy it again") from None
    return _variables_table(name, variables, column_names, "NPZ")


def _read_mat(file: Path, name: str, column_names):
    import scipy.io

    try:
        data = scipy.io.loadmat(file)
    except NotImplementedError:
        raise DataError(f"{name}: is a MATLAB v7.3 (HDF5) file, which scipy cannot read; re-save it in MATLAB "
                        "with save(..., '-v7')") from None
    except Exception as err:  # scipy raises several types for corrupt files
        raise DataError(f"{name}: cannot be read as a MATLAB .mat file ({err})") from None
    variables = {key: value for key, value in data.items() if not key.startswith("__")}
    return _variables_table(name, variables, column_names, "MATLAB")

"""load_runs: every file variant against the values written, every bad input against its message."""

import gzip
import warnings

import numpy as np
import pytest
import scipy.io

from pvid_jax.loading import MIN_SAMPLES, SkippedFile, SkippedFilesWarning, load_runs, load_runs_report
from pvid_jax.runs import DataError, Runs, stack_runs

DT = 0.02  # s
N = 64


def make_signals(n=N, seed=0):
    """Known columns: time (s), u, y, r. Printed with repr, so text round-trips exactly."""
    rng = np.random.default_rng(seed)
    return {
        "time": np.arange(n) * DT,
        "u": rng.normal(size=n),
        "y": rng.normal(size=n),
        "r": np.sin(np.arange(n) * 0.3),
    }


def csv_text(signals, *, sep=",", newline="\n", header="plain", decimal=".", trailing=""):
    names = list(signals)
    lines = ["# recorded by a test", "# second comment"]
    if header == "plain":
        lines.append(sep.join(names) + trailing)
    elif header == "comment":
        lines.append("# " + sep.join(names))
    for row in zip(*signals.values()):
        cells = [repr(float(v)) for v in row]
        if decimal != ".":
            cells = [c.replace(".", decimal) for c in cells]
        lines.append(sep.join(cells) + trailing)
    return newline.join(lines) + newline


def write(path, text, encoding="utf-8"):
    path.write_bytes(text.encode(encoding))
    return path


def load_one(path, **kw):
    kw.setdefault("input", "r - y")
    kw.setdefault("output", "u")
    return load_runs(path, **kw)


def message(excinfo):
    return str(excinfo.value)


# ---------------------------------------------------------------------------
# the real recordings


def test_cphs_fo_folder_loads_with_ref_minus_state(cphs_dir):
    # the folder's so files are skipped and listed: their header does not fit their rows
    with pytest.warns(SkippedFilesWarning) as record:
        runs = load_runs(cphs_dir / "dp", input="ref - state", output="inp", forcing="dis", skip_bad=True)
    assert "skipped 10" in str(record[0].message) and str(record[0].message).count("_so_") == 10
    files = sorted((cphs_dir / "dp").glob("*_fo_*.csv"))
    assert runs.n_runs == len(files) == 10
    assert runs.input.shape == (10, 2702)
    assert abs(runs.dt - 1 / 60) < 1e-12
    assert runs.names == tuple(p.name for p in files)
    assert runs.conditions == ("",) * 10
    reference = np.loadtxt(files[3], delimiter=",", comments="#")
    np.testing.assert_array_equal(runs.input[3], reference[:, 2] - reference[:, 5])
    np.testing.assert_array_equal(runs.output[3], reference[:, 3])
    np.testing.assert_array_equal(runs.forcing[3], reference[:, 4])
    assert runs.mask.all()


def test_cphs_so_files_need_columns(cphs_dir):
    so = sorted((cphs_dir / "ef").glob("*_so_*.csv"))
    with pytest.raises(DataError) as excinfo:
        load_runs(so[0], input="ref - q", output="inp")
    text = message(excinfo)
    assert text.startswith(so[0].name + ":")
    assert "6 names" in text and "7 values" in text and "columns=" in text


def test_cphs_so_files_load_with_columns(cphs_dir):
    columns = ["time", "realtime", "ref", "inp", "dis", "q", "dq"]
    runs = load_runs(str(cphs_dir / "*" / "*_so_*.csv"), input="ref - q", output="inp", forcing="dis",
                     columns=columns)
    files = sorted(cphs_dir.glob("*/*_so_*.csv"))
    assert runs.input.shape == (20, 2702)
    assert abs(runs.dt - 1 / 60) < 1e-12
    assert runs.names == tuple(f"{p.parent.name}/{p.name}" for p in files)
    for i in (0, 13):
        reference = np.loadtxt(files[i], delimiter=",", comments="#")
        np.testing.assert_array_equal(runs.input[i], reference[:, 2] - reference[:, 5])
        np.testing.assert_array_equal(runs.output[i], reference[:, 3])
        np.testing.assert_array_equal(runs.forcing[i], reference[:, 4])


def test_cphs_comma_string_columns_and_constant_ref(cphs_dir):
    so = sorted((cphs_dir / "dp").glob("*_so_*.csv"))[0]
    runs = load_runs(so, input="ref-q", output="dq", columns="time,realtime,ref,inp,dis,q,dq")
    reference = np.loadtxt(so, delimiter=",", comments="#")
    np.testing.assert_array_equal(runs.output[0], reference[:, 6])
    # ref is identically zero in these recordings: as a forcing it carries nothing
    with pytest.raises(DataError) as excinfo:
        load_runs(so, input="ref - q", output="inp", forcing="ref", columns="time,realtime,ref,inp,dis,q,dq")
    assert so.name in message(excinfo) and "forcing 'ref' is constant" in message(excinfo)


# ---------------------------------------------------------------------------
# CSV variants give the values written


@pytest.mark.parametrize(
    "variant",
    [
        dict(sep=","),
        dict(sep=";"),
        dict(sep="\t"),
        dict(sep=",", newline="\r\n"),
        dict(sep=";", newline="\r\n", decimal=","),  # European spreadsheet
        dict(sep="\t", decimal=","),
        dict(sep=",", trailing=",,"),  # empty columns from a spreadsheet
        dict(sep=",", header="comment"),
        dict(sep=" "),
        dict(sep=",", newline="\r"),
    ],
)
def test_csv_variants_equal_the_values_written(tmp_path, variant):
    signals = make_signals()
    path = write(tmp_path / "run.csv", csv_text(signals, **variant))
    runs = load_one(path, forcing="r")
    np.testing.assert_array_equal(runs.input[0], signals["r"] - signals["y"])
    np.testing.assert_array_equal(runs.output[0], signals["u"])
    np.testing.assert_array_equal(runs.forcing[0], signals["r"])
    assert runs.dt == pytest.approx(DT, rel=1e-12)
    assert runs.names == ("run.csv",)


def test_byte_order_mark_and_utf16(tmp_path):
    signals = make_signals()
    text = csv_text(signals, sep="\t")
    a = load_one(write(tmp_path / "bom.csv", "\ufeff" + text))
    b = load_one(write(tmp_path / "wide.csv", text, encoding="utf-16"))
    for runs in (a, b):
        np.testing.assert_array_equal(runs.output[0], signals["u"])


def test_explicit_delimiter_and_bad_delimiter(tmp_path):
    signals = make_signals()
    path = write(tmp_path / "run.txt", csv_text(signals, sep=";"))
    runs = load_one(path, delimiter="semicolon")
    np.testing.assert_array_equal(runs.output[0], signals["u"])
    with pytest.raises(DataError) as excinfo:
        load_one(path, delimiter="|")
    assert "'|'" in message(excinfo) and "semicolon" in message(excinfo)


def test_case_insensitive_names_and_plain_t_column(tmp_path):
    signals = make_signals()
    signals = {"T": signals["time"], "Stick": signals["u"], "Err": signals["y"]}
    path = write(tmp_path / "run.csv", csv_text(signals))
    runs = load_runs(path, input="err", output="stick")
    np.testing.assert_array_equal(runs.input[0], signals["Err"])
    assert runs.dt == pytest.approx(DT, rel=1e-12)


def test_hyphenated_column_names(tmp_path):
    signals = make_signals()
    signals = {"time": signals["time"], "pitch-ref": signals["r"], "pitch": signals["y"], "stick": signals["u"]}
    path = write(tmp_path / "run.csv", csv_text(signals))
    runs = load_runs(path, input="pitch-ref - pitch", output="stick", forcing="pitch-ref")
    np.testing.assert_array_equal(runs.input[0], signals["pitch-ref"] - signals["pitch"])
    np.testing.assert_array_equal(runs.forcing[0], signals["pitch-ref"])


def test_dt_without_time_column(tmp_path):
    signals = make_signals()
    del signals["time"]
    path = write(tmp_path / "run.csv", csv_text(signals))
    runs = load_one(path, dt=0.05)
    assert runs.dt == 0.05
    np.testing.assert_array_equal(runs.output[0], signals["u"])


def test_headerless_file_with_columns(tmp_path):
    signals = make_signals()
    path = write(tmp_path / "run.csv", csv_text(signals, header="none"))
    runs = load_one(path, columns=["time", "u", "y", "r"])
    np.testing.assert_array_equal(runs.input[0], signals["r"] - signals["y"])


def test_text_column_is_fine_when_unused(tmp_path):
    signals = make_signals()
    lines = ["time,u,y,r,note"] + [",".join(repr(float(v)) for v in row) + ",ok" for row in zip(*signals.values())]
    runs = load_one(write(tmp_path / "run.csv", "\n".join(lines)))
    np.testing.assert_array_equal(runs.output[0], signals["u"])


# ---------------------------------------------------------------------------
# NPZ and MATLAB


def test_npz_round_trip(tmp_path):
    signals = make_signals()
    np.savez(tmp_path / "run.npz", **signals)
    runs = load_one(tmp_path / "run.npz", forcing="r")
    np.testing.assert_array_equal(runs.input[0], signals["r"] - signals["y"])
    np.testing.assert_array_equal(runs.forcing[0], signals["r"])
    assert runs.dt == pytest.approx(DT, rel=1e-12)


def test_npz_scalar_dt_and_column_matrix(tmp_path):
    signals = make_signals()
    np.savez(tmp_path / "a.npz", u=signals["u"], y=signals["y"], r=signals["r"], dt=0.01)
    assert load_one(tmp_path / "a.npz").dt == 0.01
    matrix = np.column_stack([signals["u"], signals["y"], signals["r"]])
    np.savez(tmp_path / "b.npz", data=matrix)
    runs = load_runs(tmp_path / "b.npz", input="data[2] - data[1]", output="data[0]", dt=0.01)
    np.testing.assert_array_equal(runs.input[0], signals["r"] - signals["y"])
    runs = load_runs(tmp_path / "b.npz", input="r - y", output="u", dt=0.01, columns=["u", "y", "r"])
    np.testing.assert_array_equal(runs.output[0], signals["u"])


def test_mat_round_trip(tmp_path):
    signals = make_signals()
    # MATLAB stores vectors as 1 x n (row) or n x 1 (column); both are squeezed
    scipy.io.savemat(tmp_path / "run.mat", {"time": signals["time"], "u": signals["u"][:, None],
                                            "y": signals["y"], "r": signals["r"], "label": "trial 1"})
    runs = load_one(tmp_path / "run.mat", forcing="r")
    np.testing.assert_array_equal(runs.input[0], signals["r"] - signals["y"])
    np.testing.assert_array_equal(runs.output[0], signals["u"])
    assert runs.dt == pytest.approx(DT, rel=1e-12)
    with pytest.raises(DataError) as excinfo:
        load_runs(tmp_path / "run.mat", input="e", output="u")
    text = message(excinfo)
    assert text.startswith("run.mat:") and "'e'" in text and "time, u, y, r" in text and "label" in text


def test_mat_matrix_with_columns(tmp_path):
    signals = make_signals()
    matrix = np.column_stack(list(signals.values()))  # [samples, 4]
    scipy.io.savemat(tmp_path / "run.mat", {"data": matrix})
    runs = load_one(tmp_path / "run.mat", columns="time,u,y,r")
    np.testing.assert_array_equal(runs.input[0], signals["r"] - signals["y"])
    assert runs.dt == pytest.approx(DT, rel=1e-12)


def test_mixed_folder_is_sorted_and_manifest_is_not_a_run(tmp_path):
    signals = make_signals()
    write(tmp_path / "b.csv", csv_text(signals))
    np.savez(tmp_path / "c.npz", **signals)
    scipy.io.savemat(tmp_path / "a.mat", signals)
    write(tmp_path / "README.md", "notes, not data")
    write(tmp_path / "runs.csv", "file,condition\na.mat,level\nb.csv,3g\nc.npz,3g\n")
    runs = load_one(tmp_path)
    assert runs.names == ("a.mat", "b.csv", "c.npz")
    assert runs.conditions == ("level", "3g", "3g")
    for i in range(3):
        np.testing.assert_array_equal(runs.output[i], signals["u"])


# ---------------------------------------------------------------------------
# manifest


def test_manifest_given_explicitly_with_relative_paths(tmp_path):
    signals = make_signals()
    (tmp_path / "data").mkdir()
    write(tmp_path / "data" / "one.csv", csv_text(signals))
    write(tmp_path / "data" / "two.csv", csv_text(make_signals(seed=1)))
    manifest = write(tmp_path / "conditions.csv", "# manifest\nfile;condition;pilot\ndata/two.csv;level;A\n"
                                                  "data/one.csv;3g;B\n")
    runs = load_one(tmp_path / "data", manifest=manifest)
    assert runs.names == ("one.csv", "two.csv")
    assert runs.conditions == ("3g", "level")


def test_one_manifest_for_several_folders(tmp_path):
    for folder, seed in (("pilot_a", 1), ("pilot_b", 2)):
        (tmp_path / folder).mkdir()
        write(tmp_path / folder / "run1.csv", csv_text(make_signals(seed=seed)))
    manifest = write(tmp_path / "runs.csv", "file,condition\npilot_a/run1.csv,3g\npilot_b/run1.csv,level\n")
    runs = load_one(tmp_path / "pilot_b", manifest=manifest)
    assert runs.names == ("run1.csv",) and runs.conditions == ("level",)
    write(tmp_path / "pilot_b" / "notes.md", "listed by mistake")
    write(manifest, "file,condition\npilot_b/run1.csv,level\npilot_b/notes.md,level\n")
    with pytest.raises(DataError) as excinfo:
        load_one(tmp_path / "pilot_b", manifest=manifest)
    assert message(excinfo).startswith("pilot_b/notes.md:") and "not loaded" in message(excinfo)


def test_run_missing_from_manifest(tmp_path):
    signals = make_signals()
    write(tmp_path / "one.csv", csv_text(signals))
    write(tmp_path / "two.csv", csv_text(signals))
    write(tmp_path / "runs.csv", "file,condition\none.csv,3g\n")
    with pytest.raises(DataError) as excinfo:
        load_one(tmp_path)
    text = message(excinfo)
    assert text.startswith("two.csv:") and "not listed in the manifest" in text and "runs.csv" in text


def test_manifest_entry_without_file(tmp_path):
    write(tmp_path / "one.csv", csv_text(make_signals()))
    write(tmp_path / "runs.csv", "file,condition\none.csv,3g\nghost.csv,level\n")
    with pytest.raises(DataError) as excinfo:
        load_one(tmp_path)
    text = message(excinfo)
    assert text.startswith("ghost.csv:") and "does not exist" in text and "line 3" in text


def test_manifest_line_without_a_condition_is_refused(tmp_path):
    write(tmp_path / "one.csv", csv_text(make_signals()))
    write(tmp_path / "two.csv", csv_text(make_signals()))
    write(tmp_path / "runs.csv", "file,condition\none.csv,3g\ntwo.csv,\n")
    with pytest.raises(DataError) as excinfo:
        load_one(tmp_path)
    assert message(excinfo).endswith("runs.csv: line 3 gives 'two.csv' no condition in column 'condition'; "
                                     "name one: the manifest gives every run its condition")


def test_manifest_needs_file_and_condition_columns(tmp_path):
    write(tmp_path / "one.csv", csv_text(make_signals()))
    write(tmp_path / "runs.csv", "name,label\none.csv,3g\n")
    with pytest.raises(DataError) as excinfo:
        load_one(tmp_path)
    assert "runs.csv" in message(excinfo) and "'file' and 'condition'" in message(excinfo)
    # a column named twice was read from its first occurrence, silently
    for header, twice in (("file,condition,condition", "condition"), ("file,condition,File", "file")):
        write(tmp_path / "runs.csv", f"{header}\none.csv,3g,level\n")
        with pytest.raises(DataError, match=rf"runs\.csv: the manifest's header .* names the column '{twice}' 2 "
                                            "times"):
            load_one(tmp_path)


def test_glob_uses_the_matched_manifest(tmp_path):
    write(tmp_path / "one.csv", csv_text(make_signals(seed=1)))
    write(tmp_path / "two.csv", csv_text(make_signals(seed=2)))
    write(tmp_path / "runs.csv", "file,condition\r\none.csv,level\r\ntwo.csv,3g\r\n")
    runs = load_one(str(tmp_path / "*.csv"))
    assert runs.names == ("one.csv", "two.csv") and runs.conditions == ("level", "3g")
    np.testing.assert_array_equal(runs.output[1], make_signals(seed=2)["u"])


# ---------------------------------------------------------------------------
# unequal lengths


def test_unequal_lengths_are_padded_and_masked(tmp_path):
    long, short = make_signals(n=80, seed=1), make_signals(n=40, seed=2)
    write(tmp_path / "a_long.csv", csv_text(long))
    write(tmp_path / "b_short.csv", csv_text(short))
    runs = load_one(tmp_path, forcing="r")
    assert runs.input.shape == (2, 80)
    np.testing.assert_array_equal(runs.lengths, [80, 40])
    np.testing.assert_array_equal(runs.mask[1], np.arange(80) < 40)
    np.testing.assert_array_equal(runs.output[1, :40], short["u"])
    np.testing.assert_array_equal(runs.output[1, 40:], np.full(40, short["u"][-1]))
    np.testing.assert_array_equal(runs.output[0], long["u"])
    alone = runs.select(1)
    np.testing.assert_array_equal(alone.input[0], short["r"] - short["y"])


def test_list_keeps_order_and_names_relative(tmp_path):
    (tmp_path / "p1").mkdir()
    (tmp_path / "p2").mkdir()
    a = write(tmp_path / "p1" / "x.csv", csv_text(make_signals(seed=1)))
    b = write(tmp_path / "p2" / "x.csv", csv_text(make_signals(seed=2)))
    runs = load_one([b, str(a)])
    assert runs.names == ("p2/x.csv", "p1/x.csv")
    np.testing.assert_array_equal(runs.output[0], make_signals(seed=2)["u"])


# ---------------------------------------------------------------------------
# bad input: one message naming the file and the column


def bad_csv(tmp_path, name="bad.csv", **changes):
    signals = make_signals()
    for column, (index, value) in changes.items():
        signals[column] = signals[column].copy()
        signals[column][index] = value
    return write(tmp_path / name, csv_text(signals))


def test_missing_file(tmp_path):
    with pytest.raises(DataError) as excinfo:
        load_one(tmp_path / "nope.csv")
    assert "nope.csv" in message(excinfo) and "not found" in message(excinfo)
    good = write(tmp_path / "good.csv", csv_text(make_signals()))
    with pytest.raises(DataError) as excinfo:
        load_one([good, tmp_path / "gone.csv"])
    assert "gone.csv" in message(excinfo) and "not found" in message(excinfo)


def test_unknown_column_lists_available(tmp_path):
    path = write(tmp_path / "run.csv", csv_text(make_signals()))
    with pytest.raises(DataError) as excinfo:
        load_runs(path, input="ref - y", output="u")
    text = message(excinfo)
    assert text.startswith("run.csv:") and "no column 'ref'" in text and "input 'ref - y'" in text
    assert "available columns: time, u, y, r" in text


@pytest.mark.parametrize("value, kind", [(np.nan, "NaN"), (np.inf, "inf"), (-np.inf, "inf")])
def test_non_finite_sample(tmp_path, value, kind):
    path = bad_csv(tmp_path, y=(17, value))
    with pytest.raises(DataError) as excinfo:
        load_one(path)
    text = message(excinfo)
    # 2 comment lines + header: sample 17 is on line 21
    assert text.startswith("bad.csv:") and "column 'y'" in text and f"is {kind} at sample 17 (line 21)" in text


def test_empty_and_text_cells(tmp_path):
    signals = make_signals()
    lines = csv_text(signals).splitlines()
    lines[3 + 5] = lines[3 + 5].replace(repr(float(signals["u"][5])), "")
    path = write(tmp_path / "empty.csv", "\n".join(lines))
    with pytest.raises(DataError) as excinfo:
        load_one(path)
    assert "empty.csv" in message(excinfo) and "column 'u'" in message(excinfo) and "sample 5 (line 9)" in message(excinfo)
    lines = csv_text(signals).splitlines()
    lines[3 + 7] = lines[3 + 7].replace(repr(float(signals["u"][7])), "n/a")
    path = write(tmp_path / "text.csv", "\n".join(lines))
    with pytest.raises(DataError) as excinfo:
        load_one(path)
    assert "text.csv" in message(excinfo) and "'n/a'" in message(excinfo) and "not a number" in message(excinfo)


def test_non_uniform_time_names_worst_sample(tmp_path):
    signals = make_signals()
    signals["time"][30:] += DT  # a lost sample: the step into sample 30 is 2 dt
    path = write(tmp_path / "gap.csv", csv_text(signals))
    with pytest.raises(DataError) as excinfo:
        load_one(path)
    text = message(excinfo)
    assert text.startswith("gap.csv:") and "column 'time'" in text and "not uniform" in text
    # 2 comment lines + header: sample 30 is on line 34; its step 2 dt against the mean step 64/63 dt
    # (64 steps of time in 63 intervals) is 2*63/64 - 1 = 96.875 % too long
    assert "step to sample 30 (line 34) is 0.04 s" in text and "96.9 %" in text
    assert f"mean step {DT * 64 / 63:.9g} s" in text
    assert "rounded" not in text  # 2-decimal rounding cannot explain a whole lost sample


def test_non_increasing_time(tmp_path):
    path = bad_csv(tmp_path, time=(30, 28 * DT))
    with pytest.raises(DataError) as excinfo:
        load_one(path)
    text = message(excinfo)
    assert "bad.csv" in text and "does not increase at sample 30" in text


def test_rounded_time_is_reported_and_accepted_with_dt(tmp_path):
    signals = make_signals()
    signals["time"] = np.arange(N) / 60  # 60 Hz, then rounded by a spreadsheet to 3 decimals
    lines = ["time,u,y,r"] + [f"{t:.3f}," + ",".join(repr(float(v)) for v in (u, y, r))
                              for t, u, y, r in zip(*signals.values())]
    path = write(tmp_path / "resaved.csv", "\r\n".join(lines))
    with pytest.raises(DataError) as excinfo:
        load_one(path)
    text = message(excinfo)
    assert text.startswith("resaved.csv:") and "not uniform" in text and "rounded to 3 decimal" in text
    runs = load_one(path, dt=1 / 60)
    assert runs.dt == 1 / 60
    np.testing.assert_array_equal(runs.output[0], signals["u"])
    with pytest.raises(DataError) as excinfo:
        load_one(path, dt=1 / 50)
    assert "resaved.csv" in message(excinfo) and "dt=0.02" in message(excinfo)


def test_rounding_that_stalls_time_is_reported(tmp_path):
    signals = make_signals()
    signals["time"] = np.arange(N) * 0.004  # 250 Hz written with 2 decimals: repeated time values
    lines = ["time;u;y;r"] + [f"{t:.2f};" + ";".join(repr(float(v)) for v in (u, y, r))
                              for t, u, y, r in zip(*signals.values())]
    path = write(tmp_path / "coarse.csv", "\n".join(lines))
    with pytest.raises(DataError) as excinfo:
        load_one(path)
    text = message(excinfo)
    # 0.000 -> 0.00 and 0.004 -> 0.00: sample 1 (line 3, after the header) repeats sample 0
    assert text.startswith("coarse.csv:") and "does not increase at sample 1 (line 3)" in text
    assert "rounded to 2 decimal" in text
    assert load_one(path, dt=0.004).dt == 0.004


def test_time_column_and_dt_must_agree(tmp_path):
    path = write(tmp_path / "run.csv", csv_text(make_signals()))
    with pytest.raises(DataError) as excinfo:
        load_one(path, dt=0.021)
    assert "run.csv" in message(excinfo) and "'time'" in message(excinfo) and "dt=0.021" in message(excinfo)
    assert load_one(path, dt=DT).dt == DT


def test_no_time_column_and_no_dt(tmp_path):
    signals = make_signals()
    del signals["time"]
    path = write(tmp_path / "run.csv", csv_text(signals))
    with pytest.raises(DataError) as excinfo:
        load_one(path)
    assert message(excinfo).startswith("run.csv:") and "no time column" in message(excinfo) and "dt=" in message(excinfo)


def test_runs_with_different_dt(tmp_path):
    write(tmp_path / "a.csv", csv_text(make_signals()))
    write(tmp_path / "b.csv", csv_text(make_signals()))
    slow = make_signals()
    slow["time"] = slow["time"] * 2
    write(tmp_path / "c.csv", csv_text(slow))
    with pytest.raises(DataError) as excinfo:
        load_one(tmp_path)
    text = message(excinfo)
    assert text.startswith("c.csv:") and "0.04" in text and "0.02" in text and "a.csv" in text


@pytest.mark.parametrize("role", ["input", "output", "forcing"])
def test_constant_signal(tmp_path, role):
    signals = make_signals()
    signals["flat"] = np.full(N, 2.5)
    path = write(tmp_path / "run.csv", csv_text(signals))
    kw = dict(input="r - y", output="u", forcing="r")
    kw[role] = "flat"
    with pytest.raises(DataError) as excinfo:
        load_runs(path, **kw)
    assert message(excinfo).startswith("run.csv:") and f"{role} 'flat' is constant" in message(excinfo)
    assert "2.5" in message(excinfo)


def test_too_few_samples(tmp_path):
    path = write(tmp_path / "short.csv", csv_text(make_signals(n=MIN_SAMPLES - 1)))
    with pytest.raises(DataError) as excinfo:
        load_one(path)
    assert message(excinfo).startswith("short.csv:") and f"{MIN_SAMPLES - 1} samples" in message(excinfo)
    assert len(load_one(write(tmp_path / "ok.csv", csv_text(make_signals(n=MIN_SAMPLES))))) == 1


def test_header_with_fewer_names_than_values(tmp_path):
    signals = make_signals()
    text = csv_text(signals).replace("time,u,y,r\n", "time,u,y\n")
    path = write(tmp_path / "short_header.csv", text)
    with pytest.raises(DataError) as excinfo:
        load_runs(path, input="y", output="u")
    text = message(excinfo)
    assert text.startswith("short_header.csv:") and "3 names" in text and "4 values" in text and "columns=" in text


def test_column_with_values_but_no_name(tmp_path):
    signals = make_signals()
    text = csv_text(signals).replace("time,u,y,r\n", "time,,y,r\n")
    path = write(tmp_path / "blank_name.csv", text)
    with pytest.raises(DataError) as excinfo:
        load_runs(path, input="y", output="r")
    assert "blank_name.csv" in message(excinfo) and "column 2 has values but no name" in message(excinfo)
    runs = load_runs(path, input="y", output="u", columns=["time", "u", "y", "r"])
    np.testing.assert_array_equal(runs.output[0], signals["u"])


def test_stray_value_in_one_row_names_its_line(tmp_path):
    lines = csv_text(make_signals()).splitlines()
    lines[3 + 40] += ",7.0"
    path = write(tmp_path / "stray.csv", "\n".join(lines))
    with pytest.raises(DataError) as excinfo:
        load_one(path)
    text = message(excinfo)
    assert text.startswith("stray.csv:") and "4 names" in text and "5 values (line 44)" in text


def test_duplicate_column_name_is_ambiguous_when_used(tmp_path):
    signals = make_signals()
    text = csv_text(signals).replace("time,u,y,r\n", "time,u,y,u\n")
    path = write(tmp_path / "dupe.csv", text)
    runs = load_runs(path, input="y", output="time")  # the duplicated name is not used: fine
    np.testing.assert_array_equal(runs.input[0], signals["y"])
    with pytest.raises(DataError) as excinfo:
        load_runs(path, input="y", output="u")
    assert "dupe.csv" in message(excinfo) and "'u'" in message(excinfo) and "ambiguous" in message(excinfo)


def test_no_header_needs_columns(tmp_path):
    path = write(tmp_path / "bare.csv", csv_text(make_signals(), header="none"))
    with pytest.raises(DataError) as excinfo:
        load_one(path)
    assert "bare.csv" in message(excinfo) and "no header" in message(excinfo) and "4 names" in message(excinfo)
    with pytest.raises(DataError) as excinfo:
        load_one(path, columns=["time", "u", "y"])
    assert "columns= gives 3 names" in message(excinfo) and "4 values" in message(excinfo)


def test_empty_folder_and_glob(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError) as excinfo:
        load_one(tmp_path / "empty")
    assert "no .csv" in message(excinfo)
    with pytest.raises(DataError) as excinfo:
        load_one(str(tmp_path / "*.npz"))
    assert "no .csv" in message(excinfo) and "*.npz" in message(excinfo)


def test_spreadsheet_file_in_folder_is_reported(tmp_path):
    write(tmp_path / "a.csv", csv_text(make_signals()))
    write(tmp_path / "b.xlsx", "not really")
    with pytest.raises(DataError) as excinfo:
        load_one(tmp_path)
    assert message(excinfo).startswith("b.xlsx:") and "export" in message(excinfo)


def test_a_folders_text_and_compressed_files_are_reported_not_dropped(tmp_path):
    # a folder reads .csv, .tsv, .npz and .mat; its .txt, .dat and .gz files used to be left out
    # without a word (three of five runs loaded)
    signals = make_signals()
    for name in ("a.csv", "b.txt", "c.dat", "README.txt"):
        write(tmp_path / name, csv_text(signals) if name != "README.txt" else "notes, not data")
    (tmp_path / "d.csv.gz").write_bytes(gzip.compress(csv_text(signals).encode()))
    with pytest.raises(DataError) as excinfo:
        load_one(tmp_path)
    assert message(excinfo).startswith("b.txt: a folder's .txt files are not read")
    assert "and 2 more bad file(s): c.dat, d.csv.gz" in message(excinfo)
    runs, skipped = load_runs_report(tmp_path, input="r - y", output="u", skip_bad=True)
    assert runs.names == ("a.csv",)
    assert [(s.file, s.reason.split(";")[0]) for s in skipped] == [
        ("b.txt", "a folder's .txt files are not read (only .csv, .tsv, .npz and .mat)"),
        ("c.dat", "a folder's .dat files are not read (only .csv, .tsv, .npz and .mat)"),
        ("d.csv.gz", "compressed files (.gz) are not read")]
    runs = load_one(str(tmp_path / "[abc].*"))  # a glob names its files: .txt and .dat are read
    assert runs.names == ("a.csv", "b.txt", "c.dat")
    with pytest.raises(DataError) as excinfo:  # a file named in a list, too (was "unsupported file type")
        load_one([tmp_path / "a.csv", tmp_path / "d.csv.gz"])
    assert message(excinfo).startswith("d.csv.gz: compressed files (.gz) are not read; decompress it")
    (tmp_path / "d.csv.gz").unlink()
    assert load_one(str(tmp_path / "*")).names == ("a.csv", "b.txt", "c.dat")  # but never README.txt
    for i in range(3):
        np.testing.assert_array_equal(runs.output[i], signals["u"])


# ---------------------------------------------------------------------------
# skip_bad


def test_skip_bad_lists_every_skipped_file(tmp_path):
    good = make_signals()
    write(tmp_path / "a_good.csv", csv_text(good))
    bad_csv(tmp_path, name="b_nan.csv", y=(3, np.nan))
    write(tmp_path / "c_short.csv", csv_text(make_signals(n=5)))
    with pytest.raises(DataError) as excinfo:
        load_one(tmp_path)
    assert message(excinfo).startswith("b_nan.csv:") and "1 more bad file(s): c_short.csv" in message(excinfo)

    with pytest.warns(SkippedFilesWarning) as record:
        runs = load_one(tmp_path, skip_bad=True)
    assert runs.names == ("a_good.csv",)
    np.testing.assert_array_equal(runs.output[0], good["u"])
    text = str(record[0].message)
    assert "skipped 2" in text and "b_nan.csv: column 'y'" in text and "c_short.csv: has 5 samples" in text

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        runs, skipped = load_runs_report(tmp_path, input="r - y", output="u", skip_bad=True)
    assert [s.file for s in skipped] == ["b_nan.csv", "c_short.csv"]
    assert isinstance(skipped[0], SkippedFile) and "NaN at sample 3" in skipped[0].reason
    assert runs.n_runs == 1


def test_skip_bad_with_nothing_left(tmp_path):
    bad_csv(tmp_path, name="only.csv", u=(0, np.inf))
    with pytest.raises(DataError) as excinfo:
        load_one(tmp_path, skip_bad=True)
    assert "no usable runs" in message(excinfo) and "only.csv" in message(excinfo)


def test_whitespace_row_with_a_missing_value_is_refused(tmp_path):
    # "t u y r" with u missing on one row would read y as u and r as y: refused, naming the line
    text = csv_text(make_signals(), sep=" ").splitlines()
    cells = text[10].split()
    text[10] = " ".join(cells[:1] + cells[2:])
    path = write(tmp_path / "spaces.txt", "\n".join(text) + "\n")
    with pytest.raises(DataError) as excinfo:
        load_one(path)
    assert message(excinfo).startswith("spaces.txt: line 11 has 3 values but other rows have 4")
    assert load_one(write(tmp_path / "full.txt", csv_text(make_signals(), sep=" "))).n_samples == N


def test_exact_time_with_a_lost_sample_is_refused_even_with_dt(tmp_path):
    # 100 Hz written with 2 decimals is exact: a step of 0.02 s is a lost sample, which the
    # 2-decimal rounding cannot explain, dt= or not
    signals = make_signals()
    signals["time"] = np.r_[np.arange(30), np.arange(31, N + 1)] * 0.01
    lines = ["time,u,y,r"] + [f"{t:.2f}," + ",".join(repr(float(v)) for v in (u, y, r))
                              for t, u, y, r in zip(*signals.values())]
    path = write(tmp_path / "gap.csv", "\n".join(lines))
    with pytest.raises(DataError) as excinfo:
        load_one(path, dt=0.01)
    text = message(excinfo)
    assert text.startswith("gap.csv:") and "0.02 s into sample 30 (line 32)" in text and "missing or repeated" in text


def test_npz_columns_that_clash_with_a_variable_are_refused(tmp_path):
    signals = make_signals()
    matrix = np.column_stack([signals["u"], signals["y"], signals["r"]])
    np.savez(tmp_path / "a.npz", time=signals["time"], data=matrix)
    with pytest.raises(DataError) as excinfo:
        load_runs(tmp_path / "a.npz", input="y", output="u", columns=["time", "u", "y"])
    assert message(excinfo).startswith("a.npz: columns= names ['time']")


def test_a_run_at_another_sample_time_is_named_and_the_majority_kept(tmp_path):
    for name in ("a.csv", "b.csv"):
        write(tmp_path / name, csv_text(make_signals()))
    fast = make_signals()
    fast["time"] = np.arange(N) * DT / 2
    write(tmp_path / "c_fast.csv", csv_text(fast))
    with pytest.raises(DataError) as excinfo:
        load_one(tmp_path)
    assert message(excinfo).startswith(f"c_fast.csv: sample time {DT / 2:.9g} s differs from {DT:.9g} s of a.csv "
                                       "(and 1 other run(s))")
    with pytest.warns(SkippedFilesWarning):
        runs = load_one(tmp_path, skip_bad=True)
    assert runs.names == ("a.csv", "b.csv") and runs.dt == pytest.approx(DT)


def test_runs_refuse_a_mask_with_a_hole_and_a_non_finite_real_sample():
    # Every method reads a run's real samples as its first `lengths` samples: a mask with a hole
    # let the Fourier fit read masked-out junk (-0.4 dB for 6.0), and one NaN real sample made
    # its coefficients NaN without a word.
    u = np.sin(np.arange(50) * 0.1)[None].repeat(2, 0)
    base = dict(input=u, output=2 * u, dt=0.1, names=("a", "b"), conditions=("", ""))
    holed = np.ones(u.shape, bool)
    holed[1, 10] = False
    with pytest.raises(DataError, match="run 'b': the mask .* sample 10 is masked out before a real one"):
        Runs(mask=holed, **base)
    output = 2 * u
    output[0, 7] = np.inf
    with pytest.raises(DataError, match=r"run 'a': column 'output' is inf at sample 7 \(t = 0\.7 s\)"):
        Runs(**{**base, "output": output})
    padded = np.arange(50)[None].repeat(2, 0) < np.array([[50], [40]])
    padding = u.copy()
    padding[1, 45] = np.nan  # past run b's end: padding, not data
    runs = Runs(mask=padded, **{**base, "input": padding})
    assert runs.lengths.tolist() == [50, 40]
    assert np.all(runs.input[1, 40:] == u[1, 39])  # padding becomes the last real value, as stack_runs pads


def test_stack_runs_neither_cuts_nor_pads_a_run_to_fit_its_own_signals():
    # an output 10 samples longer than its input was cut to the input's 80; one 40 shorter was
    # padded and its copies marked real; a forcing given for one run of two was dropped for both;
    # names="ab" became ('a', 'b')
    u = np.sin(np.arange(100) * 0.1)
    one = lambda n_in, n_out, **more: dict(input=u[:n_in], output=2 * u[:n_out], **more)
    base = dict(dt=0.1, names=("a", "b"), conditions=("", ""))
    cases = [
        ([one(80, 90), one(100, 100)], base, r"run 'a': its signals differ in length \(input 80, output 90 samples\)"),
        ([one(100, 100), one(100, 60)], base, r"run 'b': its signals differ in length \(input 100, output 60"),
        ([one(100, 100, forcing=u), one(100, 100)], base, "run 'b' has no forcing while other runs have one"),
        ([one(100, 100), one(100, 100)], dict(base, names="ab"), "names must be a sequence .* not the single string"),
        ([one(100, 100), one(0, 0)], base, r"run 'b': input must be 1-D with at least one sample; got shape \(0,\)"),
        ([], dict(base, names=(), conditions=()), "no runs to stack"),
    ]
    for signals, keywords, message in cases:
        with pytest.raises(DataError, match=message):
            stack_runs(signals, **keywords)
    runs = stack_runs([one(100, 100, forcing=u), one(60, 60, forcing=u[:60].astype(object))], **base)
    assert runs.lengths.tolist() == [100, 60] and runs.forcing is not None  # numbers held as objects too
    np.testing.assert_array_equal(runs.output[1, :60], 2 * u[:60])


def test_runs_refuse_what_numpy_would_quietly_convert():
    # each was accepted and read as something else: a string of conditions as one per
    # character, complex samples as their real part, the mask string "False" as True
    u = np.sin(np.arange(50) * 0.1)[None].repeat(2, 0)
    base = dict(input=u, output=2 * u, dt=0.1, names=("a", "b"), conditions=("3g", "3g"))
    cases = [
        (dict(conditions="3g"), "conditions must be a sequence with one label per run, not the single string '3g'"),
        (dict(names="ab"), "names must be a sequence with one label per run, not the single string 'ab'"),
        (dict(input=u + 1j * u), r"input is complex \(complex128\); samples must be real numbers"),
        (dict(output=np.full(u.shape, "1.0")), "output must hold numbers, got dtype <U3"),
        (dict(mask=np.full(u.shape, "False")), "mask must be boolean .* got dtype <U5"),
        (dict(mask=np.full(u.shape, 0.5)), "mask must be boolean .* got dtype float64"),
        (dict(input=u[None], output=2 * u[None]), r"input has shape \(1, 2, 50\); it must be \[runs, samples\]"),
        (dict(dt="0.1"), "dt must be a positive number of seconds, got '0.1'"),
        (dict(input=np.zeros((0, 50)), output=np.zeros((0, 50)), names=(), conditions=()), "no runs or no samples"),
        (dict(conditions=None), "conditions must be a sequence with one label per run, got None"),  # a TypeError
        (dict(mask=np.arange(50)[None].repeat(2, 0) < np.array([[50], [0]])),
         "run 'b': the mask marks none of its samples real"),  # was accepted: a run of 0 samples
    ]
    for change, message in cases:
        with pytest.raises(DataError, match=message):
            Runs(**{**base, **change})
    runs = Runs(mask=np.ones(u.shape, int), **base)  # 0/1 integers are a mask
    assert runs.lengths.tolist() == [50, 50]
    with pytest.raises(DataError, match=r"select\(\[\]\) selects none of the 2 runs"):
        runs.select([])


def test_a_time_window_keeps_exactly_its_samples_and_refuses_what_a_run_lacks():
    # Runs.between(start, stop): samples k with start <= k dt < stop, against NumPy slicing
    rng = np.random.default_rng(3)
    long, short = rng.standard_normal((3, 40)), rng.standard_normal((3, 25))
    runs = stack_runs([dict(input=x[0], output=x[1], forcing=x[2]) for x in (long, short)], dt=0.25,
                      names=["long", "short"], conditions=["a", "b"])
    window = runs.between(1.0, 5.1)  # k = 4 .. 20
    for column, k in (("input", 0), ("output", 1), ("forcing", 2)):
        np.testing.assert_array_equal(getattr(window, column), np.stack([long[k, 4:21], short[k, 4:21]]))
    assert window.dt == 0.25 and window.names == ("long", "short") and window.conditions == ("a", "b")
    to_end = runs.between(2.0)  # each run to its own end: k = 8 .. 39 and 8 .. 24
    np.testing.assert_array_equal(to_end.lengths, [32, 17])
    np.testing.assert_array_equal(to_end.output[1, :17], short[1, 8:])
    np.testing.assert_array_equal(to_end.select([1]).input, runs.select([1]).input[:, 8:])
    with pytest.raises(DataError, match=r"run 'short' has 25 samples \(6\.25 s\), but the window 1-7 s needs 28"):
        runs.between(1.0, 7.0)  # not cut short silently
    with pytest.raises(DataError, match="run 'short': the window from 6.25 s holds none of its 25 samples"):
        runs.between(6.25)
    with pytest.raises(DataError, match="stop must be a time after its start"):
        runs.between(3.0, 3.0)
    with pytest.raises(DataError, match="start must be a time >= 0"):
        runs.between(-1.0, 3.0)


def test_a_header_longer_than_the_rows_is_refused_not_shifted(tmp_path):
    # a whitespace header "time (s) u y r" splits into 5 names over 4 values: u used to load y's column
    signals = make_signals()
    lines = ["time (s) u y r"] + [" ".join(repr(float(v)) for v in row) for row in zip(*signals.values())]
    write(tmp_path / "spaced.txt", "\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"spaced\.txt: the header \(line 1: 'time \(s\) u y r'\) has 5 names but "
                                        r"the rows have 4 values \(line 2\); columns are never shifted"):
        load_one(tmp_path / "spaced.txt", delimiter=" ")
    text = csv_text(signals).replace("time,u,y,r", "index,time,u,y,r")
    write(tmp_path / "indexed.csv", text)
    with pytest.raises(DataError, match="has 5 names but the rows have 4 values"):
        load_one(tmp_path / "indexed.csv")


def test_a_first_row_with_one_text_cell_is_data_not_a_header(tmp_path):
    # "NA" in an unused column of the first row made it a header: columns= then dropped sample 0
    signals = make_signals()
    lines = csv_text(signals, header="comment").splitlines()
    lines[3] = lines[3].rsplit(",", 1)[0] + ",NA"  # the first data row's r
    write(tmp_path / "na.csv", "\n".join(lines) + "\n")
    for columns in (None, "time,u,y,r"):
        runs = load_runs(tmp_path / "na.csv", input="u", output="y", columns=columns)
        assert runs.lengths.tolist() == [N]
        np.testing.assert_array_equal(runs.input[0], signals["u"])


def test_several_manifests_in_one_selection_are_refused(tmp_path):
    for folder, condition in (("dp", "fast"), ("ef", "slow")):
        (tmp_path / folder).mkdir()
        write(tmp_path / folder / "run1.csv", csv_text(make_signals()))
        write(tmp_path / folder / "runs.csv", f"file,condition\nrun1.csv,{condition}\n")
    assert load_one(tmp_path / "dp").conditions == ("fast",)
    with pytest.raises(DataError, match=r"2 manifests \(.*dp/runs\.csv, .*ef/runs\.csv\) are among the files"):
        load_one(str(tmp_path / "*" / "*.csv"))  # the conditions were dropped without a word


def test_a_manifest_row_wider_than_its_header_is_refused(tmp_path):
    for name in ("a.csv", "b.csv"):
        write(tmp_path / name, csv_text(make_signals()))
    write(tmp_path / "runs.csv", "file,condition\na.csv,gain 1, delay 0.1\nb.csv,gain 1, delay 0.3\n")
    with pytest.raises(DataError, match="line 2 has 3 cells but the header has 2; .* must be quoted"):
        load_one(tmp_path)  # both used to be condition 'gain 1'
    write(tmp_path / "runs.csv", 'file,condition\na.csv,"gain 1, delay 0.1"\nb.csv,"gain 1, delay 0.3"\n')
    assert load_one(tmp_path).conditions == ("gain 1, delay 0.1", "gain 1, delay 0.3")


def test_every_pair_of_runs_kept_shares_the_sample_time(tmp_path):
    # steps 0.01, 0.0100095, 0.010019: each of the outer two is within 0.1 % of the middle one,
    # but not of each other (0.19 %), and all three used to be accepted together
    for name, step in (("a.csv", 0.01), ("b.csv", 0.0100095), ("c.csv", 0.010019)):
        signals = make_signals()
        signals["time"] = np.arange(N) * step
        write(tmp_path / name, csv_text(signals))
    with pytest.raises(DataError, match=r"c\.csv: sample time 0\.010019 s differs from 0\.01 s of a\.csv \(and 1 "
                                        r"other run\(s\)\) by more than 0\.1 %"):
        load_one(tmp_path)


def test_an_unused_longer_npz_variable_is_no_problem_and_a_used_one_is_named(tmp_path):
    signals = make_signals()
    np.savez(tmp_path / "run.npz", **signals, raw_1khz=np.zeros(10 * N))  # used to refuse the file
    runs = load_one(tmp_path / "run.npz")
    np.testing.assert_array_equal(runs.output[0], signals["u"])
    np.savez(tmp_path / "run.npz", **{**signals, "u": signals["u"][:-1]})
    with pytest.raises(DataError, match=rf"variable 'u' \(output 'u'\) has {N - 1} samples but 'r' \(input 'r - y'\) "
                                        rf"has {N}"):
        load_one(tmp_path / "run.npz")


def test_a_comma_beside_decimal_points_is_refused_as_ambiguous(tmp_path):
    # tab-separated, decimal points, and a pixel count written 1,017: it loaded as 1.017
    signals = make_signals()
    lines = ["time\tu\ty\tr"] + [f"{float(t)!r}\t{float(u)!r}\t{float(y)!r}\t{1017 + k:,}" for k, (t, u, y) in
                                 enumerate(zip(signals["time"], signals["u"], signals["y"]))]
    write(tmp_path / "px.tsv", "\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"px\.tsv: line 2 writes '1,017' and line 2 writes '0\.0': the decimal mark "
                                        "is ambiguous"):
        load_one(tmp_path / "px.tsv")


def test_a_windows_encoded_comment_is_read_as_such(tmp_path):
    # cp1252's '…' is byte 0x85, which Latin-1 reads as U+0085, a line end to str.splitlines:
    # the header line was split and the columns named "see", "notes"
    signals = make_signals()
    text = csv_text(signals, header="comment").replace("# recorded by a test", "# pilot 49 – run 3… see notes")
    write(tmp_path / "win.csv", text, encoding="cp1252")
    runs = load_one(tmp_path / "win.csv")
    np.testing.assert_array_equal(runs.output[0], signals["u"])


def test_a_broken_link_in_a_folder_is_reported_not_dropped(tmp_path):
    write(tmp_path / "a.csv", csv_text(make_signals()))
    (tmp_path / "b.csv").symlink_to(tmp_path / "elsewhere" / "b.csv")
    with pytest.raises(DataError, match=r"b\.csv: a broken link \(to .*elsewhere/b\.csv, which does not exist\)"):
        load_one(tmp_path)  # used to load a.csv alone without a word


def test_a_first_row_of_numbers_with_an_empty_cell_is_not_read_as_a_sample(tmp_path):
    # pandas' DataFrame(array).to_csv() writes the header ",0,1,2" and an index column: with
    # columns= and dt= that header was read as a sample 0 that is not one
    signals = make_signals()
    rows = [f"{k},{float(u)!r},{float(y)!r},{float(r)!r}"
            for k, (u, y, r) in enumerate(zip(*(signals[c] for c in ("u", "y", "r"))))]
    write(tmp_path / "frame.csv", ",0,1,2\n" + "\n".join(rows) + "\n")
    with pytest.raises(DataError, match=r"frame\.csv: line 1 \(',0,1,2'\) has no value in column 1, which every "
                                        "other row fills: a header of numbers"):
        load_runs(tmp_path / "frame.csv", input="u", output="y", columns="index,u,y,r", dt=DT)
    write(tmp_path / "frame.csv", "\n".join(rows) + "\n")  # the header row deleted: loads
    runs = load_runs(tmp_path / "frame.csv", input="u", output="y", columns="index,u,y,r", dt=DT)
    np.testing.assert_array_equal(runs.input[0], signals["u"])


def test_a_first_row_counting_the_columns_is_not_read_as_a_sample(tmp_path):
    # pandas' DataFrame(array).to_csv(index=False) writes the header "0,1,2": with columns= and
    # dt= it was read as a sample (u = 0, y = 1, r = 2) that is not one
    signals = make_signals()
    rows = [f"{float(u)!r},{float(y)!r},{float(r)!r}" for u, y, r in zip(*(signals[c] for c in ("u", "y", "r")))]
    for header in ("0,1,2", "1,2,3"):
        write(tmp_path / "frame.csv", header + "\n" + "\n".join(rows) + "\n")
        with pytest.raises(DataError, match=rf"frame\.csv: line 1 \('{header}'\) counts the columns, "
                                            rf"{header[0]} to {header[-1]}: a header of numbers"):
            load_runs(tmp_path / "frame.csv", input="u", output="y", columns="u,y,r", dt=DT)
    # over whole numbers (counts) too: it was read as a sample (u = 1, y = 2)
    counts = "\n".join(f"{k},{(13 * k) % 7},{k % 5}" for k in range(60))
    write(tmp_path / "counts.csv", "0,1,2\n" + counts)
    with pytest.raises(DataError, match=r"counts\.csv: line 1 \('0,1,2'\) counts the columns"):
        load_runs(tmp_path / "counts.csv", input="u", output="y", columns="k,u,y", dt=DT)
    # such a sample, under a header naming the columns, is a sample
    write(tmp_path / "counts.csv", "k,u,y\n0,1,2\n" + counts)
    runs = load_runs(tmp_path / "counts.csv", input="u", output="y", dt=DT)
    np.testing.assert_array_equal(runs.input[0][:3], [1.0, 0.0, 6.0])
    write(tmp_path / "frame.csv", "\n".join(rows) + "\n")  # the header row deleted: loads
    runs = load_runs(tmp_path / "frame.csv", input="u", output="y", columns="u,y,r", dt=DT)
    np.testing.assert_array_equal(runs.input[0], signals["u"])


def test_an_epoch_clock_to_the_millisecond_still_shows_a_lost_sample(tmp_path):
    # 60 Hz stamped by a Unix clock (t ~ 1.7e9 s) to 3 decimals: with dt= the rounding is
    # allowed, a lost sample is not (it was taken for rounding to whole seconds and loaded)
    signals = make_signals(400)
    t = 1.718e9 + np.arange(400) / 60.0
    rows = [f"{tk:.3f},{float(u)!r},{float(y)!r}" for tk, u, y in zip(t, signals["u"], signals["y"])]
    write(tmp_path / "clock.csv", "time,u,y\n" + "\n".join(rows) + "\n")
    runs = load_runs(tmp_path / "clock.csv", input="u", output="y", dt=1 / 60)
    np.testing.assert_array_equal(runs.input[0], signals["u"])
    write(tmp_path / "clock.csv", "time,u,y\n" + "\n".join(rows[:200] + rows[201:]) + "\n")
    with pytest.raises(DataError, match=r"clock\.csv: the time column 'time' does not follow k\*dt .* rounding to 3 "
                                        r"decimal\(s\)"):
        load_runs(tmp_path / "clock.csv", input="u", output="y", dt=1 / 60)


def test_a_first_row_of_numbers_and_text_is_neither_dropped_nor_guessed_with_columns(tmp_path):
    # no header, first sample with values missing ('NA'): with columns= it was taken for a
    # header (most cells text) and dropped, 99 samples of 100 and every sample shifted
    signals = make_signals(100)
    rows = [f"{float(t)!r},{float(u)!r},{float(y)!r}" for t, u, y in zip(signals["time"], signals["u"], signals["y"])]
    write(tmp_path / "gaps.csv", "0.0,NA,NA\n" + "\n".join(rows[1:]) + "\n")
    with pytest.raises(DataError, match=r"gaps\.csv: line 1 \('0\.0,NA,NA'\) holds numbers and text: a header"):
        load_runs(tmp_path / "gaps.csv", input="u", output="y", columns="time,u,y")
    write(tmp_path / "gaps.csv", "#\n" + "\n".join(rows) + "\n")  # filled: loads every sample
    runs = load_runs(tmp_path / "gaps.csv", input="u", output="y", columns="time,u,y")
    np.testing.assert_array_equal(runs.input[0], signals["u"])


def test_a_listed_file_in_a_subfolder_is_reported_not_left_out(tmp_path):
    # a folder load reads the files directly in it; one its manifest lists below it was
    # silently left out (the run fitted without it)
    signals = make_signals()
    (tmp_path / "q" / "sub").mkdir(parents=True)
    write(tmp_path / "q" / "sub" / "r1.csv", csv_text(signals))
    write(tmp_path / "q" / "r2.csv", csv_text(signals))
    write(tmp_path / "q" / "runs.csv", "file,condition\nsub/r1.csv,3g\nr2.csv,level\n")
    with pytest.raises(DataError, match=r"sub/r1\.csv: listed in the manifest .* \(line 2\) but not loaded"):
        load_one(tmp_path / "q")


def test_a_utf8_mark_before_windows_encoded_text_is_not_part_of_the_first_name(tmp_path):
    # the cp1252 fallback kept the mark, so 'time' was not found and never checked
    signals = make_signals()
    text = csv_text(signals).replace("# recorded by a test\n# second comment\n", "")
    text = text.replace("\n", "\n# stick in \xb0\n", 1)  # the header, then a comment in cp1252
    (tmp_path / "marked.csv").write_bytes(b"\xef\xbb\xbf" + text.encode("cp1252"))
    runs = load_runs(tmp_path / "marked.csv", input="u", output="y")
    assert runs.dt == pytest.approx(DT)
    np.testing.assert_array_equal(runs.input[0], signals["u"])


def test_a_damaged_npz_or_a_text_file_named_npz_is_refused_by_name(tmp_path):
    # a truncated archive escaped as zipfile.BadZipFile (a traceback past --skip-bad), a text
    # table named .npz was said to hold Python objects
    signals = make_signals()
    np.savez(tmp_path / "whole.npz", **signals)
    raw = (tmp_path / "whole.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DataError, match=r"cut\.npz: is a damaged or truncated NPZ archive"):
        load_one(tmp_path / "cut.npz")
    write(tmp_path / "table.npz", csv_text(signals))
    with pytest.raises(DataError, match=r"table\.npz: is not an NPZ archive .* a text table should be named \.csv"):
        load_one(tmp_path / "table.npz")
    np.save(tmp_path / "one.npy", signals["u"])
    (tmp_path / "one.npy").rename(tmp_path / "one.npz")
    with pytest.raises(DataError, match=r"one\.npz: holds a single \.npy array"):
        load_one(tmp_path / "one.npz")
    runs, skipped = load_runs_report(tmp_path, input="r - y", output="u", skip_bad=True)  # skipped, not raised
    assert runs.names == ("whole.npz",)
    assert sorted(s.file for s in skipped) == ["cut.npz", "one.npz", "table.npz"]


def test_argument_types_are_named_not_left_to_python(tmp_path):
    # each escaped as a bare TypeError (or, for bytes, "got 116": its first byte)
    write(tmp_path / "one.csv", csv_text(make_signals()))
    cases = [(dict(manifest=123), "manifest must be a path .* got 123"),
             (dict(delimiter=[","]), r"delimiter must be one of .* got \[','\]"),
             (dict(path=str(tmp_path / "one.csv").encode()), "path must be a str, a pathlib.Path or a list of them, "
                                                               "not bytes"),
             (dict(dt="0.1"), "dt must be a positive number of seconds, got '0.1'")]  # Runs refuses it too
    for change, message in cases:
        with pytest.raises(DataError, match=message):
            load_one(**{"path": tmp_path / "one.csv", **change})


def test_separators_and_decimal_marks_are_read_from_the_numbers(tmp_path):
    signals = make_signals()
    u, y = signals["u"], signals["y"]
    rows = lambda sep, mark=".": [sep.join(repr(float(v)).replace(".", mark) for v in (t, a, b))
                                  for t, a, b in zip(signals["time"], u, y)]
    cases = {
        # a comma in a name is no decimal comma (it was refused as an ambiguous decimal mark)
        "named.tsv": "time\tstick, deg\ty\n" + "\n".join(rows("\t")),
        # and in a name beside decimal commas
        "semicolon.csv": "time;stick, deg;y\n" + "\n".join(rows(";", ",")),
        # a whitespace-separated comment header above tab-separated rows (was 'no header row')
        "comment.tsv": "# time stick y\n" + "\n".join(rows("\t")),
        # Excel's first line naming the separator (was read as a one-name header)
        "excel.csv": "sep=;\ntime;stick;y\n" + "\n".join(rows(";", ",")),
    }
    for file, text in cases.items():
        write(tmp_path / file, text + "\n")
        stick = "stick, deg" if "stick, deg" in text else "stick"
        runs = load_runs(tmp_path / file, input=stick, output="y")
        np.testing.assert_array_equal(runs.input[0], u, err_msg=file)
        np.testing.assert_array_equal(runs.output[0], y, err_msg=file)
    # decimal commas first seen after 60 rows of whole numbers (they were 'not a number')
    whole = "\n".join(f"{k % 3};{k % 5}" for k in range(60))
    write(tmp_path / "late.csv", "u;y\n" + whole + "\n" + "\n".join(
        f"{float(a)!r};{float(b)!r}".replace(".", ",") for a, b in zip(u, y)))
    runs = load_runs(tmp_path / "late.csv", input="u", output="y", dt=DT)
    np.testing.assert_array_equal(runs.input[0, 60:], u)
    # '.' grouping thousands beside a decimal comma: named as written, not as '1.000.452'
    write(tmp_path / "german.csv", "time;u;y\n0;1.000,452;2\n0,25;3,5;4\n")
    with pytest.raises(DataError, match=r"german\.csv: line 2 writes '1\.000,452', with '\.' grouping thousands"):
        load_runs(tmp_path / "german.csv", input="u", output="y")

"""Log ingestion: canonical and vendor logs, units, sidecars, and every bad-input case of docs/file-formats.md."""

import hashlib
import math

import numpy as np
import pandas as pd
import pytest

from sysid.errors import InputError
from sysid.logs import parse_map, read_log, sidecar_path

N = 400
DT = 1e-3


def _canonical(n=N):
    t = np.arange(n) * DT
    return pd.DataFrame(
        {"t": t, "tau_m": np.sin(t), "tau_s": 0.5 * np.cos(t), "theta_m": 0.01 * t, "theta_l": 0.009 * t}
    )


def _vendor(path, n=N, seed=0):
    """A log as real controllers write it: index column, many columns, counts, ms with jitter."""
    rng = np.random.default_rng(seed)
    t_ms = (np.arange(n) + rng.uniform(-0.15, 0.15, n)) * DT * 1e3
    cols = {f"aux{i}": rng.normal(size=n) for i in range(95)}
    cols["time_ms"] = t_ms
    cols["q[0]"] = np.round(rng.normal(size=n) * 1000 + 2**25).astype(np.int64)  # multi-turn 24-bit counts
    cols["q[1]"] = rng.normal(size=n) * 10  # degrees
    cols["jt[0]"] = rng.normal(size=n) * 1000  # mNm
    cols["cmd"] = rng.normal(size=n)
    frame = pd.DataFrame(cols)
    frame.to_csv(path)  # leading unnamed index column
    return frame


VENDOR_MAP = ["t=time_ms:ms", "theta_m=q[0]:counts:16777216", "theta_l=q[1]:deg", "tau_s=jt[0]:mNm", "tau_m=cmd:Nm"]


def test_canonical_csv_needs_no_sidecar(tmp_path):
    p = tmp_path / "run.csv"
    _canonical().to_csv(p, index=False)
    log = read_log(p)
    assert list(log.data.columns) == ["t", "tau_m", "tau_s", "theta_m", "theta_l"]
    assert log.dt == pytest.approx(DT)
    assert log.jitter < 1e-9
    assert log.meta == {} and log.meta_path is None


def test_vendor_log_through_map(tmp_path):
    p = tmp_path / "vendor.csv"
    raw = _vendor(p)
    log = read_log(p, maps=VENDOR_MAP)
    np.testing.assert_allclose(log.stamps, raw["time_ms"] * 1e-3)  # the stamps as read
    np.testing.assert_allclose(np.diff(log.signal("t")), log.dt, rtol=1e-9)  # t: the reconstructed clock
    assert np.max(np.abs(log.signal("t") - log.stamps)) < 0.2 * DT
    np.testing.assert_allclose(log.signal("theta_m"), raw["q[0]"] * 2 * math.pi / 2**24)
    np.testing.assert_allclose(log.signal("theta_l"), np.deg2rad(raw["q[1]"]))
    np.testing.assert_allclose(log.signal("tau_s"), raw["jt[0]"] * 1e-3)
    # the line fit's period: stamps +-0.15 DT uniform over 400 samples give a standard error of ~2e-5 DT
    assert log.dt == pytest.approx(DT, rel=1e-4)
    assert abs(log.clock.period_fit - DT) < 5 * log.clock.period_se
    assert 0.1 < log.jitter <= 0.17  # stamps +-15 % about the clock are reported (plus the line's error at the ends), not refused
    assert log.n_columns == 101
    assert log.sources["theta_m"].unit == "counts:16777216"


def test_sidecar_signals_and_flag_override(tmp_path):
    p = tmp_path / "vendor.csv"
    raw = _vendor(p)
    side = tmp_path / "vendor.toml"
    side.write_text(
        '[signals]\nt = "time_ms:ms"\ntheta_m = "q[0]:counts:16777216"\ntheta_l = "q[1]:deg"\n'
        'tau_s = "jt[0]:mNm"\ntau_m = "cmd"\n[experiment]\nR = 101.0\n'
    )
    assert sidecar_path(p) == side
    log = read_log(p)
    assert log.gear_ratio == 101.0
    np.testing.assert_allclose(log.signal("tau_s"), raw["jt[0]"] * 1e-3)
    log2 = read_log(p, maps=["tau_s=jt[0]:Nm"])  # the flag wins over the sidecar
    np.testing.assert_allclose(log2.signal("tau_s"), raw["jt[0]"])
    other = tmp_path / "other.toml"
    other.write_text('[signals]\nt = "time_ms:ms"\n')
    log3 = read_log(p, meta=other)
    assert list(log3.data.columns) == ["t"]


def test_gzip_and_parquet(tmp_path):
    frame = _canonical()
    gz = tmp_path / "run.csv.gz"
    frame.to_csv(gz, index=False)
    pq = tmp_path / "run.parquet"
    frame.to_parquet(pq)
    (tmp_path / "run.toml").write_text("[experiment]\nR = 2.0\n")
    a, b = read_log(gz), read_log(pq)
    pd.testing.assert_frame_equal(a.data, b.data)
    assert a.gear_ratio == b.gear_ratio == 2.0


def test_reading_never_changes_the_file(tmp_path):
    p = tmp_path / "vendor.csv"
    _vendor(p)
    before = hashlib.sha256(p.read_bytes()).hexdigest()
    log = read_log(p, maps=VENDOR_MAP)
    assert log.sha256 == before == hashlib.sha256(p.read_bytes()).hexdigest()


def test_parse_map_refuses_a_signal_mapped_twice():
    with pytest.raises(InputError, match="'tau_s' is mapped twice"):
        parse_map(["tau_s=a:Nm", "tau_s=b:mNm"])


def test_parse_map_unit_with_colon():
    m = parse_map(["theta_m=enc:counts:4096", "t=time"])
    assert m["theta_m"].column == "enc" and m["theta_m"].unit == "counts:4096"
    assert m["t"].unit is None


# ---------------------------------------------------------------- bad input, one case each


def _write(tmp_path, frame, name="bad.csv"):
    p = tmp_path / name
    frame.to_csv(p, index=False)
    return p


def _case_missing_file(tmp_path):
    return tmp_path / "nope.csv", [], "file not found"


def _case_missing_column(tmp_path):
    return _write(tmp_path, _canonical()), ["theta_l=enc2:deg"], "column 'enc2'"


def _case_duplicate_column(tmp_path):
    p = tmp_path / "bad.csv"
    f = _canonical()
    p.write_text("t,tau_m,tau_m\n" + "\n".join(f"{a},{b},{b}" for a, b in zip(f.t, f.tau_m)))
    return p, [], "'tau_m'.*appears 2 times"


def _case_non_numeric(tmp_path):
    f = _canonical().astype(object)
    f.loc[17, "tau_s"] = "abc"
    return _write(tmp_path, f), [], "column 'tau_s' row 18 \\(file line 19\\): 'abc'"


def _case_nan(tmp_path):
    f = _canonical()
    f.loc[5, "theta_m"] = np.nan
    return _write(tmp_path, f), [], "column 'theta_m' row 6 \\(file line 7\\): an empty or NaN cell"


def _case_inf(tmp_path):
    f = _canonical()
    f.loc[9, "theta_l"] = np.inf
    return _write(tmp_path, f), [], "column 'theta_l' row 10 \\(file line 11\\): inf is not"


def _case_time_repeating(tmp_path):
    f = _canonical()
    f.loc[30, "t"] = f.loc[29, "t"]
    return _write(tmp_path, f), [], "column 't' row 31 \\(file line 32\\): time repeats the previous row's stamp"


def _case_time_backwards(tmp_path):
    f = _canonical()
    f.loc[30, "t"] = f.loc[29, "t"] - 0.5 * DT
    return _write(tmp_path, f), [], "column 't' row 31 \\(file line 32\\): time goes backwards by 0.0005 s"


def _case_gap(tmp_path):
    """60 of 400 slots missing in one run: more than a tenth of the record, nothing can bridge it."""
    f = _canonical().drop(index=range(100, 160)).reset_index(drop=True)
    return _write(tmp_path, f), [], "60 empty slots \\(0.06 s\\) between row 100 \\(file line 101\\) and row 101.*cannot be bridged"


def _case_row_with_a_field_more(tmp_path):
    """A field more in the middle of a row would shift the values after it into the wrong columns."""
    p = _write(tmp_path, _canonical())
    lines = p.read_text().splitlines()
    cells = lines[40].split(",")
    lines[40] = ",".join(cells[:2] + ["7"] + cells[2:])
    p.write_text("\n".join(lines) + "\n")
    return p, [], "file line 41 \\(row 40\\) has 6 fields, expected 5 as in the header"


def _case_time_negated(tmp_path):
    return _write(tmp_path, _canonical()), ["t=-t"], "column 't': the time column cannot be negated"


def _case_row_with_a_field_less(tmp_path):
    p = _write(tmp_path, _canonical())
    lines = p.read_text().splitlines()
    lines[12] = lines[12].rsplit(",", 1)[0]
    p.write_text("\n".join(lines) + "\n")
    return p, ["t=t", "tau_m=tau_m"], "file line 13 \\(row 12\\) has 4 fields, expected 5"


def _case_row_with_a_field_less_every_column_used(tmp_path):
    """Every column mapped: pandas reads the file whole and the short row is caught all the same."""
    p = _write(tmp_path, _canonical())
    lines = p.read_text().splitlines()
    lines[300] = lines[300].rsplit(",", 1)[0]
    p.write_text("\n".join(lines) + "\n")
    return p, [], "file line 301 \\(row 300\\) has 4 fields, expected 5"


def _case_first_row_with_a_trailing_comma(tmp_path):
    """pandas would take the first column as the index (a RangeIndex from 1 in steps of the row)."""
    p = _write(tmp_path, _canonical())
    lines = p.read_text().splitlines()
    lines[1] += ","
    p.write_text("\n".join(lines) + "\n")
    return p, [], "file line 2 \\(row 1\\) has 6 fields, expected 5"


def _case_too_few(tmp_path):
    return _write(tmp_path, _canonical(5)), [], "5 samples, expected at least"


def _case_unknown_unit(tmp_path):
    return _write(tmp_path, _canonical()), ["theta_m=theta_m:grad"], "unknown angle unit 'grad'"


def _case_bad_map(tmp_path):
    return _write(tmp_path, _canonical()), ["theta_m"], r"expected SIGNAL=\[-\]COLUMN"


def _case_no_time(tmp_path):
    return _write(tmp_path, _canonical().drop(columns="t")), [], "no time column"


def _case_bad_sidecar(tmp_path):
    p = _write(tmp_path, _canonical())
    (tmp_path / "bad.toml").write_text("[signals\n")
    return p, [], "bad.toml: not valid TOML"


def _case_empty(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("")
    return p, [], "empty file"


def _case_semicolons(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("t;tau_m;theta_m\n0;1;2\n0.001;1;2\n")
    return p, [], "the header is one column holding ';'"


BAD = [
    _case_semicolons, _case_missing_file, _case_missing_column, _case_duplicate_column, _case_non_numeric, _case_nan, _case_inf,
    _case_time_repeating, _case_time_backwards, _case_gap, _case_row_with_a_field_more, _case_row_with_a_field_less,
    _case_row_with_a_field_less_every_column_used, _case_first_row_with_a_trailing_comma,
    _case_time_negated, _case_too_few, _case_unknown_unit, _case_bad_map, _case_no_time,
    _case_bad_sidecar, _case_empty,
]


@pytest.mark.parametrize("case", BAD, ids=[c.__name__[6:] for c in BAD])
def test_bad_input_is_one_input_error(tmp_path, case):
    path, maps, pattern = case(tmp_path)
    with pytest.raises(InputError, match=pattern) as info:
        read_log(path, maps=maps)
    assert "\n" not in str(info.value)
    assert path.stem in str(info.value) or "--map" in str(info.value)


@pytest.mark.parametrize("case", BAD, ids=[c.__name__[6:] for c in BAD])
def test_bad_input_cli_exit_2_one_line(tmp_path, case, cli_run):
    path, maps, pattern = case(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    args = ["info", path] + [x for m in maps for x in ("--map", m)]
    code, out, err = cli_run(args)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sysid: error:"), err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


def test_bad_cell_deep_in_a_large_log_is_still_one_line(tmp_path, cli_run):
    """pandas reads large files in chunks and warns on mixed types; the user sees one line only."""
    f = _canonical(300000).astype({"tau_s": object})
    f.loc[299000, "tau_s"] = "abc"
    path = _write(tmp_path, f)
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code, out, err = cli_run(["info", path])
    assert not caught, [str(w.message) for w in caught]  # a warning would print lines of its own
    assert code == 2
    assert err.strip().splitlines() == [
        f"sysid: error: {path}: column 'tau_s' row 299001 (file line 299002): 'abc' is not a finite number"
    ]


# ---------------------------------------------------------------- fast path of clean CSVs = general path


def _blank_cells(path):
    """Blanks after the commas, as some loggers write them."""
    _canonical().to_csv(path, index=False)
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0]] + [line.replace(",", ",  ") for line in lines[1:]]) + "\n")
    return None


def _large(path):
    """Large enough (> 5 MB) for pandas to parse it in parallel chunks."""
    n = 120_000
    rng = np.random.default_rng(3)
    t = np.arange(n) * DT
    frame = pd.DataFrame({"t": t, **{s: rng.normal(size=n) for s in ("tau_m", "tau_s", "theta_m", "theta_l")}})
    frame.to_csv(path, index=False)
    assert path.stat().st_size > 5 * 1024 * 1024
    return None


def _plain(path):
    _canonical().to_csv(path, index=False)
    return None


def _vendor_mapped(path):
    """Only some columns used (so pandas is given usecols), units to convert, integer counts."""
    _vendor(path)
    return VENDOR_MAP


#: Writer (returns the --map entries) and file name of each clean log.
CLEAN = {
    "canonical": (_plain, "run.csv"),
    "gzip": (_plain, "run.csv.gz"),
    "vendor_subset_and_units": (_vendor_mapped, "run.csv"),
    "blank_cells": (_blank_cells, "run.csv"),
    "large_parallel": (_large, "run.csv"),
}


@pytest.mark.parametrize("name", list(CLEAN))
def test_fast_path_gives_the_general_paths_log_bit_for_bit(tmp_path, monkeypatch, name):
    import sysid.logs as logs

    write, fname = CLEAN[name]
    path = tmp_path / fname
    maps = write(path)
    fast = read_log(path, maps=maps)
    header = logs._csv_header(path)
    used = sorted({s.column for s in fast.sources.values()}, key=header.index)
    assert logs._read_csv_fast(path, header, used, logs.MIN_SAMPLES) is not None  # the fast path was taken
    monkeypatch.setattr(logs, "_read_csv_fast", lambda *args: None)
    general = read_log(path, maps=maps)
    pd.testing.assert_frame_equal(fast.data, general.data, check_exact=True)
    for col in fast.data.columns:  # bit for bit, signed zeros included
        assert np.array_equal(fast.data[col].to_numpy().view(np.int64), general.data[col].to_numpy().view(np.int64))
    assert (fast.dt, fast.jitter, fast.jitter_std, fast.sha256, fast.sources, fast.n_columns) == (
        general.dt, general.jitter, general.jitter_std, general.sha256, general.sources, general.n_columns)
    assert fast.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()


def test_unusual_csvs_are_left_to_the_general_path(tmp_path):
    import sysid.logs as logs

    f = _canonical()
    cases = {
        # one field more than the header on every row: pandas would take the first column as the index
        "extra_field.csv": "t,tau_m\n" + "\n".join(f"{a},{b},0" for a, b in zip(f.t, f.tau_m)),
        # an integer beyond 2**53: its float depends on whether pandas reads the column as integers
        "huge_int.csv": "t,tau_m\n" + "\n".join(f"{a},{2**60 + i}" for i, a in enumerate(f.t)),
        "blank_header.csv": "t, tau_m\n" + "\n".join(f"{a},{b}" for a, b in zip(f.t, f.tau_m)),
        "nan.csv": "t,tau_m\n" + "\n".join(f"{a},{'nan' if i == 7 else b}" for i, (a, b) in enumerate(zip(f.t, f.tau_m))),
        "text.csv": "t,tau_m\n" + "\n".join(f"{a},{'x' if i == 7 else b}" for i, (a, b) in enumerate(zip(f.t, f.tau_m))),
    }
    for name, text in cases.items():
        p = tmp_path / name
        p.write_text(text + "\n")
        header = logs._csv_header(p)
        assert logs._read_csv_fast(p, header, ["t", "tau_m"], logs.MIN_SAMPLES) is None, name
    assert logs._read_csv_fast(tmp_path / "nan.csv", ["t", "tau_m"], ["t", "tau_m"], 10**6) is None  # too few rows


def test_blanks_after_the_commas_of_the_header_are_ignored(tmp_path):
    plain, padded = tmp_path / "plain.csv", tmp_path / "padded.csv"
    _canonical().to_csv(plain, index=False)
    lines = plain.read_text().splitlines()
    padded.write_text("\n".join([lines[0].replace(",", ", ")] + lines[1:]) + "\n")
    pd.testing.assert_frame_equal(read_log(padded).data, read_log(plain).data, check_exact=True)


def test_experiment_kinds_default_and_validated(tmp_path):
    import numpy as np
    import pandas as pd
    import pytest

    from sysid.errors import InputError
    from sysid.logs import read_log

    t = np.arange(32) * 1e-3
    pd.DataFrame({"t": t, "tau_m": np.sin(t)}).to_csv(tmp_path / "a.csv", index=False)
    log = read_log(tmp_path / "a.csv")
    assert (log.tau_m_kind, log.tau_s_kind) == ("command", "sensor")
    (tmp_path / "a.toml").write_text('[experiment]\ntau_m = "measured"\ntau_s = "current"\n')
    log = read_log(tmp_path / "a.csv")
    assert (log.tau_m_kind, log.tau_s_kind) == ("measured", "current")
    (tmp_path / "a.toml").write_text('[experiment]\ntau_m = "held"\n')
    with pytest.raises(InputError, match=r"\[experiment\] tau_m = 'held'; expected one of 'command', 'measured'"):
        read_log(tmp_path / "a.csv").tau_m_kind


# ---------------------------------------------------------------- long logs: pieces and mapped columns


@pytest.mark.parametrize("chunk", [1, 7, 64, 1000, 1 << 26])
@pytest.mark.parametrize("gz", [False, True])
def test_field_check_in_pieces_names_the_same_line(tmp_path, chunk, gz):
    """The field count is checked a piece of whole lines at a time: whatever the piece size (a
    piece boundary inside a line, on a newline, one line longer than a piece), the same first bad
    line is named, and a clean file (CRLF, no newline at the end, a quoted comma) passes."""
    import gzip

    import sysid.logs as logs

    lines = _canonical(60).to_csv(index=False, lineterminator="\r\n").splitlines(keepends=True)
    lines[20] = '"' + lines[20].replace(",", '","', 1).rstrip("\r\n") + '"\r\n'  # quoted cells, 5 fields
    clean = "".join(lines).rstrip("\r\n")  # no newline after the last line
    bad = lines[:]
    bad[33] = bad[33].rstrip("\r\n") + ",9\r\n"
    bad[45] = bad[45].rsplit(",", 1)[0] + "\r\n"
    for text, expected in ((clean, None), ("".join(bad), "file line 34 \\(row 33\\) has 6 fields")):
        path = tmp_path / ("run.csv.gz" if gz else "run.csv")
        path.write_bytes(gzip.compress(text.encode()) if gz else text.encode())
        if expected is None:
            logs._check_fields(path, 5, chunk=chunk)
        else:
            with pytest.raises(InputError, match=expected):
                logs._check_fields(path, 5, chunk=chunk)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_only_the_mapped_columns_are_read_and_give_the_same_log(tmp_path, monkeypatch, suffix):
    """A log with 100 columns, 5 of them mapped: the reader asks pandas for the mapped ones only,
    and the Log equals that of a file holding only those columns (the sidecar the same)."""
    import sysid.logs as logs

    frame = _vendor(tmp_path / "scratch.csv")
    wide, narrow = tmp_path / f"wide{suffix}", tmp_path / f"narrow{suffix}"
    used = ["time_ms", "q[0]", "q[1]", "jt[0]", "cmd"]
    if suffix == ".csv":
        frame.to_csv(wide, index=False)
        frame[used].to_csv(narrow, index=False)
    else:
        frame.to_parquet(wide, index=False)
        frame[used].to_parquet(narrow, index=False)
    asked = []
    real_csv, real_pq = pd.read_csv, pd.read_parquet

    def spy_csv(path, *args, usecols=None, **kw):
        asked.append(list(usecols) if usecols is not None else None)
        return real_csv(path, *args, usecols=usecols, **kw)

    def spy_pq(path, *args, columns=None, **kw):
        asked.append(list(columns) if columns is not None else None)
        return real_pq(path, *args, columns=columns, **kw)

    import pyarrow.parquet as pq

    real_group = pq.ParquetFile.read_row_group

    def spy_group(self, i, columns=None, **kw):
        asked.append(list(columns) if columns is not None else None)
        return real_group(self, i, columns=columns, **kw)

    monkeypatch.setattr(logs.pd, "read_csv", spy_csv)
    monkeypatch.setattr(logs.pd, "read_parquet", spy_pq)
    monkeypatch.setattr(pq.ParquetFile, "read_row_group", spy_group)
    a = read_log(wide, maps=VENDOR_MAP)
    assert asked and all(sorted(cols) == sorted(used) for cols in asked), asked
    b = read_log(narrow, maps=VENDOR_MAP)
    pd.testing.assert_frame_equal(a.data, b.data, check_exact=True)
    assert (a.dt, a.jitter, a.jitter_std, a.sources) == (b.dt, b.jitter, b.jitter_std, b.sources)
    assert a.n_columns == 100 and b.n_columns == 5


def _parquet_frames():
    n = 3000
    rng = np.random.default_rng(5)
    base = _canonical(n)
    ns = (np.arange(n) * 1_000_000 + 1_700_000_000_000_000_000).astype(np.int64)  # epoch nanoseconds
    return {
        "floats": (base, []),
        "int_stamps_and_counts": (base.assign(t=ns, theta_m=rng.integers(0, 2**24, n)),
                                  ["t=t:ns", "theta_m=theta_m:counts:16777216"]),
        "float32_and_negated": (base.astype({"tau_s": np.float32}), ["tau_s=-tau_s"]),
    }


@pytest.mark.parametrize("name", list(_parquet_frames()))
def test_parquet_by_row_groups_gives_the_general_paths_log_bit_for_bit(tmp_path, monkeypatch, name):
    """Parquet read a row group at a time into one array per column: the same Log as pandas'
    read_parquet gives, bit for bit, over several row groups of uneven size."""
    import sysid.logs as logs

    frame, maps = _parquet_frames()[name]
    path = tmp_path / "run.parquet"
    frame.to_parquet(path, index=False, row_group_size=700)
    import pyarrow.parquet as pq

    pf = pq.ParquetFile(path)
    assert pf.num_row_groups > 1
    assert logs._read_parquet_fast(pf, list(frame.columns), "t", logs.MIN_SAMPLES) is not None
    fast = read_log(path, maps=maps)
    monkeypatch.setattr(logs, "_read_parquet_fast", lambda *args: None)
    general = read_log(path, maps=maps)
    for col in general.data.columns:
        assert np.array_equal(fast.data[col].to_numpy().view(np.int64), general.data[col].to_numpy().view(np.int64)), col
    assert np.array_equal(fast.stamps, general.stamps)
    assert (fast.dt, fast.jitter, fast.jitter_std, fast.sources) == (general.dt, general.jitter, general.jitter_std,
                                                                      general.sources)


def test_parquet_with_a_null_or_nan_is_named_by_the_general_path(tmp_path):
    import sysid.logs as logs
    import pyarrow.parquet as pq

    frame = _canonical()
    frame.loc[123, "tau_s"] = np.nan
    path = tmp_path / "run.parquet"
    frame.to_parquet(path, index=False, row_group_size=100)
    assert logs._read_parquet_fast(pq.ParquetFile(path), list(frame.columns), "t", logs.MIN_SAMPLES) is None
    with pytest.raises(InputError, match="column 'tau_s' row 124 \\(file line 125\\).* is not a finite number"):
        read_log(path)

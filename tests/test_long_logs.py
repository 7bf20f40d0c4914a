"""Long logs: the paths that keep a fit's cost near the read's give the results of the plain ones.

The plain paths are numpy's FFT everywhere, the estimator's rows of a record computed anew at each
use, and the scans' signals evaluated over the whole log at once; the long-log paths are
:mod:`sysid.longfft`, the rows memo of :mod:`sysid.torque_terms` and the quick FRFs evaluated a
few periods at a time (:func:`sysid.scans._quick_frf`). The Parquet reader by row groups is
checked against pandas' in test_logs.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sysid.fileio import write_toml


@pytest.fixture(scope="module")
def paper_parquet(tmp_path_factory):
    """16 periods of 1 s at 10 kHz in two realizations (160 000 rows), Parquet in row groups."""
    from sysid.excitation import design_multisine
    from sysid.simulator import multisine_run, paper_bench

    folder = tmp_path_factory.mktemp("long")
    ms = design_multisine(10000.0, 10000, 1.0, 300.0, spacing="log", n_lines=150, rms=0.5, seed=1)
    sl = multisine_run(paper_bench(seed=1), ms, periods=8, transient_periods=1, realizations=2)
    sl.frame.to_parquet(folder / "paper.parquet", index=False, row_group_size=50_000)
    write_toml(folder / "paper.toml", sl.meta)
    return folder / "paper.parquet"


def _numbers(doc, path=""):
    """Every number of a nested document, by path."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _numbers(v, f"{path}/{k}")
    elif isinstance(doc, (list, tuple)):
        for i, v in enumerate(doc):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(doc, (int, float)) and not isinstance(doc, bool):
        yield path, float(doc)


def _plain(monkeypatch):
    """The plain paths: numpy's FFT, no rows memo, the scans' signals over the whole log at once."""
    import sysid.longfft as longfft
    import sysid.scans as scans
    import sysid.torque_terms as tt

    monkeypatch.setattr(longfft, "LONG", 1 << 62)
    monkeypatch.setattr(tt, "_ROWS_MEMO_SIZE", 0)
    tt._ROWS_MEMO.clear()
    quick = scans._quick_frf

    def whole(logs, frf, signals):
        return quick(logs, frf, [s(np.arange(len(lg.data))) if callable(s) else s for lg, s in zip(logs, signals)])

    monkeypatch.setattr(scans, "_quick_frf", whole)


def test_fit_on_the_long_log_paths_equals_the_plain_paths(paper_parquet, monkeypatch):
    """`sysid fit`'s parameter document (values, stddevs, friction, cost, correlations) from the
    long-log paths equals the plain paths' to 1e-9 relative."""
    import sysid.longfft as longfft
    import sysid.torque_terms as tt
    from sysid.fitjob import fit_files

    with monkeypatch.context() as m:
        m.setattr(longfft, "LONG", 1 << 12)  # a record of this log counts as long
        tt._ROWS_MEMO.clear()
        fast = fit_files([paper_parquet], command=["sysid", "fit"]).paramfile.to_doc()
    with monkeypatch.context() as m:
        _plain(m)
        plain = fit_files([paper_parquet], command=["sysid", "fit"]).paramfile.to_doc()
    fast.pop("provenance", None), plain.pop("provenance", None)
    a, b = dict(_numbers(fast)), dict(_numbers(plain))
    assert a.keys() == b.keys()
    assert "/parameters/J_M" in a and any("coulomb" in k for k in a)
    bad = {k: (a[k], b[k]) for k in a if not math.isclose(a[k], b[k], rel_tol=1e-9, abs_tol=1e-300)}
    assert not bad, bad


def test_rows_memo_gives_the_same_rows_and_holds_no_log(paper_parquet):
    import gc

    import sysid.torque_terms as tt
    from sysid.log_frf import frf_from_logs
    from sysid.logs import read_log
    from sysid.torque_terms import log_counts

    tt._ROWS_MEMO.clear()
    log = read_log(paper_parquet)
    frf = frf_from_logs([log])
    counts = log_counts(frf.meta, 1)
    first = tt._realization_rows([log], frf.meta, counts, frf.outputs)
    again = tt._realization_rows([log], frf.meta, counts, frf.outputs)
    assert len(tt._ROWS_MEMO) == len(first) == 2
    assert all(r1[2] is r2[2] for r1, r2 in zip(first, again))  # from the memo
    tt._ROWS_MEMO_SIZE, size = 0, tt._ROWS_MEMO_SIZE
    try:
        tt._ROWS_MEMO.clear()
        fresh = tt._realization_rows([log], frf.meta, counts, frf.outputs)
    finally:
        tt._ROWS_MEMO_SIZE = size
    for (k1, rec1, (bins1, w1, n1), d1), (k2, rec2, (bins2, w2, n2), d2) in zip(first, fresh):
        assert (k1, rec1, n1, d1) == (k2, rec2, n2, d2) and np.array_equal(bins1, bins2) and np.array_equal(w1, w2)
    del log, first, again, fresh
    gc.collect()
    assert all(ref() is None for ref, _key, _rows in tt._ROWS_MEMO)  # the memo keeps no log alive


def test_quick_frf_in_pieces_equals_the_whole_log(paper_parquet, monkeypatch):
    """Signals given as functions are evaluated a few periods at a time: the quick FRFs equal
    those of the signals over the whole log (to rounding), whatever the piece size."""
    import sysid.scans as scans
    from sysid.friction import sample_velocity, stribeck_shapes
    from sysid.log_frf import frf_from_logs
    from sysid.logs import read_log

    log = read_log(paper_parquet)
    frf = frf_from_logs([log])
    om = sample_velocity(log.signal("theta_m"), log.dt, frf.f[-1])
    v = [0.01 * np.std(om), 0.3 * np.std(om)]
    whole = scans._quick_frf([log], frf, [stribeck_shapes(om, v)])
    for chunk in (10_000, 30_000, 1 << 19):  # one period, three, all
        monkeypatch.setattr(scans, "QUICK_CHUNK", chunk)
        pieces = scans._quick_frf([log], frf, [lambda rows: stribeck_shapes(om[rows], v)])
        np.testing.assert_allclose(pieces, whole, rtol=1e-12, atol=1e-12 * np.max(np.abs(whole)))


def test_longfft_is_numpys_transform():
    """A record with a large prime factor in its length (Bluestein's case), 1-D and per column."""
    import sysid.longfft as longfft

    rng = np.random.default_rng(0)
    x = rng.normal(size=(149 * 2000, 3))
    for axis, y in ((0, x), (-1, x[:, 0])):
        X = np.fft.rfft(y, axis=axis)
        np.testing.assert_allclose(longfft.rfft(y, axis=axis), X, rtol=0, atol=1e-12 * np.max(np.abs(X)))
        n = y.shape[axis]
        np.testing.assert_allclose(longfft.irfft(X, n, axis=axis), y, rtol=0, atol=1e-12)

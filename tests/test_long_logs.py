"""Long logs: the paths that keep a fit's cost near the read's give the results of the plain ones.

The plain paths are numpy's FFT everywhere and the scans' signals evaluated over the whole log at
once; the long-log paths are :mod:`sysid.longfft` (scipy's FFT, and the period decomposition of
records whose period count has a large prime factor) and the quick FRFs evaluated a few periods at
a time (:func:`sysid.scans._quick_frf`). A fit computes the estimator's rows of each record once. The Parquet reader by row groups is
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
    """The plain paths: numpy's FFT, the scans' signals over the whole log at once."""
    import sysid.longfft as longfft
    import sysid.scans as scans

    monkeypatch.setattr(longfft, "LONG", 1 << 62)
    quick = scans._quick_frf

    def whole(logs, frf, signals):
        return quick(logs, frf, [s(np.arange(len(lg.data))) if callable(s) else s for lg, s in zip(logs, signals)])

    monkeypatch.setattr(scans, "_quick_frf", whole)


def test_fit_on_the_long_log_paths_equals_the_plain_paths(paper_parquet, monkeypatch):
    """`sysid fit`'s parameter document (values, stddevs, friction, cost, correlations) from the
    long-log paths equals the plain paths' to 1e-9 relative (correlations, whose scale is 1, to
    1e-9 absolute: one near 0.002 differs by 7e-12): here the FRF's and the torque terms' record
    DFTs by the period decomposition (any period count)."""
    import sysid.longfft as longfft
    from sysid.fitjob import fit_files

    with monkeypatch.context() as m:
        m.setattr(longfft, "LONG", 1 << 12)  # a record of this log counts as long
        m.setattr(longfft, "SLOW_PRIME", 2)  # and its 7 steady periods as worth decomposing
        fast = fit_files([paper_parquet], command=["sysid", "fit"]).paramfile.to_doc()
    with monkeypatch.context() as m:
        _plain(m)
        plain = fit_files([paper_parquet], command=["sysid", "fit"]).paramfile.to_doc()
    fast.pop("provenance", None), plain.pop("provenance", None)
    a, b = dict(_numbers(fast)), dict(_numbers(plain))
    assert a.keys() == b.keys()
    assert "/parameters/J_M" in a and any("coulomb" in k for k in a)
    bad = {k: (a[k], b[k]) for k in a
           if not math.isclose(a[k], b[k], rel_tol=1e-9, abs_tol=1e-9 if k.startswith("/correlation/") else 1e-300)}
    assert not bad, bad


def test_a_fit_computes_the_estimators_rows_once_per_realization(paper_parquet, monkeypatch):
    """The rows (a DFT of each realization's record of tau_m) are the same for every torque term of a
    fit (friction, Stribeck candidates, cogging): computed once, at the realizations' count."""
    import sysid.torque_terms as tt
    from sysid.fitjob import fit_files

    calls = []
    real = tt.leakage_rows

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(tt, "leakage_rows", counted)
    run = fit_files([paper_parquet], command=["sysid", "fit"])
    assert run.result.torque_terms  # friction was measured through the rows
    assert len(calls) == 2  # two realizations, once each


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


@pytest.mark.parametrize("periods,n_per", [(149, 200), (13, 64), (22, 50), (7, 10)])
def test_period_decomposition_is_the_records_dft(periods, n_per, monkeypatch):
    """:func:`sysid.longfft.periods_rfft` (the DFT across periods as a matrix product, then FFTs of
    one period) equals numpy's rfft of the whole record at every bin, 1-D and per column, odd and
    even period counts, indexed by arrays of any shape."""
    import sysid.longfft as longfft

    monkeypatch.setattr(longfft, "LONG", 1)
    monkeypatch.setattr(longfft, "SLOW_PRIME", 2)
    rng = np.random.default_rng(periods)
    x = rng.normal(size=(periods * n_per, 3))
    X = np.fft.rfft(x, axis=0)
    S = longfft.periods_rfft(x, n_per)
    assert isinstance(S, longfft.PeriodSpectrum) and S.shape == X.shape and len(S) == len(X)
    k = np.arange(len(X))
    tol = 1e-13 * np.max(np.abs(X))
    np.testing.assert_allclose(S[k], X, rtol=0, atol=tol)
    grid = k[: (len(k) // 4) * 4].reshape(-1, 4)
    np.testing.assert_allclose(S[grid], X[grid], rtol=0, atol=tol)
    np.testing.assert_allclose(longfft.periods_rfft(x[:, 1], n_per)[k], X[:, 1], rtol=0, atol=tol)


def test_period_decomposition_of_several_signals_is_each_signals_own(monkeypatch):
    """Several columns decomposed a signal at a time give each column's spectrum as it is on its
    own, bit for bit, at bins of both halves of the residues (the conjugate ones too)."""
    import sysid.longfft as longfft

    monkeypatch.setattr(longfft, "LONG", 1)
    monkeypatch.setattr(longfft, "SLOW_PRIME", 2)
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.normal(size=(149 * 200, 4)), axis=0)
    S = longfft.periods_rfft(x, 200)
    k = np.arange(len(S)).reshape(-1, 3)[::7]
    for j in range(x.shape[1]):
        alone = longfft.periods_rfft(np.ascontiguousarray(x[:, j]), 200)[k]
        assert np.array_equal(S[k][..., j], alone)


def test_periodic_parts_from_output_columns_equal_the_stacked_outputs():
    """The periodic estimator given the outputs as a list of columns (each realization copying
    its own rows) gives the estimate of the stacked (N, ny) outputs, bit for bit, with a
    transient check and two realizations."""
    from sysid.periodic import periodic_parts, periodic_result

    rng = np.random.default_rng(5)
    n_per, P = 64, 12
    u = np.tile(rng.normal(size=n_per), 2 * P) + 0.01 * rng.normal(size=2 * P * n_per)
    y = np.column_stack([np.convolve(u, [0.5, 0.3, 0.1])[: len(u)], np.cumsum(u) * 1e-2]) + 1e-3 * rng.normal(
        size=(len(u), 2))
    kw = dict(samples_per_period=n_per, lines=np.arange(1, 20, 2), periods=P, start_samples=[0, P * n_per],
              transient_periods=1, reference=None, detrend=True, check_transient=True)
    a = periodic_result(periodic_parts(u, y, **kw), fs=100.0, outputs=("a", "b"), include_distortion=None,
                        closed_loop=False)
    b = periodic_result(periodic_parts(u, [y[:, 0].copy(), y[:, 1].copy()], **kw), fs=100.0, outputs=("a", "b"),
                        include_distortion=None, closed_loop=False)
    for name in ("G", "cov", "noise_var", "coherence"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.meta["transient_scores"] == b.meta["transient_scores"]


def test_period_decomposition_only_where_it_is_faster():
    """Whole periods whose count is made of large primes, in long records: 149, 298 or 1009
    periods of 20 000 samples yes; 150 or 128 periods, 899 = 29 x 31 or 1799 = 7 x 257 (where
    the matrix product outgrows the FFT's passes), a record that is not whole periods, or a short
    one, no."""
    import sysid.longfft as longfft

    assert all(longfft.decomposable(P * 20000, 20000) for P in (149, 298, 447, 1009))
    assert not longfft.decomposable(899 * 20000, 20000) and not longfft.decomposable(1799 * 20000, 20000)
    assert not longfft.decomposable(150 * 20000, 20000) and not longfft.decomposable(128 * 20000, 20000)
    assert not longfft.decomposable(149 * 20000 + 1, 20000) and not longfft.decomposable(149 * 100, 100)
    x = np.ones(150 * 20000)
    assert isinstance(longfft.periods_rfft(x, 20000), np.ndarray)  # the plain FFT


@pytest.mark.parametrize("per_output", [False, True])
def test_torque_term_columns_are_the_sums_over_each_lines_bins(per_output):
    """A term's columns on the record bins (sparse products) against the sum its definition
    names, ``sum_e A[b, f, e] P(fu[idx[f, e]])`` (per output with per-output weights), and the
    Jacobian against central differences of that sum."""
    from sysid.model import PAPER_TABLE1
    from sysid.torque_terms import TorqueTerm
    from sysid.twomass import plant_frf

    rng = np.random.default_rng(5)
    nb, nf, ne, nu = 2, 7, 5, 12
    fu = np.sort(rng.uniform(1.0, 200.0, nu))
    idx = rng.integers(0, nu, size=(nf, ne))
    idx[:, 1] = idx[:, 0]  # a bin twice in a line: both weights count
    shape = (nb, nf, ne, 4) if per_output else (nb, nf, ne)
    A = rng.normal(size=shape) + 1j * rng.normal(size=shape)
    term = TorqueTerm("motor", ("c0", "c1"), np.zeros(2), ((fu, idx, A),), exact=True)
    values = dict(PAPER_TABLE1.as_dict(), k_ground=0.0)
    outputs = ("theta_m", "theta_l", "tau_s")
    R = 50.0

    def plain(vals):
        P = plant_frf(vals, R, fu, outputs)  # (nu, ny)
        W = A[..., :3] if per_output else A[..., None]
        return np.einsum("bfey,fey->fyb", W, P[idx])

    T, dT = term.columns(values, R, outputs, jacobian=True)
    ref = plain(values)
    assert np.allclose(T, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    for name in ("J_M", "K"):
        h = 1e-6 * values[name]
        up, dn = dict(values), dict(values)
        up[name] += h
        dn[name] -= h
        num = (plain(up) - plain(dn)) / (2 * h)
        assert np.allclose(dT[name], num, rtol=1e-5, atol=1e-6 * np.abs(num).max())


def test_basis_columns_are_column_stack():
    """Basis signals stored a signal at a time hold column_stack's values."""
    from sysid.torque_terms import basis_columns

    rng = np.random.default_rng(6)
    a, rows = rng.normal(size=1000), rng.normal(size=(2, 1000))
    out = basis_columns(a, rows)
    assert out.shape == (1000, 3) and out.flags.f_contiguous
    assert np.array_equal(out, np.column_stack([a, rows.T]))


def test_friction_passes_in_pieces_equal_the_whole_record(monkeypatch):
    """The crossings and the triangle means with their whole-record passes taken in small pieces
    (sign changes, the selection near zero velocity) equal those of one piece, bit for bit, and the
    sign changes are those of the plain product."""
    import sysid.friction as fr

    rng = np.random.default_rng(7)
    w = np.cumsum(rng.normal(size=5001)) * 0.01
    w[100:103] = 0.0  # a rest: no sign change through zeros
    plain_k = np.flatnonzero(w[:-1] * w[1:] < 0)
    whole = fr._crossings(w, None), fr.triangle_mean(lambda v: fr.stribeck_pair(v, 0.05), w, support=0.35)
    monkeypatch.setattr(fr, "PIECE", 64)
    assert np.array_equal(fr._sign_changes(w), plain_k)
    pieces = fr._crossings(w, None), fr.triangle_mean(lambda v: fr.stribeck_pair(v, 0.05), w, support=0.35)
    for a, b in zip(whole[0], pieces[0]):
        assert np.array_equal(a, b)
    assert np.array_equal(whole[1], pieces[1])
    assert fr._sign_changes(w[:1]).size == 0


def test_central_difference_is_numpys_gradient():
    """The velocity's central difference written into its output is np.gradient bit for bit."""
    from sysid.friction import _central_difference

    rng = np.random.default_rng(8)
    for n in (2, 3, 5, 1001):
        x = np.cumsum(rng.normal(size=n))
        assert np.array_equal(_central_difference(x), np.gradient(x))

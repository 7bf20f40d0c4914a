"""Uncertainty with model error: correlated-residual covariance, band sensitivity, the verdict in words."""

import math

import numpy as np
import pytest

from sysid.frf_data import FRFData
from sysid.frf_fit import fit_two_mass, synthetic_frf, with_model_error
from sysid.model import PAPER_TABLE1
from sysid.uncertainty import hac_lags, misfit_ranges, white_meat

F = np.geomspace(2.0, 300.0, 120)
OUT2 = ("theta_m", "theta_l")


def test_white_meat_keeps_independent_errors_and_drops_a_smooth_misfit():
    """Scores of unit-variance errors independent between lines plus a smooth misfit 30 times
    larger: the meat from the local quadratic recovers the errors' variance (unbiased to 2 %),
    where the scores' plain sum of squares is hundreds of times too large."""
    rng = np.random.default_rng(3)
    nf, runs = 200, 40
    k = np.arange(nf)
    misfit = np.stack([30 * np.sin(2 * np.pi * k / 60), 3e-3 * (k - 80.0) ** 2], axis=1)
    got, plain = [], []
    for _ in range(runs):
        s = rng.standard_normal((nf, 2)) + misfit
        got.append(np.diag(white_meat(s).sum(axis=0)) / nf)
        plain.append(np.diag(s.T @ s) / nf)
    got = np.array(got)
    se = got.std(axis=0, ddof=1) / math.sqrt(runs)
    # a stddev 10 % off is a variance 19-21 % off: the check resolves far less than that
    assert np.all(4 * se < 0.1), se
    assert np.all(np.abs(got.mean(axis=0) - 1.0) < np.maximum(4 * se, 0.02)), (got.mean(axis=0), se)
    assert np.all(np.mean(plain, axis=0) > 100)
    white = rng.standard_normal((nf, 1))
    assert hac_lags(white) <= 2


def test_misfit_ranges_find_the_bump():
    f = np.arange(10.0, 250.0, 4.0)
    excess = np.where((f >= 60) & (f <= 90), 50.0, 1.0)
    ranges = misfit_ranges(f, excess)
    lo, hi, share = ranges[0]
    assert 60 <= lo <= 62 and 86 <= hi <= 90 and share > 0.5
    assert misfit_ranges(f, np.zeros_like(f)) == ()


def _extra_mode(data: FRFData, f0: float, gain: float) -> FRFData:
    s = 2j * np.pi * data.f
    w0, z0 = 2 * np.pi * f0, 0.03
    extra = 1 + gain * (s**2) / (s**2 + 2 * z0 * w0 * s + w0**2)
    return FRFData(f=data.f, outputs=data.outputs, G=data.G * extra[:, None], cov=data.cov, dof=data.dof,
                   meta={"estimator": "periodic"})


def test_adequate_model_keeps_the_noise_uncertainty():
    data, _ = synthetic_frf(PAPER_TABLE1, F, OUT2, snr_db=40, periods=10, rng=np.random.default_rng(1))
    r = fit_two_mass(data, 1.0)
    u = with_model_error(r)
    assert u.uncertainty.kind == "noise" and u.stddev == r.stddev
    assert "explains the data to the noise" in u.uncertainty.verdict
    assert u.fit_table()["uncertainty"]["reported"] == "noise"


def test_second_resonance_in_the_band_widens_the_intervals_and_says_where():
    rng = np.random.default_rng(2)
    data, _ = synthetic_frf(PAPER_TABLE1, F, OUT2, snr_db=40, periods=10, rng=rng)
    bad = _extra_mode(data, 150.0, 0.05)
    r = fit_two_mass(bad, 1.0)
    u = with_model_error(r)
    assert not r.residual_check.adequate and u.uncertainty.kind == "model-error"
    lo, hi, _ = u.uncertainty.misfit_hz[0]
    assert lo <= 160 and hi >= 140, u.uncertainty.misfit_hz
    for n in ("J_M", "J_L", "K"):
        assert u.stddev[n] >= u.uncertainty.stddev_random[n] > 0
    # the refits leave out the band's ends, never the modes (20 and 40 Hz)
    for c in u.uncertainty.checks:
        assert not c.error and c.band_hz[0] < 20 * 0.9 and c.band_hz[1] > 40 * 1.1
    v = u.uncertainty.verdict
    assert "times the noise" in v and "Hz" in v and "J_M" in v and "model error included" in v
    assert u.fit_table()["uncertainty"]["reported"] == "model-error"
    assert u.covariance.endswith("+model-error")


def test_model_error_intervals_cover_the_truth_with_an_unmodelled_resonance():
    """A resonance of the structure above the two-mass modes (60 Hz), the same every run, noise new:
    the intervals with the model error cover the truth of J_M, J_L, K where the noise's do not."""
    rng = np.random.default_rng(7)
    runs, cover, cover_noise = 16, [], []
    for _ in range(runs):
        data, _ = synthetic_frf(PAPER_TABLE1, F, OUT2, snr_db=35, periods=10, rng=rng)
        r = with_model_error(fit_two_mass(_extra_mode(data, 60.0, 0.02), 1.0))
        for n in ("J_M", "J_L", "K"):
            err = abs(getattr(r.params, n) - getattr(PAPER_TABLE1, n))
            cover.append(err < 1.96 * r.stddev[n])
            cover_noise.append(err < 1.96 * r.uncertainty.stddev_noise[n])
    assert np.mean(cover_noise) < 0.6
    assert np.mean(cover) >= 0.85, np.mean(cover)


KUL = __import__("pathlib").Path(__file__).parent / "data" / "kul_motorbench_oddodd.csv.gz"
KUL_MAP = ["--map", "t=time_us:us", "--map", "tau_m=iq_A:A", "--map", "r=iq_ref_A:A", "--map", "theta_m=theta_motor_rad",
           "--map", "theta_l=-theta_load_rad", "--gear-ratio", "1"]


@pytest.fixture(scope="module")
def kul_meta(tmp_path_factory):
    """The KU Leuven bench's odd-odd log (its load encoder counts the other way: negated by the
    mapping) with a sidecar that declares its input measured (the q-current)."""
    folder = tmp_path_factory.mktemp("kul")
    (folder / "kul.toml").write_text('[experiment]\ntau_m = "measured"\n')
    return folder / "kul.toml"


def test_kul_bench_full_band_interval_holds_the_narrower_bands(kul_meta, cli_run):
    import json

    fits = {}
    for band in (None, "13:150", "13:100"):
        args = ["fit", KUL, *KUL_MAP, "--meta", kul_meta, "--out", kul_meta.parent / f"{band}.toml", "--json"]
        code, out, err = cli_run(args + (["--band", band] if band else []))
        assert code == 0, err
        fits[band] = json.loads(out)
    full = fits[None]
    u = full["fit"]["uncertainty"]
    assert u["reported"] == "model-error" and full["fit"]["input"] == "measured" and full["fit"]["model"] == "continuous"
    for band in ("13:150", "13:100"):
        for n in ("J_M", "J_L", "K"):
            lo, hi = full["interval95"][n]
            assert lo <= fits[band]["parameters"][n] <= hi, (band, n, fits[band]["parameters"][n], (lo, hi))
    # the verdict in words, on the terminal too
    assert "times the noise; the misfit is at" in u["verdict"] and "J_M" in u["verdict"]
    code, out, err = cli_run(["fit", KUL, *KUL_MAP, "--meta", kul_meta, "--out", kul_meta.parent / "t.toml"])
    assert "model error included" in err and "misfit is at" in err


def test_distortion_from_the_detection_lines_of_one_realization_matches_the_spread_over_many():
    """Odd-odd multisine through a plant with a cubic output term: the distortion variance at the
    excited lines estimated from one realization's odd detection lines agrees with the spread of
    the FRF over 10 realizations (the BLA estimate), and it enters the covariance."""
    from scipy.signal import lfilter

    from sysid.periodic import frf_periodic

    n, P, M = 1024, 4, 10
    lines = np.arange(5, 200, 4)  # 4k + 1: odd, every other odd line a detection line
    rng = np.random.default_rng(4)
    b, a = [0.02, 0.0], [1.0, -1.6, 0.7]  # a resonant discrete plant
    u_all, y_all = [], []
    for _ in range(M):
        X = np.zeros(n // 2 + 1, complex)
        X[lines] = np.exp(2j * np.pi * rng.random(len(lines)))
        u = np.tile(np.fft.irfft(X, n), P + 1)
        u /= u.std()
        x = lfilter(b, a, u)
        y = x + 3.0 * x**3 + 1e-4 * rng.standard_normal(len(u))
        u_all.append(u)
        y_all.append(y)
    one = frf_periodic(u_all[0], y_all[0], fs=1.0, samples_per_period=n, lines=lines, transient_periods=1)
    assert one.meta["distortion"]["distortion_significant"] and one.meta["distortion"]["source"] == "odd detection lines"
    assert np.all(np.real(np.diagonal(one.cov, axis1=1, axis2=2)) >= one.dist_var - 1e-30)
    many = frf_periodic(np.concatenate(u_all), np.concatenate(y_all), fs=1.0, samples_per_period=n, lines=lines,
                        start_samples=[k * (P + 1) * n for k in range(M)], transient_periods=1)
    # the BLA's distortion variance is that of the mean over M realizations: M times smaller
    ratio = np.median(one.dist_var[:, 0] / (M * many.dist_var[:, 0]))
    assert 0.6 < ratio < 1.6, ratio


def test_quadratic_gear_damping_is_the_torque_the_simulator_transmits():
    """The bench option the model lacks: the transmitted torque is K dtheta + c |d dtheta/dt| d dtheta/dt
    at every sample (true states), and 0 leaves the bench as it was."""
    from sysid.simulator import ideal_bench, simulate

    rng = np.random.default_rng(0)
    u = 0.3 * rng.standard_normal(4000)
    c = 0.02
    base = ideal_bench(fs=5000.0)
    st = simulate(base.replace(gear_damping_quadratic=c), 4000, tau_ff=u).states
    R = base.plant.R
    d = st["theta_m"] / R - st["theta_l"]
    dd = st["omega_m"] / R - st["omega_l"]
    expected = base.plant.K * d + c * np.abs(dd) * dd
    assert np.allclose(st["tau_s"], expected, rtol=1e-9, atol=1e-12)
    assert np.max(np.abs(c * np.abs(dd) * dd)) > 1e-3 * np.max(np.abs(st["tau_s"]))  # the term matters here
    plain = simulate(base, 4000, tau_ff=u).states
    assert np.array_equal(simulate(base.replace(gear_damping_quadratic=0.0), 4000, tau_ff=u).states["tau_s"], plain["tau_s"])


def test_model_error_stddev_matches_the_spread_a_fixed_misfit_leaves():
    """Guard of the model-error stddev (a 10 % error in it fails here). A smooth misfit the same
    in every run (the load output's FRF rotated by 1 % over every 60 lines, as large as the noise
    per line), new noise each run: the estimates spread as the noise moves them about the model's
    best fit of the misfit FRF, with the covariance ``(2 Re J^H C^-1 J)^-1`` at that fit (first
    order; checked below against the runs), and the misfit hardly pulls them. The reported
    variance over that must have a median of 1 within 4 standard errors (from the runs' own
    spread), a tolerance that stays below the 0.17 a 10 % error in the stddev makes; the median,
    because a band check finds a significant shift in a few runs. The covariance from the
    residuals line by line, which counts the misfit as error of every line, fails the check."""
    from dataclasses import replace

    from sysid.twomass import FIT_NAMES, model_frf, model_jacobian

    F_ = np.geomspace(2.0, 300.0, 240)
    k = np.arange(len(F_))
    factor = np.ones((len(F_), 2), dtype=complex)
    factor[:, 1] = 1 + 0.01 * np.exp(2j * np.pi * k / 60)

    def misfit(data):
        return replace(data, G=data.G * factor, meta={**data.meta, "estimator": "periodic"})

    clean, C = synthetic_frf(PAPER_TABLE1, F_, OUT2, snr_db=40, periods=None, rng=np.random.default_rng(0))
    noise_free = replace(clean, G=model_frf(PAPER_TABLE1.as_dict(), 1.0, F_, OUT2))
    best = fit_two_mass(misfit(noise_free), 1.0, start=PAPER_TABLE1, multistart=False)
    values = {**best.params.as_dict(), "lag": 0.0, "k_ground": 0.0}
    dG = model_jacobian(values, 1.0, F_, OUT2)
    J = np.stack([dG[n] for n in FIT_NAMES], axis=-1)
    A = 2 * np.real(np.einsum("kip,kij,kjq->pq", J.conj(), np.linalg.inv(C), J))  # complex noise
    judged = ("J_M", "J_L", "K")
    known = np.array([np.linalg.inv(A)[FIT_NAMES.index(n), FIT_NAMES.index(n)] for n in judged])
    rng = np.random.default_rng(21)
    ratio, own, est = [], [], []
    for _ in range(60):
        data, _ = synthetic_frf(PAPER_TABLE1, F_, OUT2, snr_db=40, periods=None, rng=rng)
        r0 = fit_two_mass(misfit(data), 1.0, start=PAPER_TABLE1, multistart=False)
        r = with_model_error(r0)
        assert r.uncertainty.kind == "model-error"
        est.append([getattr(r.params, n) for n in judged])
        ratio.append([r.stddev[n] ** 2 for n in judged] / known)
        own.append([r0.stddev[n] ** 2 for n in judged] / known)
    # the reference holds: the runs' spread about the best fit matches it (chi-square, 59 dof)
    spread2 = np.mean((np.array(est) - [values[n] for n in judged]) ** 2, axis=0) / known
    assert np.all(np.abs(spread2 - 1) < 4 * math.sqrt(2 / len(est))), spread2
    ratio = np.array(ratio)
    q1, med, q3 = np.percentile(ratio, [25, 50, 75], axis=0)
    tol = 4 * 1.2533 * (q3 - q1) / 1.349 / math.sqrt(len(ratio))
    assert np.all(tol < 0.17), tol
    assert np.all(np.abs(med - 1) < tol), (med, tol)
    assert np.all(np.median(own, axis=0) > 1 + 0.17), np.median(own, axis=0)


def test_extension_pull_is_the_extended_least_squares_to_first_order():
    """For a linear model the first-order extension is exact: the shift is the extended fit's less
    the fit's, the gain the cost it takes out; and over noise draws the shift's variance is the
    Hausman variance (2000 draws: its sampling error is sqrt(2 / 2000) = 3 %, 4 of those allowed)."""
    from sysid.uncertainty import extended_residual, extension_pull

    rng = np.random.default_rng(8)
    nr, n = 200, 3
    J = rng.standard_normal((nr, n))
    E = (0.6 * J[:, :1] + rng.standard_normal((nr, 1)))  # correlated with a parameter
    A_inv = np.linalg.inv(J.T @ J)
    y = J @ [1.0, -2.0, 0.5] + 0.3 * E[:, 0] + rng.standard_normal(nr)
    x = np.linalg.lstsq(J, y, rcond=None)[0]
    xe = np.linalg.lstsq(np.hstack([J, E]), y, rcond=None)[0]
    r = y - J @ x  # the fit's residuals; their derivatives are -J and -E
    gain, delta, _ = extension_pull(-J, r, A_inv, -E)
    assert np.allclose(delta, xe[:n] - x)
    re = extended_residual(-J, r, -E)
    assert math.isclose(gain, r @ r - re @ re, rel_tol=1e-9)
    shifts = []
    for _ in range(2000):
        e = rng.standard_normal(nr)
        shifts.append(extension_pull(-J, e - J @ (A_inv @ (J.T @ e)), A_inv, -E)[1])
    var = extension_pull(-J, r, A_inv, -E)[2]
    assert np.all(np.abs(np.var(shifts, axis=0) / var - 1) < 4 * math.sqrt(2 / 2000)), np.var(shifts, axis=0) / var


def test_a_damping_in_the_torsion_is_named_and_its_pull_covered():
    """The two-mass model has its damping to ground; a bench with a damping in the torsion
    (``K -> K + D_S s``, the same every run, noise new) pulls J_M, J_L, K by several times the
    noise. The fit names the term (it explains nearly all of the excess), the shift the term makes
    removes the pull (its mean over the runs is 0 within 4 standard errors of the runs, where the
    fit's error is not), and the reported intervals cover the truth."""
    from dataclasses import replace

    from sysid.twomass import model_frf

    s = 2j * np.pi * F
    v = PAPER_TABLE1.as_dict()
    misfit = model_frf({**v, "K": v["K"] + 0.005 * s}, 1.0, F, OUT2) - model_frf(v, 1.0, F, OUT2)
    rng = np.random.default_rng(5)
    judged = ("J_M", "J_L", "K")
    err, corrected, z = [], [], []
    for _ in range(10):
        data, _ = synthetic_frf(PAPER_TABLE1, F, OUT2, snr_db=40, periods=10, rng=rng)
        r = with_model_error(fit_two_mass(replace(data, G=data.G + misfit, meta={"estimator": "periodic"}), 1.0))
        u = r.uncertainty
        assert u.kind == "model-error" and u.extension.label == "a damping in the torsion" and u.extension.share > 0.9
        assert "a damping in the torsion would make" in u.verdict
        err.append([(getattr(r.params, n) - v[n]) / u.stddev_random[n] for n in judged])
        corrected.append([(getattr(r.params, n) + u.extension.shift[n] - v[n]) / u.stddev_random[n] for n in judged])
        z.append([(getattr(r.params, n) - v[n]) / r.stddev[n] for n in judged])
    err, corrected = np.array(err), np.array(corrected)
    se = lambda a: a.std(axis=0, ddof=1) / math.sqrt(len(a))  # noqa: E731
    assert np.all(np.abs(err.mean(axis=0)) > 4 * se(err)), (err.mean(axis=0), se(err))
    assert np.all(np.abs(corrected.mean(axis=0)) < 4 * se(corrected)), (corrected.mean(axis=0), se(corrected))
    assert np.mean(np.abs(np.array(z)) < 1.96) >= 0.9, z


def test_a_payload_mode_is_named_and_its_effective_inertia_covered():
    """A payload of 1 % of J_L on a spring behind the load, resonating at 150 Hz (the load's inertia
    ``J_L + J_P (1 - phi(s))``, the same every run, noise new): the two-mass fit's J_L is the
    effective inertia near the modes, J_L + J_P pulled by several times the noise, and K with it.
    The fit names a mode at 150 Hz behind the load, its shift removes the pull (mean 0 within 4
    standard errors of the runs), and the intervals cover the rigid-payload limit."""
    from dataclasses import replace

    from sysid.twomass import model_frf

    s = 2j * np.pi * F
    v = PAPER_TABLE1.as_dict()
    J_P, w0, zeta = 0.01 * v["J_L"], 2 * np.pi * 150.0, 0.02
    phi = s**2 / (s**2 + 2 * zeta * w0 * s + w0**2)
    truth = {**v, "J_L": v["J_L"] + J_P}
    misfit = model_frf({**v, "J_L": v["J_L"] + J_P * (1 - phi)}, 1.0, F, OUT2) - model_frf(truth, 1.0, F, OUT2)
    rng = np.random.default_rng(6)
    judged = ("J_M", "J_L", "K")
    err, corrected, z = [], [], []
    for _ in range(10):
        data, _ = synthetic_frf(PAPER_TABLE1.replace(J_L=truth["J_L"]), F, OUT2, snr_db=40, periods=10, rng=rng)
        r = with_model_error(fit_two_mass(replace(data, G=data.G + misfit, meta={"estimator": "periodic"}), 1.0))
        u = r.uncertainty
        assert u.kind == "model-error" and u.extension.used and "behind the load" in u.extension.label
        assert 145 <= float(u.extension.label.split(" Hz")[0].split()[-1]) <= 156, u.extension.label
        err.append([(getattr(r.params, n) - truth[n]) / u.stddev_random[n] for n in judged])
        corrected.append([(getattr(r.params, n) + u.extension.shift[n] - truth[n]) / u.stddev_random[n] for n in judged])
        z.append([(getattr(r.params, n) - truth[n]) / r.stddev[n] for n in judged])
    err, corrected = np.array(err), np.array(corrected)
    se = lambda a: a.std(axis=0, ddof=1) / math.sqrt(len(a))  # noqa: E731
    assert np.all(np.abs(err.mean(axis=0)[1:]) > 4 * se(err)[1:]), (err.mean(axis=0), se(err))  # J_L, K
    assert np.all(np.abs(corrected.mean(axis=0)) < 4 * se(corrected)), (corrected.mean(axis=0), se(corrected))
    assert np.mean(np.abs(np.array(z)) < 1.96) >= 0.9, z

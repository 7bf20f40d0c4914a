"""Non-periodic logs: the excited band, the LPM on a free-running joint, and `sysid fit` end to end."""

import json

import numpy as np
import pytest
from scipy import stats

from sysid.errors import InputError
from sysid.twomass import sampled_frf
from sysid.nonperiodic import excited_band, frf_lpm
from sysid.random_excitation import ChirpExcitation, NoiseExcitation
from sysid.simulator import cobot_bench, ideal, simulate

from conftest import run_cli

FS = 2000.0
OUTS = ("theta_m", "theta_l", "tau_s")


def _free_joint(exc, seed=0, damping=False):
    """The cobot joint without friction or hysteresis, quantized encoders and torque-sensor noise;
    ``damping=False``: D_M = D_L = 0, a pure double integrator plus the mode."""
    cfg = cobot_bench(fs=FS, seed=seed, curve=None)
    plant = cfg.plant if damping else cfg.plant.replace(D_M=0.0, D_L=0.0)
    cfg = ideal(cfg).replace(plant=plant, counts_m=2**17, counts_l=2**19, tau_s_noise=0.1)
    res = simulate(cfg, exc.samples, tau_ff=exc.signal())
    fr = res.frame
    y = np.column_stack([fr.theta_m, fr.theta_l, fr.tau_s])
    p = cfg.plant
    truth = dict(J_M=p.J_M, J_L=p.J_L, D_M=p.D_M, D_L=p.D_L, K=p.K, delay=0.0, lag=0.0, k_ground=0.0)
    return fr.tau_m.to_numpy(), y, truth, p.R


def _z_along(e, var, G0):
    """The error's component along G0 in units of its standard error, summed over the lines."""
    return np.real(np.conj(G0) * e / var).sum() / np.sqrt((np.abs(G0) ** 2 / var).sum() / 2)


def _errors(frf, truth, R, lo, hi, cols=(0, 1)):
    G0 = sampled_frf(truth, R, frf.f, FS, OUTS)
    m = (frf.f >= lo) & (frf.f < hi)
    e = (frf.G - G0)[m][:, list(cols)]
    return e, frf.noise_var[m][:, list(cols)], G0[m][:, list(cols)]


def test_excited_band_follows_the_input_power():
    lo, hi = excited_band(NoiseExcitation(fs=FS, duration=20.0, cutoff=300.0).signal(), FS)
    # a 4th-order low-pass is 20 dB below its pass band at 300 * 10**(20/80) = 533 Hz
    assert lo == 0.0 and 400.0 < hi < 600.0
    lo, hi = excited_band(ChirpExcitation(fs=FS, duration=20.0, fmin=2.0, fmax=200.0, tail=2.0).signal(), FS)
    assert 1.0 < lo < 2.0 and 200.0 <= hi < 230.0
    with pytest.raises(InputError, match="no power"):
        excited_band(np.zeros(4000), FS)


def test_lpm_on_a_double_integrator_follows_the_transient_at_the_lowest_lines():
    """The angles' transient of a free joint (D = 0) grows as 1/k toward DC: without the
    differences the local polynomial does not follow it and the FRF of the angles at 1-3 Hz is
    off by about 0.2 % (its noise estimate holds the misfit); with them the error is the noise's,
    a hundred times smaller, and consistent with the variance reported."""
    u, y, truth, R = _free_joint(NoiseExcitation(fs=FS, duration=40.0, cutoff=300.0, seed=4), seed=4)
    plain = frf_lpm(u, y, fs=FS, outputs=OUTS, differences=(0, 0, 0))
    new = frf_lpm(u, y, fs=FS, outputs=OUTS)
    assert new.meta["differences"] == {"theta_m": 2, "theta_l": 2, "tau_s": 0} and new.meta["transient_term"]
    rms = {}
    for name, frf in (("plain", plain), ("new", new)):
        e, var, G0 = _errors(frf, truth, R, 1.0, 3.0)
        rms[name] = np.sqrt(np.mean(np.abs(e / G0) ** 2))
    assert rms["plain"] > 30 * rms["new"], rms
    for lo, hi in ((0.1, 1.0), (1.0, 3.0), (3.0, 10.0)):
        e, var, G0 = _errors(new, truth, R, lo, hi)
        # the error's component along G0 in units of its standard error, summed over the lines
        z = np.real(np.conj(G0) * e / var).sum() / np.sqrt((np.abs(G0) ** 2 / var).sum() / 2)
        assert abs(z) < 4, (lo, z)


def test_lpm_covariance_matches_the_error_of_each_line():
    """|G - G0|^2 / var over the lines follows F(2, 2q) (the noise variance estimated with q
    complex degrees of freedom): the covariance the fit weights with is the scatter."""
    u, y, truth, R = _free_joint(NoiseExcitation(fs=FS, duration=40.0, cutoff=300.0, seed=5), seed=5, damping=True)
    frf = frf_lpm(u, y, fs=FS, outputs=OUTS)
    q = frf.dof
    e, var, _ = _errors(frf, truth, R, 0.5, 250.0, cols=(0, 1, 2))
    ratio = (np.abs(e) ** 2 / var).ravel()
    assert ratio.size > 2000
    p = stats.kstest(ratio, stats.f(2, 2 * q).cdf).pvalue
    assert p > 1e-3, p
    # a 10 % error in the variance moves the mean ratio by 10 %; its standard error here is ~2.5 %
    assert abs(ratio.mean() / stats.f(2, 2 * q).mean() - 1) < 0.06


def test_a_chirp_is_fitted_without_the_transient_term():
    u, y, truth, R = _free_joint(ChirpExcitation(fs=FS, duration=30.0, fmin=0.5, fmax=300.0, tail=5.0), seed=6,
                                 damping=True)
    frf = frf_lpm(u, y, fs=FS, outputs=OUTS)
    assert frf.meta["input_spectrum"] == "smooth (a sweep)" and not frf.meta["transient_term"]
    assert frf.meta["input_roughness"] < 0.1
    e, var, G0 = _errors(frf, truth, R, 1.0, 100.0)
    z = np.real(np.conj(G0) * e / var).sum() / np.sqrt((np.abs(G0) ** 2 / var).sum() / 2)
    assert abs(z) < 4, z
    assert np.mean(np.abs(e) ** 2 / var) < 1.5  # not too small a covariance


def test_lpm_holds_the_measured_motor_friction_out():
    """A free joint with Coulomb friction on the motor, driven by noise: the single-input LPM
    gives the best linear approximation, whose low lines the friction pulls far off the plant
    (tens of standard errors); with ``sign(omega_M)`` as a measured second input the FRF is the
    plant's within its noise at every band."""
    from sysid.log_frf import friction_signal
    from sysid.simulator import Friction

    exc = NoiseExcitation(fs=FS, duration=20.0, cutoff=300.0, seed=7)
    cfg = ideal(cobot_bench(fs=FS, seed=7, curve=None)).replace(
        counts_m=2**17, counts_l=2**19, tau_s_noise=0.1, motor_friction=Friction(coulomb=0.02, smoothing_velocity=0.02))
    fr = simulate(cfg, exc.samples, tau_ff=exc.signal()).frame
    u, y = fr.tau_m.to_numpy(), np.column_stack([fr.theta_m, fr.theta_l, fr.tau_s])
    p = cfg.plant
    truth = dict(J_M=p.J_M, J_L=p.J_L, D_M=p.D_M, D_L=p.D_L, K=p.K, delay=0.0, lag=0.0, k_ground=0.0)

    class _Log:  # what friction_signal reads of a log
        @staticmethod
        def signal(name):
            return fr[name].to_numpy()

    s = friction_signal(_Log, FS, 450.0)
    plain = frf_lpm(u, y, fs=FS, outputs=OUTS)
    held = frf_lpm(u, y, fs=FS, outputs=OUTS, measured_torques=s)
    assert held.meta["measured_torques"] == 1 and held.dof >= 7
    assert _z_along(*_errors(plain, truth, p.R, 0.1, 1.0)) < -8
    for lo, hi in ((0.1, 3.0), (3.0, 30.0), (30.0, 300.0)):
        z = _z_along(*_errors(held, truth, p.R, lo, hi))
        assert abs(z) < 4, (lo, hi, z)
    e, var, _ = _errors(held, truth, p.R, 3.0, 300.0)
    q = held.dof  # |G - G0|^2 / var follows F(2, 2q): the variance is the scatter's
    assert abs(np.mean(np.abs(e) ** 2 / var) / stats.f(2, 2 * q).mean() - 1) < 0.15


def test_fit_of_a_noise_log_with_motor_friction(tmp_path):
    """End to end on the cobot bench with the motor's Coulomb and Stribeck friction, noise
    excitation, the joint running free: J_M, J_L, K and D_M within 4 of their stddevs (which
    bench/bench_nonperiodic.py finds calibrated over 40 logs); as a best linear approximation D_M
    was 160 % high, tens of stddevs."""
    from sysid.log_fit import fit_logs
    from sysid.logs import read_log

    log = tmp_path / "noise.csv"
    code, _, err = run_cli(["simulate", "noise", "-o", log, "--curve", "linear", "--set", "hysteresis=0", "--seed", "12",
                            "--duration", "20", "-q"])
    assert code == 0, err
    res = fit_logs([read_log(log)], 101.0)
    assert res.frf.meta["measured_friction"].startswith("motor")
    truth = {"J_M": 1.2e-4, "J_L": 2.1, "K": 2.4e4, "D_M": 5.0e-4}
    for name, value in truth.items():
        got, sd = getattr(res.params, name), res.stddev[name]
        assert abs(got - value) < 4 * sd, (name, got, sd)
    for name in ("J_M", "J_L", "K"):
        assert abs(getattr(res.params, name) / truth[name] - 1) < 0.01
    assert any("held out of the FRF" in w for w in res.warnings)


@pytest.mark.parametrize("kind, args", [("noise", ["--duration", "12"]),
                                        ("chirp", ["--duration", "10", "--fmin", "1", "--tail", "4"])])
def test_fit_of_a_non_periodic_log_end_to_end(tmp_path, kind, args):
    """A short noise- or chirp-excited cobot log, the joint running free: `sysid fit` picks the band
    from the input's power, converges and lands on J_M, J_L, K within 4 of its stddevs."""
    log = tmp_path / f"{kind}.csv"
    code, _, err = run_cli(["simulate", kind, "-o", log, "--curve", "linear", "--set", "hysteresis=0", "--seed", "11",
                            "-q", *args])
    assert code == 0, err
    code, out, err = run_cli(["fit", log, "-o", tmp_path / "p.toml", "--json"])
    assert code == 0, err
    res = json.loads(out)
    params, sd = res["parameters"], res["stddev"]
    truth = {"J_M": 1.2e-4, "J_L": 2.1, "K": 2.4e4}
    for name, value in truth.items():
        assert abs(params[name] - value) < 4 * sd[name], (name, params[name], sd[name])
        assert abs(params[name] / value - 1) < 0.01
    notes = " ".join(res["fit"]["warnings"])
    assert "where the input has power" in notes
    assert ("smooth (a sweep)" in notes) == (kind == "chirp")
    assert "friction is held out of the FRF" in notes and "friction not estimated" not in notes
    # a declared sweep (1-300 Hz): no line below its start
    assert (res["fit"]["band_hz"][0] >= 1.0) == (kind == "chirp")
    assert ("within the sidecar's sweep" in notes) == (kind == "chirp")


def test_band_source_and_position_loop_note(tmp_path):
    """The band of a non-periodic FRF: from the input's power unless given; a closed-loop
    non-periodic log is told what the position loop does to friction."""
    from sysid.log_frf import frf_from_log
    from sysid.logs import read_log
    from sysid.nonperiodic import nonperiodic_notes

    log = tmp_path / "n.csv"
    code, _, err = run_cli(["simulate", "noise", "-o", log, "--duration", "4", "--ideal", "--position-loop", "5", "-q"])
    assert code == 0, err
    lg = read_log(log)
    auto = frf_from_log(lg)
    assert auto.method == "closed-loop" and auto.meta["selection"]["band_source"] == "input power"
    assert auto.f[-1] <= auto.meta["excited_band_hz"][1] < 600.0
    given = frf_from_log(lg, band=(2.0, 100.0))
    assert given.meta["selection"]["band_source"] == "given" and given.f[0] >= 2.0 and given.f[-1] <= 100.0
    notes = " ".join(nonperiodic_notes(auto))
    assert "where the input has power" in notes and "position loop" in notes
    assert "position loop" not in " ".join(nonperiodic_notes(given)) or given.method == "closed-loop"


def test_excitation_signals_and_their_sidecar(tmp_path):
    n = NoiseExcitation(fs=FS, duration=5.0, cutoff=200.0, rms=0.2, seed=3)
    x = n.signal()
    assert x.size == 10000 and abs(x.std() - 0.2) < 1e-12 and np.array_equal(x, n.signal())
    assert not np.array_equal(x, NoiseExcitation(fs=FS, duration=5.0, cutoff=200.0, rms=0.2, seed=4).signal())
    c = ChirpExcitation(fs=FS, duration=5.0, fmin=1.0, fmax=100.0, rms=0.2, tail=1.0)
    y = c.signal()
    assert y.size == 12000 and np.all(y[10000:] == 0) and abs(y[:10000].std() - 0.2) < 0.01
    assert n.to_table()["kind"] == "noise" and "samples_per_period" not in c.to_table()
    for bad, match in ((dict(cutoff=1200.0), "cutoff"), (dict(order=0), "order"), (dict(duration=-1.0), "duration")):
        with pytest.raises(InputError, match=match):
            NoiseExcitation(fs=FS, **{"duration": 5.0, **bad})
    with pytest.raises(InputError, match="sweep"):
        ChirpExcitation(fs=FS, duration=5.0, sweep="cubic")
    code, _, err = run_cli(["simulate", "chirp", "-o", tmp_path / "c.csv", "--fmax", "1500"])
    assert code == 2 and "fmax" in err and "Traceback" not in err and not (tmp_path / "c.csv").exists()
    code, _, err = run_cli(["simulate", "noise", "-o", tmp_path / "n.csv", "--position-loop", "-1"])
    assert code == 2 and "--position-loop" in err

"""Known torques in the fit: friction and cogging as torque terms through their measured FRFs.

A torque of known shape (friction ``F(omega)``, cogging ``sin``/``cos(n theta_M)``) enters the
model through its FRF from the motor torque, measured with the same estimator, periods and
leakage as the log's FRF (:class:`TorqueTerm`). This module builds those terms from the logs, on
the record bins of each realization, and, once the fit has converged, keeps apart only the bins
that matter at the fitted plant (:func:`exact_terms`).
"""

from __future__ import annotations

from dataclasses import dataclass
from dataclasses import replace as _replace
from functools import cached_property

import numpy as np

from .fit_result import FitResult
from .frf_data import FRFData
from .friction import CoulombEstimate, friction_velocity, kink_of, sign_triangle_mean, stribeck_signal
from .leakage import applied_differences, difference_factors, leakage_apply, leakage_rows
from .log_frf import frf_from_logs, measured_friction_of, steady_records
from .model import PARAMETER_NAMES, TwoMassParams
from .twomass import plant_frf

__all__ = [
    "TorqueTerm",
    "basis_columns",
    "realization_rows",
]


@dataclass(frozen=True)
class TorqueTerm:
    """A torque of known shape and unknown size acting on the plant (friction, cogging).

    The torque is ``h @ coef``, ``h`` basis signals of the log (``sign(omega)``, a Stribeck
    shape, ``sin``/``cos(n theta_M)``), and acts on the plant directly, not through the drive:
    the measured FRF is ``G - (P_M h) @ coef`` for a torque on the motor (opposing the drive) and
    ``G + (G_dL h) @ coef`` for one on the load (:func:`plant_frf`; ``d_L`` opposes the load),
    where ``(P h)`` is the estimator's FRF from the motor torque to the basis signals as they
    reach each output through the plant ``P``. That is linear in ``P`` on the record's bins
    (:func:`sysid.leakage.leakage_map`): ``groups`` holds, per group of basis signals, the bin
    frequencies ``fu`` [Hz] (nu,), per line the indices ``idx`` (nf, ne) into them and the
    weights ``A`` (nb_g, nf, ne), so that basis ``b`` reaches the outputs as
    ``sum_e A[b, :, e] P(fu[idx[:, e]])``. Where the estimator differenced the outputs before its
    leakage step (:func:`sysid.leakage.leakage_map`) the weights differ per output: ``A`` is then
    (nb_g, nf, ne, ny + 1), the last slot the undifferenced weights ``A0`` (the basis' own FRF),
    with which a plant taken as flat over a line's bins is evaluated: an output differenced ``d``
    times sees ``P D^d`` over the bins (``D = 1 - exp(-2 pi j f / fs)``), and for an angle of a
    free joint (``P ~ 1 / f^2``, ``d = 2``) that, not ``P``, is flat. Terms measured at the lines alone
    (:meth:`at_lines`: ``P`` taken as flat over each line's bins) have one entry per line. The
    coefficients ``names`` are parameters of the fit (linear), started at ``coef``. The measured
    FRFs carry the realization's own nonlinear pattern, which separates Coulomb friction from
    viscous damping even at the excited lines alone.
    """

    side: str
    names: tuple
    coef: np.ndarray  # (nb,) start values [N m]
    groups: tuple  # ((fu, idx, A), ...); column 0 of idx: the line itself
    exact: bool = False  # on the bins (else P at the line: the screening and the fits before the last)

    @classmethod
    def at_lines(cls, side: str, names, coef, f: np.ndarray, H: np.ndarray) -> "TorqueTerm":
        """A term whose basis FRFs ``H`` (nf, nb) act at the lines ``f`` [Hz] alone."""
        f = np.asarray(f, dtype=float)
        H = np.asarray(H, dtype=complex).reshape(len(f), -1)
        return cls(side, tuple(names), np.asarray(coef, dtype=float), ((f, np.arange(len(f))[:, None], H.T[:, :, None]),))

    @property
    def H(self) -> np.ndarray:
        """The basis signals' FRFs themselves (nf, nb), with ``P = 1``."""
        return np.concatenate([_flat(A).sum(axis=2).T for _fu, _idx, A in self.groups], axis=1)

    @cached_property
    def _evaluated(self) -> tuple:
        """The groups :meth:`columns` evaluates: the bins, or (not ``exact``) each line alone with
        its bins' weights summed (``P`` flat over them), derived once."""
        if self.exact:
            return self.groups
        return tuple((fu[idx[:, 0]], np.arange(len(idx))[:, None], _flat(A).sum(axis=2, keepdims=True))
                     for fu, idx, A in self.groups)

    def take(self, keep: np.ndarray) -> "TorqueTerm":
        """The term at the lines where the boolean ``keep`` (nf,) is True."""
        keep = np.asarray(keep, dtype=bool)
        return _replace(self, groups=tuple((fu, idx[keep], A[:, keep]) for fu, idx, A in self.groups))

    def head(self, nb: int) -> tuple:
        """The groups of the first ``nb`` basis signals."""
        out = []
        for fu, idx, A in self.groups:
            if nb <= 0:
                break
            out.append((fu, idx, A[:nb]))
            nb -= len(A)
        return tuple(out)

    @cached_property
    def _operators(self) -> tuple:
        """Per group of :attr:`_evaluated`, the sums over each line's bins as sparse matrices: one
        (nb nf, nu) matrix per output (per-output weights) or one for all, row ``b nf + f`` holding
        ``A[b, f, e]`` at column ``idx[f, e]`` (repeated bins summed), so that ``W @ P(fu)`` is
        ``sum_e A[b, f, e] P(fu[idx[f, e]])`` without gathering ``P`` at every (line, bin) pair:
        on a long log's friction term (hundreds of bins a line) that gather was most of a fit's
        model evaluations."""
        from scipy.sparse import csr_matrix

        ops = []
        for fu, idx, A in self._evaluated:
            nb, nf, ne = A.shape[:3]
            rows = np.broadcast_to(np.arange(nb * nf).reshape(nb, nf, 1), (nb, nf, ne)).ravel()
            cols = np.broadcast_to(idx, (nb, nf, ne)).ravel()
            weights = [A[..., y] for y in range(A.shape[3] - 1)] if A.ndim == 4 else [A]
            ops.append(tuple(csr_matrix((w.ravel(), (rows, cols)), shape=(nb * nf, len(fu))) for w in weights))
        return tuple(ops)

    def columns(self, values: dict, R: float, outputs, jacobian: bool = False):
        """``(P h)`` (nf, ny, nb) at the plant ``values``, and with ``jacobian`` its derivatives
        (name -> (nf, ny, nb)) for the names of :func:`plant_frf`."""
        T, dT = [], []
        names = PARAMETER_NAMES + ("k_ground",)
        for (fu, idx, A), ops in zip(self._evaluated, self._operators):
            out = plant_frf(values, R, fu, outputs, source=self.side, jacobian=jacobian)
            P = out[0] if jacobian else out
            nb, nf = A.shape[:2]
            ny = P.shape[1]
            if len(ops) == 1:  # the same weights for every output
                T.append((ops[0] @ P).reshape(nb, nf, ny).transpose(1, 2, 0))
            else:
                T.append(np.stack([ops[y] @ P[:, y] for y in range(ny)], axis=0).reshape(ny, nb, nf).transpose(2, 0, 1))
            if jacobian:
                D = np.stack([out[1][n] for n in names], axis=-1)  # (nu, ny, np)
                n_p = D.shape[2]
                if len(ops) == 1:
                    dT.append((ops[0] @ D.reshape(len(fu), -1)).reshape(nb, nf, ny, n_p).transpose(3, 1, 2, 0))
                else:
                    dT.append(np.stack([ops[y] @ D[:, y, :] for y in range(ny)], axis=0)
                              .reshape(ny, nb, nf, n_p).transpose(3, 2, 0, 1))
        T = np.concatenate(T, axis=-1)
        if not jacobian:
            return T
        dT = np.concatenate(dT, axis=-1)
        return T, {n: dT[i] for i, n in enumerate(names)}

    def model_term(self, values: dict, R: float, outputs, jacobian: bool = False):
        """The term added to the model FRF (nf, ny) at ``values`` (which hold the coefficients),
        and with ``jacobian`` its derivatives: plant parameters, then coefficients."""
        c = np.array([values.get(n, c0) for n, c0 in zip(self.names, self.coef)])
        sign = -1.0 if self.side == "motor" else 1.0
        if not jacobian:
            return sign * (self.columns(values, R, outputs) @ c)
        T, dT = self.columns(values, R, outputs, jacobian=True)
        d = {n: sign * (v @ c) for n, v in dT.items()}
        d.update({n: sign * T[:, :, b] for b, n in enumerate(self.names)})
        return sign * (T @ c), d


def _flat(A: np.ndarray) -> np.ndarray:
    """The undifferenced weights (nb, nf, ne) of a group's ``A`` (:class:`TorqueTerm`)."""
    return A[..., -1] if A.ndim == 4 else A


def _with_flat(A: np.ndarray, bins: np.ndarray, N: int, differences) -> np.ndarray:
    """Per-output weights ``A`` (nl, ne, nb, ny) of :func:`sysid.leakage.leakage_apply` with the
    undifferenced ones appended as a last output slot (nl, ne, nb, ny + 1)."""
    d0 = np.asarray(differences, dtype=int)
    d0 = d0[:, :1] if d0.ndim == 2 else int(d0[0])  # per line (nl, 1) where the differences stop above a line
    D = difference_factors(bins, N, d0)[..., 0]  # (nl, ne)
    A0 = A[..., 0] * (D[:, :1] / D)[:, :, None]  # the weights of output 0 without its ratio D(c + o)^d / D(c)^d
    return np.concatenate([A, A0[..., None]], axis=3)


def basis_columns(*parts) -> np.ndarray:
    """Basis signals, each (n,) or rows (m, n), as the columns of one (n, nb) array stored a signal
    at a time (Fortran order): filled from rows without the strided copy of ``np.column_stack``
    (on a long log, half a second for three signals), and each column contiguous for the FFTs of
    :func:`sysid.longfft.periods_rfft` and the FRF estimators. The same values as ``column_stack``."""
    rows = [np.atleast_2d(np.asarray(p, dtype=float)) for p in parts]
    out = np.empty((sum(len(r) for r in rows), rows[0].shape[1]))
    i = 0
    for r in rows:
        out[i : i + len(r)] = r
        i += len(r)
    return out.T


@dataclass(frozen=True)
class TorqueSpec:
    """A torque to model: its side, coefficient names, start values and basis signals per log."""

    side: str
    names: tuple
    coef: np.ndarray
    signals: list  # per log: (n, nb) basis signals
    boxed: tuple  # per basis: a triangle mean (:func:`triangle_mean`; sinc^2 to divide out)


def friction_spec(logs, est: CoulombEstimate, f_max: float, params: TwoMassParams) -> TorqueSpec:
    """Friction of ``est``'s side: ``basis(omega)`` under the triangle weight; ``f_max`` the band
    edge [Hz] (:func:`sample_velocity`), ``params`` the inertias for the friction's kink."""
    angle = "theta_m" if est.side == "motor" else "theta_l"
    nb = len(est.coefficients)
    signals = []
    for lg in logs:
        kink = kink_of(est, params, lg.dt)
        omega = friction_velocity(lg.signal(angle), lg.dt, f_max, kink)
        cols = [sign_triangle_mean(omega, kink)]  # the Coulomb basis exactly; the Stribeck shape by sub-samples
        cols += [stribeck_signal(omega, est.stribeck_velocity, kink)] if nb > 1 else []
        signals.append(basis_columns(*cols))
    return TorqueSpec(est.side, est.names, est.coefficients, signals, (True,) * nb)


def cogging_spec(logs, orders) -> TorqueSpec:
    """Cogging torque ``a_n sin(n theta_M) + b_n cos(n theta_M)`` of the given orders (per motor revolution)."""
    names = tuple(f"cogging{n}_{f}" for n in orders for f in ("sin", "cos"))
    signals = [basis_columns(*[f(n * lg.signal("theta_m")) for n in orders for f in (np.sin, np.cos)]) for lg in logs]
    return TorqueSpec("motor", names, np.zeros(len(names)), signals, (False,) * len(names))


def log_counts(m: dict, n_logs: int) -> list | None:
    """Realizations per log of a periodic FRF's ``meta`` (None when it is not one of ``n_logs`` logs)."""
    if m.get("estimator") != "periodic" or "start_samples" not in m:
        return None
    counts = [e["realizations"] for e in m["logs"]] if "logs" in m else [len(m["start_samples"])]
    return counts if len(counts) == n_logs and sum(counts) == len(m["start_samples"]) else None


def dropped_per_log(frf: FRFData, n_logs: int) -> list | None:
    """The transient periods ``frf`` dropped, per log and realization: the FRFs of the torque
    signals and the friction regression use the same (the estimator's detection would judge
    other signals differently)."""
    m = frf.meta if isinstance(frf.meta, dict) else {}
    counts = log_counts(m, n_logs)
    if counts is None or "periods_dropped" not in m:
        return None
    starts = np.cumsum([0] + counts)
    return [[int(d) for d in m["periods_dropped"][a:b]] for a, b in zip(starts[:-1], starts[1:])]


def build_torque_terms(logs, specs, frf: FRFData, frf_options: dict, rows: list | None = None) -> list:
    """:class:`TorqueTerm` of each spec, measured as the estimator of ``frf`` measures the outputs.

    A periodic ``frf``: each realization's record (its steady periods) through
    :func:`sysid.leakage.leakage_map`, the realizations averaged, so that the term is exact on the
    record's bins. Where a basis signal is not periodic (cogging of a drifting motor, friction)
    its content in the bins around a line enters the estimator's leakage step there through the
    plant, which at the lowest lines changes steeply from bin to bin; evaluated at the line alone,
    that left J_M 1.5 stddev high on a noise-free cobot bench. Otherwise the basis signals go
    through the estimator in place of the outputs (at most three per pass), at the lines. Empty
    when the lines differ. ``rows``: :func:`realization_rows` of these logs and ``frf`` when the
    caller has them (a fit computes them once), else computed here.
    """
    m = frf.meta if isinstance(frf.meta, dict) else {}
    if log_counts(m, len(logs)) is not None:
        rows = realization_rows(logs, frf) if rows is None else rows
        return [_binned_term(sp, m, rows) for sp in specs]
    signals = [(i, b) for i, sp in enumerate(specs) for b in range(len(sp.names))]
    if m.get("measured_friction"):  # the LPM held the motor friction out: so for the basis signals
        frf_options = dict(frf_options, measured_friction=[measured_friction_of(lg) for lg in logs])
    H = {}
    slots = ("theta_m", "theta_l", "tau_s")  # carriers of the basis signals through the estimator
    for start in range(0, len(signals), len(slots)):
        chunk = signals[start : start + len(slots)]
        marked = []
        for k, lg in enumerate(logs):
            data = lg.data[[c for c in ("t", "tau_m", "r") if c in lg.data]].copy()
            for slot, (i, b) in zip(slots, chunk):
                data[slot] = specs[i].signals[k][:, b]
            marked.append(_replace(lg, data=data))
        fr = frf_from_logs(marked, outputs=slots[: len(chunk)], **frf_options)
        if fr.f.shape != frf.f.shape or not np.allclose(fr.f, frf.f):
            return []
        fs = float(fr.meta.get("fs", 1.0 / logs[0].dt))
        for j, (i, b) in enumerate(chunk):
            H[i, b] = fr.G[:, j] / np.sinc(fr.f / fs) ** 2 if specs[i].boxed[b] else fr.G[:, j]
    return [TorqueTerm.at_lines(sp.side, sp.names, sp.coef, frf.f, np.column_stack([H[i, b] for b in range(len(sp.names))]))
            for i, sp in enumerate(specs)]


def _differenced_upto(m: dict, j: int, n_per: int, lines: np.ndarray):
    """The highest line (of ``lines``) realization ``j``'s differences were applied at (None: all)."""
    hz = (m.get("differenced_up_to_hz") or [None] * (j + 1))[j]
    if hz is None:
        return None
    return int(lines[np.argmin(np.abs(lines * (float(m["fs"]) / n_per) - hz))])


def realization_rows(logs, frf: FRFData) -> list | None:
    """Per realization of a periodic ``frf`` of ``logs``: its log, its record and the estimator's
    rows (:func:`sysid.leakage.leakage_rows`, a DFT of the record of ``tau_m``, with the difference
    orders the estimator chose for each output), shared by every
    basis signal. A fit measures its torque terms several times on the same records (friction,
    each Stribeck candidate, cogging): it computes these once and passes them to
    :func:`build_torque_terms`. None when ``frf`` is not a periodic estimate of these logs."""
    m = frf.meta if isinstance(frf.meta, dict) else {}
    if log_counts(m, len(logs)) is None:
        return None
    outputs = frf.outputs
    n_per, lines = int(m["samples_per_period"]), np.asarray(m["lines"], dtype=int)
    diffs = m.get("differences")
    if diffs is not None and not any(dj.get(o, 0) for dj in diffs for o in outputs):
        diffs = None  # no output differenced: the weights the same for every output
    out = []
    for j, (k, _a, _steady, rows) in enumerate(steady_records(m, len(logs))):
        rec = slice(int(rows[0]), int(rows[-1]) + 1) if rows[-1] - rows[0] + 1 == rows.size else rows
        d = None if diffs is None else tuple(int(diffs[j].get(o, 0)) for o in outputs)
        d_in = int(diffs[j].get("tau_m", 0)) if diffs is not None else 0
        upto = _differenced_upto(m, j, n_per, lines)
        out.append((k, rec, leakage_rows(logs[k].signal("tau_m")[rec], n_per, lines, differences=d, input_difference=d_in,
                                         upto=upto), d if d is None or upto is None else applied_differences(lines, d, upto)))
    return out


def _binned_term(sp: "TorqueSpec", m: dict, rows: list) -> TorqueTerm:
    """``sp``'s term on the record bins of a periodic FRF's realizations (``m`` its meta, ``rows``
    from :func:`realization_rows`)."""
    fs = float(m["fs"])
    boxed = np.array(sp.boxed, dtype=bool)
    freqs, weights = [], []
    for k, rec, row, d in rows:
        bins, A, N = leakage_apply(row, sp.signals[k][rec])  # (nl, ne, nb) or (nl, ne, nb, ny)
        if A.ndim == 4:
            A = _with_flat(A, bins, N, d)
        A[:, :, boxed] /= (np.sinc(bins / N) ** 2).reshape(bins.shape + (1,) * (A.ndim - 2))
        freqs.append(bins * (fs / N))
        weights.append(A)
    fu, inv = np.unique(np.concatenate(freqs, axis=1), return_inverse=True)
    idx = inv.reshape(len(freqs[0]), -1)
    n_real = len(weights)
    A = np.concatenate(weights, axis=1)
    del weights  # a term's weights are the largest arrays of a long log's fit: one copy at a time
    A /= n_real  # in place: the same quotients as a new array would hold, in the same layout
    A = np.moveaxis(A, 2, 0)  # (nb, nf, ne[, ny]): mean over realizations
    return TorqueTerm(sp.side, sp.names, sp.coef, ((fu, idx, A),))


#: The error a term on the bins may leave at a line by taking ``P`` as flat over some of them,
#: in noise standard deviations there (summed bound, at the fitted coefficients plus 3 stddev).
EXACT_TOL = 0.01


def exact_terms(result: FitResult, tol: float = EXACT_TOL) -> list:
    """``result``'s torque terms evaluated on the record's bins (:class:`TorqueTerm` ``exact``).

    Per line only the bins whose share ``c A_e (P(f_e) - P(f_line))`` (whitened, at the fit's
    plant and coefficients ``|c| + 3 sd``) matters are kept; the others are folded into the line,
    as long as the sum of their shares stays below ``tol``: on the paper bench that leaves one or
    two bins of a line's hundreds, on the cobot joint (a drifting motor, cogging) most of them.
    """
    prob, x = result.problem
    values = prob.values(x)
    out = []
    for t in result.torque_terms:
        scale = np.array([abs(result.torques[n][0]) + 3.0 * result.torques[n][1] for n in t.names])
        groups, b0 = [], 0
        for fu, idx, A in t.groups:
            nb = len(A)
            if idx.shape[1] == 1:
                groups.append((fu, idx, A))
                b0 += nb
                continue
            P = plant_frf(values, prob.R, fu, prob.outputs, source=t.side)
            A0 = _flat(A)
            if A.ndim == 3:
                dP = P[idx] - P[idx[:, :1]]  # (nf, ne, ny)
                share = np.linalg.norm(np.einsum("kij,kej->kei", prob.Linv, dP), axis=2)  # (nf, ne)
                share = share * np.max(np.abs(A) * scale[b0 : b0 + nb, None, None], axis=0)
            else:  # per output: a bin folded into its line contributes A0 P(line) in place of A P(bin)
                dQ = A[..., :-1] * P[idx][None] - A0[..., None] * P[idx[:, :1]][None]  # (nb, nf, ne, ny)
                share = np.linalg.norm(np.einsum("kij,bkej->bkei", prob.Linv, dQ), axis=3)
                share = np.max(share * scale[b0 : b0 + nb, None, None], axis=0)
            order = np.argsort(share[:, 1:], axis=1) + 1
            drop = np.cumsum(np.take_along_axis(share, order, axis=1), axis=1) <= tol
            keep = [order[l][~drop[l]] for l in range(len(idx))]
            ne = 1 + max(len(k) for k in keep)
            idx2 = np.repeat(idx[:, :1], ne, axis=1)
            A2 = np.zeros((nb, len(idx), ne) + A.shape[3:], dtype=complex)
            # the line's entry: the bins not kept, folded in with the plant flat over them (per
            # output: with P D^d flat, i.e. the undifferenced weights)
            fold = A0[..., None] if A.ndim == 4 else A0
            A2[:, :, 0] = fold.sum(axis=2)
            for l, k in enumerate(keep):
                idx2[l, 1 : 1 + len(k)] = idx[l, k]
                A2[:, l, 1 : 1 + len(k)] = A[:, l, k]
                A2[:, l, 0] -= fold[:, l, k].sum(axis=1)
            used, inv = np.unique(idx2, return_inverse=True)
            groups.append((fu[used], inv.reshape(idx2.shape), A2))
            b0 += nb
        out.append(_replace(t, groups=tuple(groups), exact=True))
    return out

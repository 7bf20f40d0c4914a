"""A simulated fleet of robot joints for the batch and the fleet report: spread, drift, planted outliers.

Every robot has the same joint types (:data:`JOINT_TYPES`, cobot-like joints behind a gear of
100); each joint is its type with its own manufacturing spread (a lognormal factor per parameter)
and is logged again at every date with the wear of its age: stiffness falling and friction rising
linearly in the years since the first date. Planted outliers (a joint with a soft gear, a joint
with high friction) multiply one parameter of one joint at every date. The truth of each log is in
its sidecar (``[truth]`` as for every simulated log, and ``[truth.fleet]``), ``robot``, ``joint``
and ``date`` in ``[experiment]``.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, replace

import numpy as np

from .errors import InputError
from .model import TwoMassParams
from .simulator import BenchConfig, Friction, SimLog, cobot_bench, multisine_run

__all__ = ["JOINT_TYPES", "JOINT_FRICTION", "FleetOutlier", "FleetSpec", "FleetLog", "SimFleet", "fleet_plan", "simulate_fleet_log",
           "fleet_multisine", "parse_outlier", "fleet_dates"]

#: Joint types of every robot (joint number -> plant at the first date), SI units.
JOINT_TYPES = {
    1: TwoMassParams(J_M=1.0e-4, J_L=1.0, D_M=3.0e-4, D_L=1.5, K=1.0e4, R=100.0),
    2: TwoMassParams(J_M=0.6e-4, J_L=0.5, D_M=2.0e-4, D_L=0.8, K=6.0e3, R=100.0),
    3: TwoMassParams(J_M=0.3e-4, J_L=0.1, D_M=1.0e-4, D_L=0.3, K=2.0e3, R=100.0),
}

#: Motor Coulomb friction of each joint type at the first date [N m] (static friction 1.5 times it).
JOINT_FRICTION = {1: 0.02, 2: 0.015, 3: 0.01}

#: Parameters an outlier may change.
OUTLIER_PARAMETERS = ("K", "D_M", "D_L", "coulomb_m")


@dataclass(frozen=True)
class FleetOutlier:
    """A planted outlier: ``parameter`` of joint ``joint`` of robot ``robot`` times ``factor``."""

    robot: str
    joint: int
    parameter: str
    factor: float


def parse_outlier(text: str) -> FleetOutlier:
    """``ROBOT:JOINT:PARAMETER=FACTOR`` (``R02:1:K=0.85``) as a :class:`FleetOutlier`."""
    head, eq, factor = str(text).partition("=")
    parts = head.split(":")
    try:
        if not eq or len(parts) != 3:
            raise ValueError
        out = FleetOutlier(parts[0].strip(), int(parts[1]), parts[2].strip(), float(factor))
    except ValueError:
        raise InputError(f"--outlier {text!r}: expected ROBOT:JOINT:PARAMETER=FACTOR, e.g. R02:1:K=0.85") from None
    if out.parameter not in OUTLIER_PARAMETERS:
        raise InputError(f"--outlier {text!r}: parameter {out.parameter!r}; expected one of {', '.join(OUTLIER_PARAMETERS)}")
    if not out.factor > 0:
        raise InputError(f"--outlier {text!r}: factor {out.factor!r}; expected a number > 0")
    return out


@dataclass(frozen=True)
class FleetSpec:
    """What the simulated fleet looks like.

    Attributes
    ----------
    robots : int
        Robots, named ``R01``, ``R02``, ...
    joints : int
        Joint types per robot (1 to ``len(JOINT_TYPES)``).
    dates : tuple of datetime.date
        The dates every joint is logged at.
    spread : float
        Relative standard deviation of each parameter between joints of a type (lognormal).
    k_drift : float
        Relative change of K per year since the first date (-0.01: 1 % a year softer).
    friction_drift : float
        Relative change of the motor Coulomb friction per year.
    damping_drift : float
        Relative change of the viscous damping D_M and D_L per year.
    outliers : tuple of FleetOutlier
    seed : int
    """

    robots: int = 6
    joints: int = 3
    dates: tuple = (_dt.date(2024, 1, 15), _dt.date(2024, 7, 15), _dt.date(2025, 1, 15), _dt.date(2025, 7, 15))
    spread: float = 0.03
    k_drift: float = -0.01
    friction_drift: float = 0.10
    damping_drift: float = 0.05
    outliers: tuple = ()
    seed: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.robots <= 999:
            raise InputError(f"--robots {self.robots}: expected 1 to 999")
        if not 1 <= self.joints <= len(JOINT_TYPES):
            raise InputError(f"--joints {self.joints}: expected 1 to {len(JOINT_TYPES)}")
        if not self.dates:
            raise InputError("--dates: expected at least one date")
        if not 0 <= self.spread < 0.5:
            raise InputError(f"--spread {self.spread}: expected a relative spread in [0, 0.5)")
        names = {self.robot_name(i) for i in range(self.robots)}
        for o in self.outliers:
            if o.robot not in names or not 1 <= o.joint <= self.joints:
                raise InputError(f"--outlier {o.robot}:{o.joint}: no such joint in a fleet of {self.robots} robots "
                                 f"with joints 1-{self.joints}")

    @staticmethod
    def robot_name(i: int) -> str:
        return f"R{i + 1:02d}"

    def default_outliers(self) -> "FleetSpec":
        """The same fleet with two planted outliers (when it has at least 3 robots and none given):
        robot 2 joint 1 with a 20 % softer gear, the last robot's last joint with twice the motor friction."""
        if self.outliers or self.robots < 3:
            return self
        return replace(self, outliers=(FleetOutlier(self.robot_name(1), 1, "K", 0.8),
                                       FleetOutlier(self.robot_name(self.robots - 1), self.joints, "coulomb_m", 2.0)))


@dataclass(frozen=True)
class FleetLog:
    """One log of the fleet: which joint, when, and the bench it runs on."""

    robot: str
    joint: int
    date: _dt.date
    config: BenchConfig
    truth: dict

    @property
    def name(self) -> str:
        """File name stem (``j1_2024-01-15``; the robot is the folder)."""
        return f"j{self.joint}_{self.date.isoformat()}"


def fleet_dates(first: _dt.date, count: int, months: int) -> tuple:
    """``count`` dates ``months`` apart from ``first`` (days past the 28th are taken as the 28th)."""
    if count < 1 or months < 1:
        raise InputError(f"--dates {count} --every-months {months}: expected integers >= 1")
    out = []
    for i in range(count):
        m = first.month - 1 + i * months
        out.append(_dt.date(first.year + m // 12, m % 12 + 1, min(first.day, 28)))
    return tuple(out)


def _years(d: _dt.date, first: _dt.date) -> float:
    return (d - first).days / 365.25


def fleet_plan(spec: FleetSpec) -> list[FleetLog]:
    """Every log of the fleet, robot by robot, joint by joint, date by date (deterministic in the seed)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(spec.seed), 0x466C]))
    first = min(spec.dates)
    keys = ("J_M", "J_L", "D_M", "D_L", "K", "coulomb_m")
    plan = []
    for r in range(spec.robots):
        robot = spec.robot_name(r)
        for j in range(1, spec.joints + 1):
            base = JOINT_TYPES[j]
            spread = np.exp(spec.spread * rng.standard_normal(len(keys)) - 0.5 * spec.spread**2)
            own = {k: f for k, f in zip(keys, spread)}
            planted = [o for o in spec.outliers if o.robot == robot and o.joint == j]
            for o in planted:
                own[o.parameter] *= o.factor
            level = {"J_M": base.J_M, "J_L": base.J_L, "D_M": base.D_M, "D_L": base.D_L, "K": base.K,
                     "coulomb_m": JOINT_FRICTION[j]}
            level = {k: v * own[k] for k, v in level.items()}
            for d_i, date in enumerate(sorted(spec.dates)):
                age = _years(date, first)
                now = dict(level)
                now["K"] *= 1.0 + spec.k_drift * age
                now["coulomb_m"] *= 1.0 + spec.friction_drift * age
                now["D_M"] *= 1.0 + spec.damping_drift * age
                now["D_L"] *= 1.0 + spec.damping_drift * age
                plant = TwoMassParams(J_M=now["J_M"], J_L=now["J_L"], D_M=now["D_M"], D_L=now["D_L"], K=now["K"], R=base.R)
                seed = int(np.random.SeedSequence([int(spec.seed), r, j, d_i]).generate_state(1)[0])
                cfg = cobot_bench(fs=2000.0, seed=seed, plant=plant, curve=None,
                                  motor_friction=Friction(coulomb=now["coulomb_m"], static=1.5 * now["coulomb_m"],
                                                          stribeck_velocity=0.5, smoothing_velocity=0.02))
                truth = {"joint_type": j, "age_years": age, "coulomb_m": now["coulomb_m"],
                         "k_drift_per_year": spec.k_drift, "friction_drift_per_year": spec.friction_drift,
                         "damping_drift_per_year": spec.damping_drift, "spread": spec.spread,
                         "outlier": ", ".join(f"{o.parameter} x {o.factor:g}" for o in planted)}
                plan.append(FleetLog(robot, j, date, cfg, truth))
    return plan


def fleet_multisine(seed: int = 1):
    """The end-of-line test's excitation, the same for every joint: 2 kHz, a 1 s period, 60 log-spaced
    lines from 1 to 150 Hz, 0.3 N m rms."""
    from .excitation import design_multisine

    return design_multisine(2000.0, 2000, 1.0, 150.0, spacing="log", n_lines=60, rms=0.3, seed=seed)


def simulate_fleet_log(entry: FleetLog, multisine, periods: int = 5, transient_periods: int = 1) -> SimLog:
    """Simulate one log of the plan; its sidecar gets ``robot``, ``joint``, ``date`` and ``[truth.fleet]``."""
    sl = multisine_run(entry.config, multisine, periods=periods, transient_periods=transient_periods, realizations=1)
    meta = dict(sl.meta)
    meta["experiment"] = {**meta["experiment"], "robot": entry.robot, "joint": entry.joint, "date": entry.date}
    meta["truth"] = {**meta["truth"], "fleet": dict(entry.truth)}
    return replace(sl, meta=meta)


@dataclass(frozen=True)
class SimFleet:
    """A simulated fleet (``sysid simulate fleet``, :func:`sysid.simulate` ``("fleet")``): its plan,
    simulated log by log when asked (a fleet does not fit in memory at once).

    Attributes
    ----------
    spec : FleetSpec
    periods : int
        Multisine periods per log (the first transient).
    """

    spec: FleetSpec
    periods: int = 5

    def plan(self) -> list[FleetLog]:
        """Every log of the fleet (:func:`fleet_plan`)."""
        return fleet_plan(self.spec)

    def logs(self):
        """``(relative path stem ROBOT/jJOINT_DATE, SimLog)`` for each log, simulated one at a time and
        rounded as the fleet's logger writes them (1e-5 N m, 1e-8 rad)."""
        from .simulator import as_logged

        ms = fleet_multisine()
        for entry in self.plan():
            sl = simulate_fleet_log(entry, ms, periods=self.periods)
            yield f"{entry.robot}/{entry.name}", as_logged(sl, torque_decimals=5, angle_decimals=8)

    def write(self, folder, fmt: str = "csv.gz", progress=None) -> list:
        """Write every log as ``FOLDER/ROBOT/jJOINT_DATE.FMT`` with its sidecar; returns the log paths.

        ``fmt`` is ``csv.gz``, ``csv`` or ``parquet``; ``progress()`` is called after each log.
        """
        from pathlib import Path

        if fmt not in ("csv.gz", "csv", "parquet"):
            raise InputError(f"--format {fmt!r}: expected csv.gz, csv or parquet")
        folder = Path(folder)
        if folder.exists() and not folder.is_dir():
            raise InputError(f"--out {folder}: exists and is not a folder")
        written = []
        for stem, sl in self.logs():
            path, _side = sl.write(folder / f"{stem}.{fmt}")
            written.append(path)
            if progress is not None:
                progress()
        return written

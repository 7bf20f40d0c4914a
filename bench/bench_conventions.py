"""Real-log convention figures of issue 13 (signs, currents, excited lines, gear ratio): prints them.

1. KU Leuven motor bench (tests/data/kul_motorbench_oddodd.csv.gz): the excited lines detected
   in the measured current without ``r`` (the design has 60 lines 13-249 Hz), the FRF's median
   line SNR without and with ``r``, the sign remarks as logged and with the load encoder
   negated, and the stiffness and resonances of the fit per N m/A.
2. LARA8 cobot logs: the motor/load travel ratio of every joint that moves (stated R = 101;
   the jogging log's joint 1 moves at about 121). The logs' stamps are replaced by the regular
   controller clock here (the sample clock is another module's subject).

Run: ``.venv/bin/python bench/bench_conventions.py``.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from sysid.conventions import log_notes, sign_checks, travel_ratio
from sysid.excitation import detect_period
from sysid.log_fit import fit_logs
from sysid.log_frf import frf_from_logs
from sysid.logs import read_log

DATA = Path(__file__).resolve().parent.parent / "tests" / "data"
KUL = ["t=time_us:us", "tau_m=iq_A:A", "theta_m=theta_motor_rad", "theta_l=theta_load_rad"]
LARA8 = ["t=Timestamp:s", "theta_m=encoder_motorinc_{joint}:counts:16777216",
         "theta_l=encoder_loadinc_{joint}:counts:16777216"]


def _median_snr(frf) -> str:
    return ", ".join(f"{o} {v['median']:.1f} dB" for o, v in frf.meta["snr_db"].items() if v)


def kul() -> None:
    path = DATA / "kul_motorbench_oddodd.csv.gz"
    alone = read_log(path, maps=KUL)
    period, lines = detect_period(alone.signal("tau_m"), alone.dt)
    print(f"KU Leuven, tau_m = iq_A only: period {period} samples, {lines.size} lines "
          f"{lines[0] / (period * alone.dt):.4g}-{lines[-1] / (period * alone.dt):.4g} Hz")
    frf = frf_from_logs([alone])
    print(f"  FRF {frf.method}: {len(frf.f)} lines, median line SNR {_median_snr(frf)}")
    logged = read_log(path, maps=KUL + ["r=iq_ref_A:A"])
    frf = frf_from_logs([logged])
    print(f"  with r = iq_ref_A: FRF {frf.method}, {len(frf.f)} lines, median line SNR {_median_snr(frf)}")
    for c in sign_checks(logged, 1.0, frf):
        print(f"  as logged: {c.message}")
    flipped = read_log(path, maps=[m.replace("theta_l=", "theta_l=-") for m in KUL] + ["r=iq_ref_A:A"])
    print(f"  theta_l negated: {len(sign_checks(flipped, 1.0, frf_from_logs([flipped])))} sign remarks")
    res = fit_logs([flipped], 1.0)
    p = res.params
    f_a = math.sqrt(p.K / p.J_L) / (2 * math.pi)
    f_r = math.sqrt(p.K / p.J_L + p.K / p.J_M) / (2 * math.pi)
    print(f"  fit: K {p.K:.4g} {res.units['K']}, J_M {p.J_M:.4g}, J_L {p.J_L:.4g} {res.units['J_M']}; "
          f"anti-resonance {f_a:.1f} Hz, resonance {f_r:.1f} Hz (sister experiment: 54, 76 Hz)")


def lara8() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for name, dt in (("jogging", 0.004), ("application", 0.002)):
            frame = pd.read_csv(DATA / f"lara8_{name}.csv.gz")
            frame["Timestamp"] = np.arange(len(frame)) * dt
            path = Path(tmp) / f"{name}.csv"
            frame.to_csv(path, index=False)
            parts = []
            for j in range(1, 7):
                log = read_log(path, maps=LARA8, joint=j)
                tr = travel_ratio(log)
                parts.append(f"J{j} {tr.ratio:.4g}" if tr.moving else f"J{j} still")
                for note in log_notes(log, 101.0):
                    if note.startswith("sign"):
                        parts.append(f"(J{j} {note})")
            print(f"LARA8 {name}: motor/load travel ratio " + ", ".join(parts))


def main() -> None:
    kul()
    lara8()


if __name__ == "__main__":
    main()

"""Identify the sample bench, then replay its closed-loop logs and compare the joint-torque controllers.

Run from any folder: ``python evaluate_controllers.py`` (writes kn5.png here).
"""

import experiments
import sysid
from sysid.resources import sample_logs_dir

samples = sample_logs_dir()
fit = sysid.fit(samples / "paper_multisine.csv.gz")
closed = sorted(samples.glob("disturbance_*.csv.gz"))

ev = experiments.evaluate(closed, fit)  # the plant: a fit result, a parameter file or a TwoMassParams
for le in ev.logs:
    print(f"{le.name}: replay {'matches' if le.replay.match else 'does NOT match'} "
          f"(rms residual {le.replay.rms_residual:.3g} N m)")
for v in ev.variants:
    d = v.to_json()
    print(f"{v.label:28s} stable {d['stable']!s:5s} |T_S/d_L| at {ev.disturbance_hz:g} Hz {d['dl_to_ts_gain']:.3g}")

fig, axes = ev.plot(kn_ratio=5.0)  # the paper's Figs. 10-12 at K_n = 5 K
fig.savefig("kn5.png")

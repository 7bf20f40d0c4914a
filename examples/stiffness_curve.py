"""The stiffness curve K(dtheta) of the packaged torsion sweep: the model chosen, hysteresis, lost motion.

Run from any folder: ``python stiffness_curve.py`` (writes stiffness.png here).
"""

import sysid
from sysid.resources import sample_logs_dir

st = sysid.stiffness(sample_logs_dir() / "stiffness_sweep.csv.gz")  # R from the sidecar
print(f"model {st.model.name} ({st.selection}), R = {st.R:g}")
for name, value in st.model.coefficients.items():
    print(f"  {name} = {value:.5g} +- {st.model.stddev.get(name, 0.0):.2g}")
print(f"hysteresis {st.hysteresis_torque:.4g} N m, lost motion {st.lost_motion:.4g} rad")
lookup = st.lookup(11)  # dtheta [rad], tau [N m], k [N m/rad] and its 95 % band
print(lookup[["dtheta", "tau", "k"]].to_string(index=False))

fig, axes = st.plot()
fig.savefig("stiffness.png")

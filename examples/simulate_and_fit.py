"""Simulate a bench with a known stiffness, write its log, fit it and compare with the truth.

Run from any folder: ``python simulate_and_fit.py`` (writes bench.csv.gz and bench.toml here).
"""

import sysid

sim = sysid.simulate("multisine", plant="paper", set={"K": 80.0}, seed=3, samples=10000, periods=4,
                     realizations=2)
log_path, sidecar = sim.write("bench.csv.gz")  # a log and sidecar as a real bench writes them
print(sim.to_dict())

truth = sim.meta["truth"]
fit = sysid.fit(log_path)
for name in ("J_M", "J_L", "D_M", "D_L", "K"):
    value, sd = getattr(fit.params, name), fit.stddev[name]
    print(f"{name}: fitted {value:.5g} +- {sd:.2g}, true {truth[name]:.5g} ({(value - truth[name]) / sd:+.1f} sd)")

"""Read the packaged sample multisine log, fit the two-mass model, print it and save its Bode plot.

Run from any folder: ``python fit_sample_log.py`` (writes fit_bode.png and sample.params.toml here).
"""

import sysid
from sysid.params import write_params
from sysid.resources import sample_logs_dir

log = sysid.read_log(sample_logs_dir() / "paper_multisine.csv.gz")
print(f"{log.path.name}: {log.samples} samples at {log.fs:g} Hz, gear ratio {log.gear_ratio:g}")

fit = sysid.fit([log])
units = fit.result.units
for name in ("J_M", "J_L", "D_M", "D_L", "K", "delay"):
    value = getattr(fit.params, name)
    print(f"{name:6s} {value:12.6g} +- {fit.stddev[name]:9.2g} {units[name]}")
print(f"normalized cost {fit.result.normalized_cost:.3g} (about 1 when the model is adequate)")

write_params("sample.params.toml", fit.paramfile)  # the file `sysid fit --out` writes
fig, axes = fit.plot()  # measured FRFs with the fitted model; (fig, axes), no pyplot state
fig.savefig("fit_bode.png")

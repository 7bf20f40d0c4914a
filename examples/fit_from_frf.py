"""Estimate the FRFs of the sample log once, then fit a band of them: the fit takes an FRFData as well as logs.

Run from any folder: ``python fit_from_frf.py`` (writes sample.frf.csv here).
"""

import sysid
from sysid.frfio import write_frf_csv
from sysid.resources import sample_logs_dir

frf = sysid.frf(sample_logs_dir() / "paper_multisine.csv.gz")
summary = frf.to_dict()  # what `sysid frf --json` prints
print(f"{summary['lines']} lines {summary['f_min_hz']:.4g}-{summary['f_max_hz']:.4g} Hz, outputs {frf.outputs}")
write_frf_csv("sample.frf.csv", frf)

whole = sysid.fit(frf)
band = sysid.fit(frf, band=(2, 200))  # only the lines from 2 to 200 Hz
for name in ("J_M", "J_L", "K"):
    print(f"{name}: all lines {getattr(whole.params, name):.6g} +- {whole.stddev[name]:.2g}, "
          f"2-200 Hz {getattr(band.params, name):.6g} +- {band.stddev[name]:.2g}")

"""Benchmark of the PDF report: render time, page count, pages, size and reproducibility.

Builds every kind of input with the real pipeline (bench simulator logs -> FRF -> fit;
stiffness sweep -> stiffness; the paper's evaluation scenario), then times
``sysid.report.write_report`` with all of them and renders it a second time under
SOURCE_DATE_EPOCH to check that the bytes agree. Not a test; prints its figures.

    .venv/bin/python bench/bench_report.py [--quick]

``--quick`` uses shorter logs and time responses.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
import time
from pathlib import Path

import sysid_cli as cli


def run(args):
    sys.argv = ["sysid", *map(str, args)]
    try:
        cli.main()
    except SystemExit as exc:
        if exc.code:
            raise RuntimeError(f"sysid {' '.join(map(str, args))} failed ({exc.code})") from None


def main() -> None:
    quick = "--quick" in sys.argv
    os.environ.setdefault("SOURCE_DATE_EPOCH", "1700000000")
    from experiments.evaluation import evaluate_paper
    from experiments.plots import pages_from_evaluation
    from sysid.frf_fit import fit_two_mass
    from sysid.log_frf import frf_from_logs
    from sysid.logs import read_log
    from sysid.report import report_pages, write_report
    from sysid.stiffness_analysis import stiffness_from_log

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t0 = time.perf_counter()
        run(["simulate", "multisine", "--periods", "8", "--realizations", "1", "--out", d / "ms.csv", "-q"])
        run(["simulate", "stiffness", "--out", d / "sweep.csv", "-q"])
        ms, sw = read_log(d / "ms.csv"), read_log(d / "sweep.csv")
        frf = frf_from_logs([ms])
        fit = fit_two_mass(frf, ms.gear_ratio or 1.0)
        st = stiffness_from_log(sw)
        ev = evaluate_paper(duration=1.0 if quick else 3.0)
        t1 = time.perf_counter()
        print(f"inputs (simulate, frf, fit, stiffness, paper evaluation): {t1 - t0:.2f} s")

        t2 = time.perf_counter()
        pages = pages_from_evaluation(ev)
        kw = dict(logs=[ms, sw], fit=fit, stiffness=st, pages=pages, command=["sysid", "report", "(bench)"])
        all_pages = report_pages(**kw)
        out = d / "report.pdf"
        write_report(out, **kw)
        t3 = time.perf_counter()
        write_report(d / "again.pdf", **kw)
        same = hashlib.sha256(out.read_bytes()).digest() == hashlib.sha256((d / "again.pdf").read_bytes()).digest()
        print(f"write_report: {t3 - t2:.2f} s wall for {len(all_pages)} pages "
              f"({(t3 - t2) / len(all_pages):.2f} s/page), {out.stat().st_size / 1e3:.0f} kB")
        print(f"byte-identical second rendering under SOURCE_DATE_EPOCH: {same}")
        for i, p in enumerate(all_pages, start=1):
            print(f"  page {i:2d}: {p.title}")


if __name__ == "__main__":
    main()

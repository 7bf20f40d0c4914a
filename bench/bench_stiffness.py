"""Benchmark: a 10-minute torsion sweep at 1 kHz (600 000 rows) analysed end to end.

Generates the sweep with the bench simulator (size-20 catalog curve, R = 100,
hysteresis, quantized encoders, sensor noise), writes it as a vendor log
(encoders in 24-bit counts, torques in mN m, extra columns) with its sidecar,
then times ``sysid stiffness LOG --out PARAMS --json`` in-process: reading the
CSV, the analysis and writing the parameter file. Prints the figures.

    .venv/bin/python bench/bench_stiffness.py [--rows 600000] [--repeat 3] [--format csv|parquet]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sysid import simulator as sim  # noqa: E402
from sysid.fileio import write_csv, write_toml  # noqa: E402
from sysid.logs import read_log  # noqa: E402
from sysid.model import TwoMassParams  # noqa: E402
from sysid.stiffness_analysis import stiffness_from_log  # noqa: E402


def make_log(folder: Path, rows: int, fmt: str) -> Path:
    curve = sim.StiffnessCurve.three_segment(T1=7.0, T2=25.0, K1=1.3e4, K2=1.8e4, K3=2.5e4,
                                             hysteresis=1.0, hysteresis_width=2e-5)
    plant = TwoMassParams(J_M=1.2e-4, J_L=2.1, D_M=5e-4, D_L=3.0, K=1.3e4, R=100.0)
    cfg = sim.cobot_bench(fs=1000.0, plant=plant, curve=curve, encoder_offset_m=0.3, encoder_offset_l=1.1,
                          tau_s_offset=0.4)
    period = 60.0
    cycles = max(1, round(rows / 1000.0 / period))
    slog = sim.stiffness_sweep(cfg, amplitude=0.35, cycles=cycles, period=rows / 1000.0 / cycles)
    frame, signals = sim.vendor_frame(slog.frame, n_extra=20)
    meta = dict(slog.meta)
    meta["signals"] = signals
    path = folder / f"sweep.{fmt}"
    if fmt == "parquet":
        frame.columns = ["index" if c == "" else c for c in frame.columns]
        frame.to_parquet(path)
    else:
        write_csv(path, frame)
    write_toml(folder / "sweep.toml", meta)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=600_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--format", choices=("csv", "parquet"), default="csv")
    args = ap.parse_args()
    import sysid_cli as cli

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        t0 = time.perf_counter()
        path = make_log(folder, args.rows, args.format)
        print(f"generated {args.rows} rows ({path.stat().st_size / 1e6:.1f} MB {args.format}) "
              f"in {time.perf_counter() - t0:.2f} s")
        ends, reads, analyses = [], [], []
        for i in range(args.repeat):
            out = folder / f"p{i}.toml"
            argv = sys.argv
            sys.argv = ["sysid", "stiffness", str(path), "--out", str(out), "--json", "--quiet"]
            t0 = time.perf_counter()
            with contextlib.redirect_stdout(io.StringIO()):
                try:
                    cli.main()
                except SystemExit as exc:
                    if exc.code:
                        raise
            ends.append(time.perf_counter() - t0)
            sys.argv = argv
            t0 = time.perf_counter()
            log = read_log(path)
            t1 = time.perf_counter()
            res = stiffness_from_log(log)
            t2 = time.perf_counter()
            reads.append(t1 - t0)
            analyses.append(t2 - t1)
        c = res.model.coefficients
        print(f"model {res.model.name}: " + ", ".join(f"{k} {v:.5g}" for k, v in c.items())
              + f"; hysteresis {res.hysteresis_torque:.3f} N m")
        print(f"end to end (sysid stiffness LOG --out --json): best {min(ends):.2f} s, "
              f"median {sorted(ends)[len(ends) // 2]:.2f} s over {args.repeat} runs (target < 3 s)")
        print(f"  read_log: best {min(reads):.2f} s; analysis: best {min(analyses):.2f} s")


if __name__ == "__main__":
    main()

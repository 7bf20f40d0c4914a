"""Regenerate the user guide's figures (docs/figures/*.png) from the sysid library.

Every figure is computed here from the logs the repository holds (tests/data/, sample_logs/) or
from the paper's setting, through the Python API (sysid.fit, sysid.read_log, sysid.stiffness,
experiments.evaluate) and the results' .plot(); nothing is drawn by hand. Run from the
repository's root:

    .venv/bin/python docs/figures/make_figures.py            # all figures
    .venv/bin/python docs/figures/make_figures.py kul_bode   # one of them

The PNGs are small (90 dpi) and committed, so the pages render on the code host. A figure's
caption in docs/ names the function below that made it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
DATA = ROOT / "tests" / "data"
SAMPLES = ROOT / "sample_logs"
DPI = 90
SIZE = (8.0, 4.6)  # in: 720 x 414 px at 90 dpi

# The KU Leuven bench as the walkthrough maps it (docs/walkthrough.md): the measured q-current is
# tau_m (declared measured), the reference iq_ref_A is r, the load encoder counts the other way.
KUL_MAP = ("t=time_us:us", "tau_m=iq_A:A", "r=iq_ref_A:A", "theta_m=theta_motor_rad", "theta_l=-theta_load_rad")
LARA8_MAP = ("t=Timestamp:s", "theta_m=encoder_motorinc_{joint}:counts:16777216",
             "theta_l=encoder_loadinc_{joint}:counts:16777216")


def _save(fig, name: str) -> Path:
    import io

    from PIL import Image

    path = HERE / f"{name}.png"
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    # a 64-colour palette keeps the line art as it is and the files small for the repository
    Image.open(buf).convert("RGB").quantize(colors=64).save(path, optimize=True)
    print(f"wrote {path.relative_to(ROOT)} ({path.stat().st_size // 1024} kB)")
    return path


def _kul_fit(tmp: Path):
    """The fit of docs/walkthrough.md: the KU Leuven log, input declared measured, full band."""
    import sysid

    meta = tmp / "kul.toml"
    meta.write_text('[experiment]\nR = 1.0\ntau_m = "measured"\n')
    return sysid.fit(DATA / "kul_motorbench_oddodd.csv.gz", map=list(KUL_MAP), meta=meta)


def kul_bode(tmp: Path) -> None:
    """Measured FRFs of the KU Leuven bench with noise and distortion levels, and the fitted model."""
    fig, axes = _kul_fit(tmp).plot("bode", figsize=(8.0, 5.6),
                                   title="KU Leuven bench: measured FRFs (per A) and the fitted model")
    for ax in axes.ravel():
        ax.legend(loc="lower left", fontsize=6)
    _save(fig, "kul_bode")


def kul_residuals(tmp: Path) -> None:
    """Normalized residuals of that fit per line, with the band an adequate model stays in."""
    fig, _ = _kul_fit(tmp).plot("residuals", figsize=(8.0, 5.6),
                                title="KU Leuven bench: fit residuals over the noise and distortion")
    _save(fig, "kul_residuals")


def lara8_clock(tmp: Path) -> None:
    """LARA8 jogging log: each stamp's distance from its slot on the reconstructed clock."""
    import sysid
    from sysid.plots import new_figure

    log = sysid.read_log(DATA / "lara8_jogging.csv.gz", map=list(LARA8_MAP), joint=1)
    c = log.clock
    step = np.diff(log.stamps) / c.period
    empty = np.flatnonzero(~np.asarray(log.present))  # rows = clock slots
    fig = new_figure(SIZE, "LARA8 jogging log: stamps against the 4 ms controller clock")
    ax1, ax2 = fig.subplots(1, 2)
    ax1.plot(c.slots, c.residual, ".", markersize=2, color="black", label="stamp - its slot's clock time")
    for k, s in enumerate(empty):
        ax1.axvline(s, color="tab:red", linewidth=0.6, alpha=0.6, label="slot without a sample" if k == 0 else None)
    ax1.set_xlabel("clock slot")
    ax1.set_ylabel("offset [periods]")
    ax1.set_title(f"{c.dropped} dropped samples, {c.double_stamps} double stamps", fontsize=9)
    ax1.legend(loc="upper left", fontsize=7)
    ax2.hist(step, bins=np.linspace(0, 4, 81), color="0.3")
    ax2.set_yscale("log")
    ax2.set_xlabel("step between consecutive stamps [periods]")
    ax2.set_ylabel("count")
    ax2.set_title(f"steps {step.min():.2f} to {step.max():.2f} periods", fontsize=9)
    _save(fig, "lara8_clock")


def stiffness_sweep(tmp: Path) -> None:
    """K(dtheta) of the sample stiffness sweep (sample_logs/stiffness_sweep.csv.gz)."""
    import sysid

    result = sysid.stiffness(SAMPLES / "stiffness_sweep.csv.gz")
    fig, _ = result.plot(figsize=SIZE, title="Sample stiffness sweep: K(dtheta) and its models")
    _save(fig, "stiffness_sweep")


def paper_kn(tmp: Path) -> None:
    """The paper's Figs. 10 and 12 (K_n = K and 5 K) in the project's paper setting."""
    import experiments

    ev = experiments.evaluate(scenario="paper")
    for ratio, name in ((1.0, "paper_kn1"), (5.0, "paper_kn5")):
        fig, _ = ev.plot(kn_ratio=ratio, figsize=(8.0, 5.6),
                         title=f"Paper setting, K_n = {ratio:g} K (sysid evaluate --scenario paper)")
        _save(fig, name)


FIGURES = {f.__name__: f for f in (kul_bode, kul_residuals, lara8_clock, stiffness_sweep, paper_kn)}


def main(argv: list[str]) -> int:
    import tempfile

    names = argv or list(FIGURES)
    unknown = [n for n in names if n not in FIGURES]
    if unknown:
        print(f"unknown figure {unknown[0]!r}; expected one of {', '.join(FIGURES)}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        for n in names:
            FIGURES[n](Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

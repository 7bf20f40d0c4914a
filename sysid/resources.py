"""Files the package ships and reads at run time (the sample logs), found through ``importlib.resources``.

The top-level ``sample_logs/`` folder of the source tree installs as the data package
``sysid.sample_logs`` (a mapping in ``pyproject.toml``), so the same call finds it in an editable
install, a wheel install and a checkout.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["SAMPLE_LOGS_PACKAGE", "sample_logs_dir"]

SAMPLE_LOGS_PACKAGE = "sysid.sample_logs"


def sample_logs_dir() -> Path:
    """The folder of the shipped sample logs (``*.csv.gz`` with their ``*.toml`` sidecars).

    Returns
    -------
    pathlib.Path
        A folder on the file system; the package is installed unzipped (setuptools' wheels are), so
        the logs are read in place rather than copied out.
    """
    root = resources.files(SAMPLE_LOGS_PACKAGE)
    path = Path(str(root))
    if not path.is_dir():  # a zipped install: no folder to hand to the log readers
        raise FileNotFoundError(f"{SAMPLE_LOGS_PACKAGE}: the sample logs are not a folder on disk ({root})")
    return path

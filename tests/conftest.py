import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def run_cli(args, monkeypatch=None):
    """Run the real console entry point in-process; returns (exit_code, stdout, stderr).

    Uses ``cli.main`` (the console script's function), so InputError handling is
    exercised exactly as a user meets it.
    """
    import contextlib
    import io
    import sys

    import sysid_cli as cli

    out, err = io.StringIO(), io.StringIO()
    argv = sys.argv
    sys.argv = ["sysid", *[str(a) for a in args]]
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                cli.main()
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        sys.argv = argv
    return code, out.getvalue(), err.getvalue()


@pytest.fixture
def cli_run():
    """Fixture form of :func:`run_cli`."""
    return run_cli

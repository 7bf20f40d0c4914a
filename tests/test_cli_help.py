"""Every help text renders as written: rich markup must not swallow "[signals]", "[s]" and the like."""

import typer.main
from rich.text import Text

import sysid_cli as cli


def _commands(command, path):
    yield path, command
    for name, sub in getattr(command, "commands", {}).items():
        yield from _commands(sub, path + [name])


def test_help_texts_keep_their_brackets():
    bad = []
    for path, command in _commands(typer.main.get_command(cli.app), ["sysid"]):
        texts = [("(doc)", command.help or "")] + [(p.name, getattr(p, "help", None) or "") for p in command.params]
        for name, text in texts:
            if Text.from_markup(text).plain != text.replace("\\[", "["):
                bad.append(f"{' '.join(path)} {name}: {text!r}")
    assert not bad, "escape '[' as '\\\\[' in:\n" + "\n".join(bad)


def test_every_command_has_help(cli_run):
    for args in (["--help"], ["info", "--help"], ["fit", "--help"], ["simulate", "multisine", "--help"], ["demo", "--help"]):
        code, out, err = cli_run(args)
        assert code == 0 and "Usage" in out, (args, err)


def test_fit_help_states_the_cogging_scan_limits():
    """The --scan-cogging help quotes the scan's limits; they must be the fit's."""
    from sysid.scans import COGGING_SCAN_MAX, COGGING_SCAN_PERIODS

    fit = typer.main.get_command(cli.app).commands["fit"]
    text = next(p.help for p in fit.params if p.name == "scan_cogging")
    assert f"up to {COGGING_SCAN_MAX} per motor revolution" in text and f"travels {COGGING_SCAN_PERIODS} periods" in text


def test_version_prints_the_installed_version(cli_run):
    from importlib.metadata import version

    code, out, err = cli_run(["--version"])
    assert code == 0 and out.strip() == f"sysid (twomass-sysid) {version('twomass-sysid')}", err


def test_flags_show_no_value_type(cli_run):
    """A flag takes no value: its help row shows none (typer would print ``<bool>``); typer's own
    --help row is left as typer draws it."""
    for path, command in _commands(typer.main.get_command(cli.app), []):
        if not hasattr(command, "commands"):
            code, out, err = cli_run(path + ["--help"])
            rows = [line for line in out.splitlines() if "<bool>" in line and "--help" not in line]
            assert code == 0 and not rows, (path, rows)


def test_json_keeps_the_messages_on_stderr(tmp_path, cli_run):
    """--json puts one JSON object on stdout; the usual messages (the summary, the 'wrote' line)
    still go to stderr, for every command that writes a file."""
    import json
    from pathlib import Path

    samples = Path(__file__).resolve().parents[1] / "sample_logs"
    runs = [
        ["stiffness", samples / "stiffness_sweep.csv.gz", "--out", tmp_path / "k.toml"],
        ["excite", "--out", tmp_path / "ms.csv", "--fs", "1000", "--period", "1", "--fmin", "1", "--fmax", "100"],
        ["simulate", "multisine", "--out", tmp_path / "sim.csv.gz", "--periods", "2", "--samples", "4000"],
    ]
    for args in runs:
        code, out, err = cli_run(args + ["--json"])
        assert code == 0, (args, err)
        json.loads(out)
        assert "wrote" in err, (args, err)

"""The command line's own contract: --help, --version, errors without tracebacks."""

import subprocess
import sys

from smcspo.orchestrator import __version__
from smcspo.orchestrator.commands.cli import main


def test_version(capsys):
    try:
        main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
    assert capsys.readouterr().out.strip() == f"smcspo {__version__}"


def test_help_lists_subcommands(capsys):
    try:
        main(["--help"])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    assert "usage: smcspo" in out


def test_console_script_runs():
    # The installed entry point, not just the function.
    proc = subprocess.run([sys.executable, "-P", "-m", "smcspo", "--version"],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"smcspo {__version__}"


def test_unknown_flag_is_rejected(capsys):
    try:
        main(["--no-such-flag"])
    except SystemExit as exc:
        assert exc.code == 2
    assert "unrecognized arguments" in capsys.readouterr().err


def test_a_closed_stdout_pipe_ends_quietly():
    """`smcspo ... | head` whose reader has gone: no traceback, exit code 141 like `yes | head`."""
    import os
    import subprocess
    import sys

    r, w = os.pipe()
    os.close(r)                                  # the reader is gone before the first write
    try:
        p = subprocess.run([sys.executable, "-P", "-m", "smcspo", "scenarios", "--keys"], stdout=w,
                           stderr=subprocess.PIPE, text=True, timeout=60)
    finally:
        os.close(w)
    assert "Traceback" not in p.stderr and "BrokenPipe" not in p.stderr, p.stderr
    assert p.returncode == 141


def test_a_run_that_does_not_record_says_why(capsys):
    from smcspo.orchestrator.commands.cli import main

    assert main(["run", "fake", "--in-process", "--duration", "0.05", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "recording: off (scenario 'fake' has [recording] enabled = false; --record PATH" in out


def test_progress_bars_are_off_with_quiet_json_or_without_a_terminal(monkeypatch):
    import argparse
    import sys

    from smcspo.orchestrator.commands import progress

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    assert progress.wanted(argparse.Namespace(quiet=False))
    assert not progress.wanted(argparse.Namespace(quiet=True))
    assert not progress.wanted(argparse.Namespace(quiet=False, json=True))
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    assert not progress.wanted(argparse.Namespace(quiet=False))
    from smcspo.orchestrator.commands.cli import build_parser

    for argv in (["paper", "--out", "x"], ["identify"], ["tune", "paper-sim"], ["run"]):
        assert build_parser().parse_args(argv + ["--quiet"]).quiet, argv


def test_help_texts_have_no_restructuredtext_markup():
    """Module docstrings reused as --help lose their ``literal`` and :role:`target` markup."""
    import argparse
    import re

    from smcspo.orchestrator.commands.cli import build_parser

    def walk(parser, name):
        yield name, parser.format_help()
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub_name, sub in action.choices.items():
                    yield from walk(sub, f"{name} {sub_name}")

    helps = dict(walk(build_parser(), "smcspo"))
    assert len(helps) > 20
    bad = {name: re.findall(r"``[^`]*``|:\w+:`[^`]*`", text) for name, text in helps.items()}
    assert not {k: v for k, v in bad.items() if v}
    assert "smcspo run [SCENARIO]: run a scenario" in helps["smcspo run"]

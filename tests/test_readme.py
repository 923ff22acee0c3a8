"""The README's commands are the ones CI runs."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _sh_blocks(text: str) -> list[str]:
    return [b.strip() for b in re.findall(r"```sh\n(.*?)```", text, flags=re.S)]


def test_ci_runs_the_readme_test_command():
    blocks = _sh_blocks((ROOT / "README.md").read_text())
    test_cmds = [b for b in blocks if "pytest" in b]
    assert len(test_cmds) == 1, blocks
    ci = (ROOT / ".ci" / "run").read_text()
    assert test_cmds[0] in ci.splitlines(), "the README's test command must appear verbatim in .ci/run"
    assert re.search(r"&& ruff check \. && pytest$", test_cmds[0]), "the linter runs before the tests"


def test_readme_run_command_installs_and_runs_default():
    blocks = _sh_blocks((ROOT / "README.md").read_text())
    run_cmds = [b for b in blocks if b.endswith("smcspo run")]
    assert len(run_cmds) == 1, blocks
    assert "pip install -e ." in run_cmds[0]

"""The README's worked example runs as written (house style 12: README commands cannot drift)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _worked_example_commands() -> list[list[str]]:
    text = README.read_text()
    section = text[text.index("## A worked example"):]
    block = re.search(r"```\n(.*?)```", section, re.S).group(1)
    block = block.replace("\\\n", " ")  # shell line continuations
    cmds = []
    for line in block.splitlines():
        line = line.split("#")[0].split("|")[0].strip()  # drop comments and `| head`
        if line.startswith("starsmear "):
            cmds.append(shlex.split(line)[1:])
    return cmds


def test_worked_example_runs(tmp_path, run_cli, monkeypatch):
    cmds = _worked_example_commands()
    assert len(cmds) >= 4 and {c[0] for c in cmds} >= {"catalog", "render", "extract"}
    monkeypatch.chdir(tmp_path)
    for argv in cmds:
        code, out, err = run_cli(*argv)
        assert code == 0, (argv, err)
    assert (tmp_path / "orion.fits").exists() and (tmp_path / "orion.png").exists()
    assert (tmp_path / "simple.csv").read_text().startswith("hip,x,y,ok")


def test_python_api_example_runs_as_written(capsys):
    text = README.read_text()
    section = text[text.index("## Python API"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert len(code.strip().splitlines()) <= 10  # the budget for the example
    exec(compile(code, "README.md", "exec"), {})
    n, err = capsys.readouterr().out.split()
    # 20 tracked stars at 3 deg/s, 50 ms: mlfit finds them all, eq (15) at the arcsec level
    assert int(n) == 20 and 0.1 < float(err) < 5.0

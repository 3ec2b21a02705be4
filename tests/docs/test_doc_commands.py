"""Every command in the docs runs: the blocks of README.md and docs/*.md marked runnable.

A fenced block whose info string holds the word ``runnable`` (```` ```sh runnable ```` or
```` ```python runnable ````) is run, block after block in the order of its document, in one
temporary folder per document that has the session's FMUs in ``build/fmus``: shell blocks by bash
(``hfv-cosim`` is ``python3 -m cosim.cli`` of this checkout), Python blocks in one namespace per
document. Long studies run shorter: ``hfv-cosim run/sensitivity/campaign`` get ``--stop 2``, a
campaign at most 2 samples, run serially; nothing else is changed. Blocks without the marker are synopses
(``[--option ...]``) or need something a test machine lacks (a Dask scheduler).

Inline commands (`` `hfv-cosim ...` `` spans without ``[`` or ``...``) are parsed by the CLI's own
parser, so a stale option in the prose fails too.
"""
import os
import re
import shlex
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.cli import make_parser

ROOT = Path(__file__).resolve().parents[2]
DOCS = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```", re.S | re.M)
STOP = "2"


def blocks(path):
    """(language, text) of each runnable block of a Markdown file, in order."""
    out = []
    for info, body in FENCE.findall(path.read_text(encoding="utf-8")):
        words = info.split()
        if "runnable" in words:
            out.append((words[0], body))
    return out


def shorten(line: str) -> str:
    """A study command with a short stop time (and at most 2 campaign samples)."""
    m = re.match(r"\s*hfv-cosim (run|sensitivity|campaign)\b", line)
    if not m:
        return line
    code, _, comment = line.partition(" #")
    if "--stop" in code:
        code = re.sub(r"--stop \S+", f"--stop {STOP}", code)
    else:
        code = code.rstrip() + f" --stop {STOP}"
    if m.group(1) == "campaign":
        code = re.sub(r"--samples (\d+)", lambda s: f"--samples {min(2, int(s.group(1)))}", code)
        code += " --serial --no-plot --quiet"  # the Dask paths have their own tests
    return code + (f" #{comment}" if comment else "")


def test_every_doc_has_its_runnable_blocks_found():
    found = {p.name: [lang for lang, _ in blocks(p)] for p in DOCS}
    assert found["README.md"].count("sh") >= 2 and "python" in found["README.md"]
    assert found["use_in_other_tools.md"] == ["sh", "python", "sh", "python", "python"]
    assert all(lang in ("sh", "python") for langs in found.values() for lang in langs)
    assert shorten("hfv-cosim run --stop 30 --set a.b=1  # x") == "hfv-cosim run --stop 2 --set a.b=1  # x"


def test_inline_commands_parse(capsys):
    """Inline `hfv-cosim ...` spans of the docs are accepted by the command-line parser."""
    spans = []
    for p in DOCS:
        spans += [(p.name, s) for s in re.findall(r"`(hfv-cosim [^`]+)`", p.read_text(encoding="utf-8"))
                  if "[" not in s and "..." not in s and "|" not in s and s.split()[1:2] != ["COMMAND"]]
    assert len(spans) >= 5
    parser = make_parser()
    for name, span in spans:
        try:
            parser.parse_args(shlex.split(span)[1:])
        except SystemExit as e:  # --help exits 0; a bad option exits 2
            if e.code not in (0, None):
                pytest.fail(f"{name}: `{span}` is not a valid command line")


@pytest.mark.slow
@pytest.mark.parametrize("doc", [p for p in DOCS if blocks(p)], ids=lambda p: p.name)
def test_runnable_blocks_run(doc, fmu_dir, tmp_path, monkeypatch):
    bindir = tmp_path / "bin"
    bindir.mkdir()
    shim = bindir / "hfv-cosim"
    shim.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m cosim.cli "$@"\n')
    shim.chmod(shim.stat().st_mode | stat.S_IEXEC)
    work = tmp_path / "work"
    (work / "build").mkdir(parents=True)
    shutil.copytree(fmu_dir, work / "build" / "fmus")  # fresh copies: newer than fmus/, not rebuilt
    env = dict(os.environ, PATH=f"{bindir}{os.pathsep}{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
               PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    monkeypatch.chdir(work)
    namespace = {"__name__": "__doc__"}
    for k, (lang, text) in enumerate(blocks(doc)):
        if lang == "sh":
            script = "\n".join(shorten(line) for line in text.replace("\\\n", " ").splitlines())
            p = subprocess.run(["bash", "-e", "-c", script], cwd=work, env=env, capture_output=True, text=True,
                               timeout=600)
            assert p.returncode == 0, f"{doc.name} block {k} failed:\n{script}\n{p.stderr[-2000:]}"
        else:
            exec(compile(text, f"{doc.name} block {k}", "exec"), namespace)

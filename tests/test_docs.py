"""The documentation is tested: every fenced code block of README.md and docs/**/*.md runs, or says why not.

Blocks are classified by their language and by an HTML comment on the line directly above the fence (markers
separated by ``;``):

- ````python`` blocks run in this process, each in a fresh namespace, with a fresh temporary folder as the
  working directory (so programs compiled by one block are reused by the next);
- ````bash``, ````console`` and ````sh`` blocks run in a subprocess (``bash -e``) in a fresh temporary folder,
  with ``JAXWORK_CACHE=off``, this repository first on ``PYTHONPATH`` and ``jaxwork``/``python`` meaning this
  interpreter; a ``console`` block's ``$ `` prompts are stripped and its other lines (output) dropped;
- ``<!-- not run: REASON -->`` above a block: not run (a ``pip install``, a Ray cluster address, hours of
  simulation), and the reason must be given (it may hold a ``;``, so put other markers first);
- ``<!-- slow -->``: a heavy block, in the slow tier (``pytest.mark.slow``); the rest are the fast tier;
- ``<!-- paper data -->``: needs ``../shared/data/paper-objects`` (`helpers.PAPER_DATA`), skipped without it;
- ``<!-- file: NAME -->`` above a block of any language: the block is a file (a manifest, say) that every
  runnable block of the same page finds in its folder as ``NAME``; it is not run itself.

Every temporary folder also holds ``cup.obj`` and ``cup.json``: the built-in cup (`jaxwork.cup`) exported as the
docs show, so that the command-line examples have a mesh and a stiffness map, and ``benchmarks`` (a link to the
repository's, read as from the repository root). Blocks in other languages
(``text``, ``csv``, ``json``, ...) are not code and are not run, unless marked as a file.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import NO_PAPER_DATA, PAPER_DATA

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
RUNNABLE = {"python": "python", "py": "python", "bash": "bash", "sh": "bash", "console": "console",
            "shell": "bash"}
NOT_CODE = {"", "text", "csv", "json", "jsonl", "yaml", "toml", "markdown", "md"}
MARKER = re.compile(r"^<!--\s*(.*?)\s*-->$")
FENCE = re.compile(r"^(\s*)(```+|~~~+)\s*([\w+-]*)")


@dataclasses.dataclass(frozen=True)
class Block:
    page: Path
    line: int  # 1-based line of the opening fence
    language: str
    code: str
    markers: tuple[str, ...]

    @property
    def id(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"

    def marker(self, name: str) -> str | None:
        """The text after ``name:`` (or ``""`` for a bare marker) if the block carries it, else None."""
        for m in self.markers:
            key, _, value = m.partition(":")
            if key.strip() == name:
                return value.strip()
        return None

    @property
    def kind(self) -> str:
        """``"file"``, ``"not run"``, ``"run"`` (a runnable language) or ``"text"`` (not code)."""
        if self.marker("file") is not None:
            return "file"
        if self.marker("not run") is not None:
            return "not run"
        return "run" if self.language in RUNNABLE else "text"


def code_blocks(page: Path) -> list[Block]:
    """Every fenced block of ``page``, with the markers of the HTML comment on the line directly above it."""
    lines = page.read_text(encoding="utf-8").splitlines()
    blocks, i = [], 0
    while i < len(lines):
        match = FENCE.match(lines[i])
        if not match:
            i += 1
            continue
        indent, fence, language = match.group(1), match.group(2), match.group(3).lower()
        start, body = i, []
        i += 1
        while i < len(lines) and not lines[i].strip().startswith(fence):
            body.append(lines[i][len(indent):] if lines[i].startswith(indent) else lines[i])
            i += 1
        i += 1  # the closing fence
        above = lines[start - 1].strip() if start > 0 else ""
        comment = MARKER.match(above)
        markers = []
        for part in (comment.group(1).split(";") if comment else ()):
            if markers and markers[-1].startswith("not run"):  # a reason may hold a ";"
                markers[-1] += ";" + part
            elif part.strip():
                markers.append(part.strip())
        blocks.append(Block(page, start + 1, language, "\n".join(body) + "\n", tuple(markers)))
    return blocks


BLOCKS = [b for page in PAGES for b in code_blocks(page)]
KNOWN_MARKERS = {"not run", "slow", "paper data", "file"}


def _param(block: Block):
    marks = [pytest.mark.slow] if block.marker("slow") is not None else []
    return pytest.param(block, id=block.id, marks=marks)


# ---------------------------------------------------------------------------------------------- classification


def test_blocks_are_found():
    """The collection sees the README's and the pages' examples (a broken parser would pass everything)."""
    runnable = [b for b in BLOCKS if b.kind == "run"]
    assert any(b.page.name == "README.md" and b.language == "python" for b in runnable)
    assert {b.page.name for b in runnable} >= {"README.md", "metrics.md", "cli.md", "batch.md"}


@pytest.mark.parametrize("block", BLOCKS, ids=[b.id for b in BLOCKS])
def test_every_block_runs_or_says_why_not(block: Block):
    """Every block is run, a file, not code, or marked not run with a reason; markers are known ones."""
    for m in block.markers:
        assert m.partition(":")[0].strip() in KNOWN_MARKERS, f"{block.id}: unknown marker {m!r}"
    if block.marker("not run") is not None:
        assert block.marker("not run"), f"{block.id}: 'not run' needs a reason ('<!-- not run: why -->')"
    if block.marker("file") is not None:
        assert re.fullmatch(r"[\w.-]+", block.marker("file")), f"{block.id}: a file marker names a plain file"
    assert block.language in RUNNABLE or block.language in NOT_CODE, (
        f"{block.id}: language {block.language!r} is neither runnable nor text; add it to the test")
    if block.kind == "text":
        assert block.language in NOT_CODE
    if block.language in RUNNABLE and block.kind == "run" and RUNNABLE[block.language] != "python":
        commands = [line for line in _shell_lines(block) if line.strip() and not line.lstrip().startswith("#")]
        assert commands, f"{block.id}: an empty shell block"
        for line in commands:
            word = line.split()[0]
            assert word in ("jaxwork", "python", "cd", "ls", "cat", "test"), (
                f"{block.id}: the shell block runs {word!r}; run only jaxwork or python commands, or mark it "
                "'<!-- not run: why -->'")


# ---------------------------------------------------------------------------------------------- running


@pytest.fixture(scope="session")
def cup_files(tmp_path_factory):
    """``cup.obj`` and ``cup.json``: the built-in cup exported (as docs/cli.md shows)."""
    import jaxwork as jw

    folder = tmp_path_factory.mktemp("cup")
    cup = jw.cup()
    cup.mesh.export(folder / "cup.obj")
    jw.write_stiffness_json(cup.stiffness, folder / "cup.json")
    return folder


def _workdir(block: Block, tmp_path: Path, cup_files: Path) -> Path:
    for name in ("cup.obj", "cup.json"):
        shutil.copy(cup_files / name, tmp_path / name)
    (tmp_path / "benchmarks").symlink_to(ROOT / "benchmarks", target_is_directory=True)
    for other in BLOCKS:
        if other.page == block.page and other.marker("file"):
            (tmp_path / other.marker("file")).write_text(other.code, encoding="utf-8")
    return tmp_path


def _shell_lines(block: Block) -> list[str]:
    """The block's shell commands, one a line (continuation lines joined; a console block's prompts only)."""
    lines = block.code.splitlines()
    if block.language == "console":
        lines = [line[2:] for line in lines if line.startswith("$ ")]
    joined, current = [], ""
    for line in lines:
        if line.rstrip().endswith("\\"):
            current += line.rstrip()[:-1] + " "
        else:
            joined.append(current + line)
            current = ""
    return joined + ([current] if current else [])


def _run(block: Block, tmp_path: Path, cup_files: Path, monkeypatch):
    if block.marker("paper data") is not None and not PAPER_DATA.is_dir():
        pytest.skip(NO_PAPER_DATA)
    folder = _workdir(block, tmp_path, cup_files)
    if RUNNABLE[block.language] == "python":
        import matplotlib

        matplotlib.use("Agg")
        monkeypatch.chdir(folder)
        namespace = {"__name__": "__main__"}
        exec(compile(block.code, block.id, "exec"), namespace)  # noqa: S102  (the docs' own examples)
        return
    bin_dir = folder / ".bin"
    bin_dir.mkdir()
    for name, command in (("python", f'exec "{sys.executable}" "$@"'),
                          ("jaxwork", f'exec "{sys.executable}" -m jaxwork.cli "$@"')):
        shim = bin_dir / name
        shim.write_text(f"#!/bin/sh\n{command}\n")
        shim.chmod(0o755)
    env = dict(os.environ, JAXWORK_CACHE="off", MPLBACKEND="Agg",
               PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}",
               PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    script = "set -euo pipefail\n" + "\n".join(_shell_lines(block)) + "\n"
    done = subprocess.run(["bash", "-c", script], cwd=folder, env=env, capture_output=True, text=True,
                          timeout=1200)
    assert done.returncode == 0, (f"{block.id} exited {done.returncode}\n--- stdout\n{done.stdout[-4000:]}\n"
                                  f"--- stderr\n{done.stderr[-4000:]}")


RUN = [b for b in BLOCKS if b.kind == "run"]


@pytest.mark.parametrize("block", [_param(b) for b in RUN])
def test_block(block: Block, tmp_path, cup_files, monkeypatch):
    """The block runs without error (python: in process, fresh namespace; shell: in a subprocess)."""
    _run(block, tmp_path, cup_files, monkeypatch)

"""Every shell command of README.md and docs/*.md runs as written, with nothing sourced.

Commands live in fenced ``sh`` blocks. A block whose commands take more than a minute or two is
marked by ``<!-- slow -->`` on the line before it (invisible once rendered). Every command, slow or not,
is checked as written: the executable exists (``.venv/bin/...``, never a bare ``dagster`` or ``dg``, which
would not be the project's), ``affordgen`` arguments parse, scripts, Make targets and input files exist,
and nothing points outside the repository. The cheap blocks are then run for real, in an empty
environment (``env -i``), in a scratch folder that sees the repository's files and writes its own
outputs, with a scratch Dagster instance and storage root; one that runs past ``CHEAP_SECONDS`` fails,
saying to mark it: that is how the marking is checked.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
DOCUMENTS = [REPO_ROOT / "README.md", *sorted((REPO_ROOT / "docs").glob("*.md"))]
SHELL_LANGUAGES = {"sh", "bash", "shell", "console"}
SLOW_MARK = "<!-- slow -->"
CHEAP_SECONDS = 180
#: What the documents may not name: paths outside the repository, or sourcing the old environment file.
FORBIDDEN = (re.compile(r"\.\./shared|/work/|/root/|/home/"), re.compile(r"^(source|\.)\s"))
#: Top-level entries of the repository the scratch folder does not link (outputs and machine state).
NOT_LINKED = {".git", "storage", ".dagster_home", ".pytest_cache", ".ruff_cache", ".cache"}


@dataclass(frozen=True)
class Block:
    document: Path
    line: int  #: 1-based line of the opening fence
    slow: bool
    commands: tuple[str, ...]

    @property
    def where(self) -> str:
        return f"{self.document.relative_to(REPO_ROOT)}:{self.line}"


def shell_blocks(document: Path) -> list[Block]:
    """The fenced shell blocks of a markdown file, their commands (continuation lines joined) and marks."""
    lines = document.read_text().splitlines()
    blocks, i = [], 0
    while i < len(lines):
        opening = re.match(r"^```\s*([\w-]*)\s*$", lines[i])
        if not opening:
            i += 1
            continue
        end = next(j for j in range(i + 1, len(lines)) if lines[j].startswith("```"))
        if opening.group(1) in SHELL_LANGUAGES:
            previous = next((lines[k].strip() for k in range(i - 1, -1, -1) if lines[k].strip()), "")
            text = "\n".join(lines[i + 1:end]).replace("\\\n", " ")
            commands = tuple(c for c in (line.strip() for line in text.splitlines()) if c and not c.startswith("#"))
            blocks.append(Block(document, i + 1, previous == SLOW_MARK, commands))
        i = end + 1
    return blocks


BLOCKS = [b for d in DOCUMENTS for b in shell_blocks(d)]


def _argv(command: str) -> list[str]:
    """The command's words without leading ``VAR=value`` assignments and ``nice``."""
    words = shlex.split(command, comments=True)
    while words and (re.match(r"^[A-Z_][A-Z0-9_]*=", words[0]) or words[0] == "nice"):
        words = words[1:]
    return words


def _make_targets() -> set[str]:
    return set(re.findall(r"^([a-z][\w-]*):", (REPO_ROOT / "Makefile").read_text(), re.M))


def check_command(command: str) -> list[str]:
    """What is wrong with one documented command as written (empty: nothing)."""
    problems = [f"names {m.group(0)!r}" for pattern in FORBIDDEN if (m := pattern.search(command))]
    problems += [f"placeholder {m!r}: give a real value, or show the form in a plain block"
                 for m in re.findall(r"<[a-z][\w-]*>", command)]
    words = _argv(command)
    if not words:
        return [*problems, "no command"]
    exe, args = words[0], words[1:]
    if exe == "make":
        problems += [f"no Make target {a!r}" for a in args if "=" not in a and a not in _make_targets()]
    elif exe.startswith(".venv/bin/"):
        if not (BIN / Path(exe).name).exists():
            problems.append(f"{exe} does not exist (make setup)")
        if exe.endswith("/affordgen"):
            from affordgen_cli import build_parser

            try:
                build_parser(args[0] if args else None).parse_args(args)
            except SystemExit:
                problems.append(f"affordgen does not accept: {shlex.join(args)}")
        if exe.endswith("/python") and args and args[0].endswith(".py") and not (REPO_ROOT / args[0]).exists():
            problems.append(f"no script {args[0]}")
    elif exe.startswith("scripts/"):
        if not (REPO_ROOT / exe).exists():
            problems.append(f"no script {exe}")
    else:
        problems.append(f"{exe!r}: write the venv's command, .venv/bin/{exe}, or a make target")
    problems += [f"no file {a}" for a in args if a.startswith("data/") and not (REPO_ROOT / a).exists()]
    return problems


def test_documents_have_shell_blocks_and_marks_sit_on_blocks() -> None:
    assert any(b.document.name == "README.md" and not b.slow for b in BLOCKS), "the README has no cheap block"
    for document in DOCUMENTS:
        lines = document.read_text().splitlines()
        for n, line in enumerate(lines):
            if line.strip() == SLOW_MARK:
                following = next((x for x in lines[n + 1:] if x.strip()), "")
                assert following.startswith("```"), f"{document.name}:{n + 1}: {SLOW_MARK} not before a code block"


@pytest.mark.parametrize("block", BLOCKS, ids=lambda b: b.where)
def test_every_command_is_valid_as_written(block: Block) -> None:
    problems = {c: p for c in block.commands if (p := check_command(c))}
    assert not problems, f"{block.where}: {problems}"


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    """A folder that looks like the repository (its files linked) but keeps what the commands write."""
    root = tmp_path_factory.mktemp("clone")
    for entry in REPO_ROOT.iterdir():
        if entry.name not in NOT_LINKED:
            (root / entry.name).symlink_to(entry)
    (root / "home").mkdir()
    (root / "home" / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    return root


@pytest.mark.parametrize("block", [b for b in BLOCKS if not b.slow], ids=lambda b: b.where)
def test_cheap_blocks_run_in_an_empty_environment(block: Block, scratch: Path) -> None:
    env = ["env", "-i", "PATH=/usr/bin:/bin", f"HOME={scratch}", f"DAGSTER_HOME={scratch / 'home'}",
           f"AFFORDGEN_STORAGE_ROOT={scratch / 'storage'}", "OMP_NUM_THREADS=1"]
    script = "set -e\n" + "\n".join(block.commands)
    try:
        result = subprocess.run([*env, "bash", "-c", script], cwd=scratch, capture_output=True, text=True,
                                timeout=CHEAP_SECONDS)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{block.where} ran past {CHEAP_SECONDS} s: mark the block {SLOW_MARK}")
    assert result.returncode == 0, f"{block.where}: exit {result.returncode}\n{result.stderr[-3000:]}"

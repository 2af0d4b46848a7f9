"""Every command in README.md and docs/ runs as written: the short ones run here (the quickstart, every
`--help` line); each long one is listed in SKIPPED with why, and the flags of its `python -m fdm_jax`
command are checked against that command's arguments instead."""

import dataclasses
import importlib
import os
import re
import shlex
import subprocess
import sys
import typing
from pathlib import Path

import pytest

from fdm_jax.__main__ import COMMANDS

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
PYTHON = (".venv/bin/python", "python")

# (pattern searched in a bash command or a Python block, why it does not run here); each must match.
SKIPPED = (
    (r"^make (run|test)$", "the demo pipeline (about 13 minutes) and the whole suite"),
    (r"-m fdm_jax (?!.*--help)", "collects, trains, evaluates, navigates, exports or views on make run's out/: "
                                  "minutes to hours (flags checked by test_skipped_commands_take_their_flags)"),
    (r"^\S+ experiments/\w+\.py ", "a study on make run's out/ of tens of minutes"),
    (r"^(rerun|python -m mujoco\.viewer) ", "opens a viewer window"),
    (r'open_dataset\("out/data/train"\)', "reads the collection of make collect"),
    (r'load_model\("out/runs/fdm"\)', "reads make run's out/runs/fdm and out/data/test_2d"),
    (r'load_exported\("planner\.fdmx"\)', "the exported planner's calls: observation and windows as above"),
)


def fenced_blocks(text: str) -> list[tuple[str, str]]:
    """(language, body) of every fenced code block of a markdown page."""
    return re.findall(r"^```(\w*)\n(.*?)^```", text, flags=re.S | re.M)


def bash_commands(body: str) -> list[str]:
    """The commands of a bash block, one string each: continued lines joined, comments dropped."""
    joined = re.sub(r"\\\n", " ", body)
    commands = (shlex.join(shlex.split(line, comments=True)) for line in joined.splitlines())
    return [command for command in commands if command]


def documented() -> list[tuple[str, str, str]]:
    """(page, "bash" or "python", command or block) for everything a reader is told to run."""
    items = []
    for page in PAGES:
        for language, body in fenced_blocks(page.read_text()):
            name = page.relative_to(REPO).as_posix()
            if language == "bash":
                items += [(name, "bash", command) for command in bash_commands(body)]
            elif language == "python":
                items.append((name, "python", body))
    return items


def skip_reason(item: str) -> str | None:
    reasons = [reason for pattern, reason in SKIPPED if re.search(pattern, item, flags=re.M)]
    assert len(reasons) <= 1, f"{item!r} matches several SKIPPED patterns"
    return reasons[0] if reasons else None


ITEMS = documented()
RUN = [item for item in ITEMS if skip_reason(item[2]) is None]


def test_every_skip_names_something_documented():
    for pattern, _ in SKIPPED:
        assert any(re.search(pattern, item, flags=re.M) for _, _, item in ITEMS), f"SKIPPED {pattern!r} is stale"
    assert any(kind == "python" for _, kind, _ in RUN) and any("--help" in item for _, _, item in RUN)


def _run(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """argv run in cwd on this checkout's fdm_jax (whatever the venv's editable install points at)."""
    return subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "PYTHONPATH": str(REPO), "COLUMNS": "160"})


@pytest.mark.parametrize("page,kind,item", RUN, ids=[f"{page}:{item.splitlines()[0][:60]}" for page, _, item in RUN])
def test_documented_command_runs_as_written(page, kind, item, tmp_path):
    """Runs in a scratch directory that sees the repository's committed results, so that what a command
    writes stays out of the checkout."""
    (tmp_path / "experiments").symlink_to(REPO / "experiments")
    if kind == "python":
        result = _run([sys.executable, "-c", item], tmp_path)
    else:
        argv = shlex.split(item)
        assert argv[0] in PYTHON, f"{page}: {item!r} is neither run here nor listed in SKIPPED"
        result = _run([sys.executable, *argv[1:]], tmp_path)
    assert result.returncode == 0, f"{page}: {item}\n{result.stderr[-3000:]}"
    assert result.stdout.strip(), f"{page}: {item} printed nothing"


def _flags(args_class, prefix: str = "--") -> set[str]:
    """The flags tyro makes of a command's arguments dataclass: --field-name, --no-field-name for a bool, and
    --field-name.sub-field for a nested dataclass."""
    flags = set()
    hints = typing.get_type_hints(args_class, include_extras=True)
    for field in dataclasses.fields(args_class):
        name, hint = prefix + field.name.replace("_", "-"), hints[field.name]
        if dataclasses.is_dataclass(hint):
            flags |= _flags(hint, name + ".")
        else:
            flags |= {name, prefix + "no-" + name[len(prefix):]} if hint is bool else {name}
    return flags


def test_skipped_commands_take_their_flags():
    """A long command that does not run here still names its command and only flags that command has."""
    checked = 0
    for page, kind, item in ITEMS:
        argv = shlex.split(item) if kind == "bash" else []
        if argv[1:3] != ["-m", "fdm_jax"] or "--help" in argv:
            continue
        assert argv[3] in COMMANDS, f"{page}: {item!r} names no command of {sorted(COMMANDS)}"
        module, attribute = COMMANDS[argv[3]][0].split(":")
        known = _flags(getattr(importlib.import_module(module), attribute))
        unknown = {arg.split("=")[0] for arg in argv[4:] if arg.startswith("--")} - known
        assert not unknown, f"{page}: {item!r} passes {sorted(unknown)}, which `{argv[3]}` does not take"
        checked += 1
    assert checked

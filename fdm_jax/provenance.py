"""Which code produced a result: the checkout's commit, recorded beside what it made."""

from __future__ import annotations

import pathlib
import subprocess

REPO = pathlib.Path(__file__).resolve().parents[1]


def checkout_commit(repo: pathlib.Path = REPO) -> str:
    """The checkout's short commit, "+dirty" where tracked files differ from it; "unknown" outside git."""
    def git(*args):
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=repo, check=True).stdout.strip()

    try:
        return git("rev-parse", "--short", "HEAD") + ("+dirty" if git("status", "--porcelain", "-uno") else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"

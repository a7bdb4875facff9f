"""What every command-line program of the project shares: its rule for bad input, and how
it writes a JSON file that another process may be reading."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any, NoReturn

__all__ = ["READY_KEYS", "CliParser", "read_ready_file", "write_json_atomic", "write_ready_file"]


class CliParser(argparse.ArgumentParser):
    """argparse with the project's rule for bad input: one line on stderr, exit status 2
    (argparse's own prints the whole usage first)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def write_json_atomic(path: Path, content: Any) -> None:
    """Write ``content`` as JSON and replace ``path`` with it in one rename, so that a reader
    polling the file (a runner, a test) never sees half of it. Raises OSError."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(content, indent=1), encoding="utf-8")
    os.replace(tmp, path)


#: The ready file a server program writes once it is listening (``--ready-file PATH``), so
#: that whoever started it knows when to go on without reading its log:
#:
#:   {"program": "ams-fc", "pid": 4242, "addresses": {"plant": "0.0.0.0:14560", ...}}
#:
#: ``addresses``: what it listens on, name → "host:port" (names per program, in its docs).
#: The file appears whole (atomic rename) and only when the program serves.
READY_KEYS = ("program", "pid", "addresses")


def write_ready_file(path: Path | None, program: str, addresses: dict[str, str]) -> None:
    """Announce that ``program`` is listening on ``addresses`` (no-op without a path)."""
    if path is not None:
        write_json_atomic(path, {"program": program, "pid": os.getpid(), "addresses": addresses})


def read_ready_file(path: Path) -> dict[str, Any] | None:
    """The ready file's content, or None while it does not exist (or is not a ready file)."""
    try:
        content = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    ok = isinstance(content, dict) and all(k in content for k in READY_KEYS)
    return content if ok else None

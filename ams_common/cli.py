"""What every command-line program of the project shares: its rule for bad input, and how
it writes a JSON file that another process may be reading."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any, NoReturn

__all__ = ["CliParser", "write_json_atomic"]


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

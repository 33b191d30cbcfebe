"""Writing a file so that a reader never sees half of it (via a temporary file and a rename)."""

from __future__ import annotations

import json
from pathlib import Path


def write_json(path: Path, data, indent: int = 2) -> Path:
    """Writes ``data`` as JSON (and a final newline) to ``path``, atomically."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=indent) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path

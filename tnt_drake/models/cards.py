"""Model cards: the markdown file next to each shipped model (data, command, metrics, date)."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any


def _kv_lines(d: Mapping[str, Any]) -> list[str]:
    return [f"- {k}: {json.dumps(v, default=str) if isinstance(v, (dict, list)) else v}" for k, v in d.items()]


def write_model_card(path: str | os.PathLike[str], title: str, summary: str, sections: Mapping[str, Any]) -> Path:
    """Write ``path`` (markdown): a title, a summary paragraph, then one section per entry.

    A section's value is a string (written as is) or a mapping (written as a bullet list).
    """
    lines = [f"# {title}", "", summary.strip(), ""]
    for name, body in sections.items():
        lines += [f"## {name}", ""]
        lines += _kv_lines(body) if isinstance(body, Mapping) else [str(body).rstrip()]
        lines.append("")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".tmp-{path.name}")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, path)
    return path

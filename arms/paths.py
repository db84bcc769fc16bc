"""Where the bundled assets are: ``assets/`` beside the packages (editable or source
checkout), or ``arms/assets`` inside an installed wheel."""

from __future__ import annotations

from pathlib import Path


def asset_dir() -> Path:
    here = Path(__file__).resolve().parent
    for cand in (here / "assets", here.parent / "assets"):
        if (cand / "scenarios").is_dir():
            return cand
    raise FileNotFoundError("bundled assets not found beside the arms package")

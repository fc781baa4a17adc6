"""Where the bench runs: the repo root, which call sites are named relative to and git runs in."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

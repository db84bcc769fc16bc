"""The errors every layer raises for bad input (the command line turns them into exit status 2)."""

from __future__ import annotations

__all__ = ["ScenarioError"]


class ScenarioError(ValueError):
    """A scenario or override that cannot be run; the message is one line."""

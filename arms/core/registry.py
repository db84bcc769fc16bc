"""Registries: names -> plug-ins (plant models, controller kinds, network models).

In the manner of Gymnasium's ``register``/``make``: a plug-in is registered under a name (or a
lazy factory that builds it on first use), found by that name, else among the package entry
points of the registry's group (``[project.entry-points."arms.controllers"]`` in a plug-in's
``pyproject.toml``), else as a dotted path ``package.module:attribute``.  Whatever is found is
checked against the registry's contract (``check``) once, when it is first looked up, so a
plug-in that lacks a member fails with one line naming it, not deep inside a run.
"""

from __future__ import annotations

import difflib
import importlib
import sys
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any, Generic, TypeVar

__all__ = ["Registry", "RegistryError"]


class RegistryError(ValueError):
    """An unknown or malformed registry name (the command line turns it into exit status 2)."""


T = TypeVar("T")


class Registry(Generic[T]):
    """Names -> plug-ins of one kind (``what``: "controller", "plant model", "network model").

    ``check(obj, name) -> obj`` validates (and may adapt, e.g. instantiate a class) what is found;
    it raises :class:`RegistryError` with the reason.
    """

    def __init__(self, what: str, group: str, check: Callable[[Any, str], T] | None = None):
        self.what, self.group = what, group
        self._check = check
        self._items: dict[str, T] = {}
        self._factories: dict[str, Callable[[], T]] = {}
        self._builtin: list[str] = []
        self._origins: dict[str, str] = {}  # name -> the module that registered it (at run time)

    def register(
        self,
        name: str,
        item: T | None = None,
        *,
        lazy: Callable[[], T] | None = None,
        builtin: bool = False,
        _origin: str | None = None,
    ):
        """Register ``item`` under ``name`` (or a zero-argument ``lazy`` factory); usable as a decorator.

        ``builtin`` marks the project's own entries (those the generated docs describe).  The module
        that registers a plug-in is remembered (:meth:`origin`): a process that runs a case of it
        elsewhere (a campaign's worker) imports that module first.
        """
        origin = _origin or sys._getframe(1).f_globals.get("__name__", "")
        if item is None and lazy is None:
            return lambda obj: self.register(name, obj, builtin=builtin, _origin=origin) or obj
        if builtin:
            self._builtin.append(name)
        else:
            self._origins[name] = origin
        if lazy is not None:
            self._factories[name] = lazy
        else:
            self._items[name] = self._checked(item, name)
        return item

    def origin(self, name: str) -> str | None:
        """The module that registered ``name`` at run time (``"__main__"`` for a script or a notebook),
        or None: a built-in entry, an entry point or a dotted path, which any process finds by itself."""
        return None if ":" in name else self._origins.get(name)

    def names(self) -> list[str]:
        return sorted({*self._items, *self._factories})

    def builtin_names(self) -> list[str]:
        """The project's own entries, in the order they were registered."""
        return list(self._builtin)

    def _checked(self, obj: Any, name: str) -> T:
        return self._check(obj, name) if self._check is not None else obj

    def get(self, name: str) -> T:
        if name in self._items:
            return self._items[name]
        if name in self._factories:
            self._items[name] = self._checked(self._factories.pop(name)(), name)
            return self._items[name]
        for ep in entry_points(group=self.group):
            if ep.name == name:
                self._items[name] = self._checked(ep.load(), name)
                return self._items[name]
        if ":" in name:
            mod, _, attr = name.partition(":")
            try:
                obj: Any = importlib.import_module(mod)
                for part in attr.split("."):
                    obj = getattr(obj, part)
            except (ImportError, AttributeError) as exc:
                raise RegistryError(f"{self.what} {name!r}: cannot import it ({exc})") from None
            self._items[name] = self._checked(obj, name)
            return self._items[name]
        close = difflib.get_close_matches(name, self.names(), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise RegistryError(
            f"unknown {self.what} {name!r}{hint}: registered are {', '.join(self.names())}, "
            "or give 'package.module:Name'"
        )

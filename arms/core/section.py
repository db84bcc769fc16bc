"""Typed, frozen parameter sections (msgspec Structs), validated once, where they are built.

Every part of a scenario (the hysteresis, an RBF layout, a controller's gains, a plant's
parameters) is a :class:`Section`: a frozen ``msgspec.Struct`` whose fields carry their type,
unit, bounds and meaning (:func:`doc`).  msgspec checks types and bounds when a scenario is
decoded; rules that involve several fields live in the section's :meth:`Section.check`, which
runs on construction (so a section built in Python is checked the same way) and raises
:class:`FieldError` naming the fields.  ``docs/scenarios.md`` and the JSON Schema for editors are
generated from the same definitions (``arms/scenario.py``).

This is the configuration base of every layer: the sections of the controllers
(:class:`arms.core.contracts.ControllerSection`), of the plant models and of the network models
derive from :class:`Section`.
"""

from __future__ import annotations

import math
from typing import Any

import msgspec

__all__ = ["Section", "FieldError", "Dimension", "doc", "flatten_keys"]


class FieldError(ValueError):
    """A rule over the fields ``fields`` of a section is broken; ``rule`` says which."""

    def __init__(self, fields: tuple[str, ...], rule: str):
        super().__init__(f"{', '.join(fields)}: {rule}")
        self.fields, self.rule = tuple(fields), rule


def doc(text: str, unit: str = "", **schema: Any) -> msgspec.Meta:
    """Field metadata: meaning and unit (shown in docs/scenarios.md and the JSON Schema)."""
    extra = {"unit": unit} if unit else {}
    return msgspec.Meta(description=text, extra=extra, extra_json_schema={**schema, **({"unit": unit} if unit else {})})


def _finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    return True


class Section(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of every scenario section: finite numbers everywhere, then :meth:`check`."""

    def __post_init__(self) -> None:
        for name in self.__struct_fields__:
            if not _finite(getattr(self, name)):
                raise FieldError((name,), "must be a finite number")
        self.check()

    def check(self) -> None:
        """Rules over several fields; raise :class:`FieldError`."""


class Dimension(msgspec.Struct, frozen=True):
    """One design parameter a tuner searches (``arms tune``): a name, a range, log or linear.

    A controller declares its space with ``tuning_space(order, dt) -> list[Dimension]`` and turns
    a point of it into scenario overrides with ``tuning_sets(values, order) -> list[str]``.
    """

    name: str
    lo: float
    hi: float
    log: bool = True
    meaning: str = ""


def flatten_keys(d: dict, prefix: str = "") -> dict[str, Any]:
    """Nested tables as dotted keys: ``{"a": {"b": 1}}`` -> ``{"a.b": 1}``."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten_keys(v, key + "."))
        else:
            out[key] = v
    return out

"""One registry of the swappable parts: receivers, signal laws, producer policies, detectors.

Each part declares, in the module that defines it, its kind, its name, how to build it from its
scenario section, which of the section's shared fields it uses and the schema of its own fields
(a pydantic model). The scenario's schema is composed from these declarations
(:mod:`illusion.config.scenario`): a new receiver, sensor law, producer or detector is one new
module that calls :func:`register`, nothing else is edited.

The registry finds the modules that declare parts through the entry points of the group
``illusion.parts`` (the built-in ones are declared in the project's ``pyproject.toml``; another
package adds its own the same way, or calls :func:`register` itself), loaded on the first
lookup. It holds classes and functions only (no run state): registering the same part again
with the same builder is a no-op, with another builder an error, so two libraries cannot
silently replace each other's part.

Kinds and the section key that names the part:

=========== ================ =========================================================
kind        section.key      builder signature
=========== ================ =========================================================
receiver    receiver.model   ``build(section, sensor) -> Receiver``
producer    producer.policy  ``build(section, receiver) -> Policy``
law         world.law        ``build(section) -> SignalLaw``
detector    detectors[].kind ``build(section, receiver) -> Detector``
=========== ================ =========================================================

``section`` is the validated section (shared fields as attributes; the part's own fields in
``section.options``, a dict validated by its schema).
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel

from illusion.errors import InputError

__all__ = [
    "KINDS",
    "Component",
    "component",
    "components",
    "names",
    "register",
    "reserve",
    "unregister",
]

#: The kinds of part, with the section key naming a part of each kind.
KINDS: Mapping[str, str] = {
    "receiver": "receiver.model",
    "producer": "producer.policy",
    "law": "world.law",
    "detector": "detectors.kind",
}


@dataclass(frozen=True)
class Component:
    """A registered part.

    Attributes
    ----------
    kind, name : str
        E.g. ``("receiver", "motion-aware")``.
    build : callable
        See the table of :mod:`illusion.registry`.
    uses : tuple of str
        The section's shared optional fields this part reads (``("disturbance",)``); a shared
        field it does not use draws a :class:`~illusion.errors.ScenarioWarning` when given.
    requires : mapping of str to str
        Shared fields that must be given for this part, with what they are (for the message).
    schema : pydantic model class, optional
        The part's own fields (beyond the shared ones), validated into ``section.options``.
    summary : str
        One line for ``--help`` texts and documentation.
    """

    kind: str
    name: str
    build: Callable[..., Any]
    uses: tuple[str, ...] = ()
    requires: Mapping[str, str] = field(default_factory=dict)
    schema: type[BaseModel] | None = None
    summary: str = ""

    @property
    def own_fields(self) -> tuple[str, ...]:
        """The names of the fields of :attr:`schema`."""
        return () if self.schema is None else tuple(self.schema.model_fields)


_PARTS: dict[str, dict[str, Component]] = {kind: {} for kind in KINDS}

#: The shared fields of each kind's section (declared by the scenario schema): a part's own
#: field may not take one of these names.
_RESERVED: dict[str, frozenset[str]] = {kind: frozenset() for kind in KINDS}

#: The entry-point group of the modules that declare parts.
ENTRY_POINT_GROUP = "illusion.parts"
_discovered: list[bool] = []


def _discover() -> None:
    """Load every module of :data:`ENTRY_POINT_GROUP` once (each calls :func:`register`)."""
    if _discovered:
        return
    _discovered.append(True)
    for entry in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        entry.load()


def register(
    kind: str,
    name: str,
    build: Callable[..., Any],
    *,
    uses: tuple[str, ...] = (),
    requires: Mapping[str, str] | None = None,
    schema: type[BaseModel] | None = None,
    summary: str = "",
) -> Component:
    """Declare a part: ``register("receiver", "toy", build, schema=ToyFields)``.

    Raises
    ------
    InputError
        An unknown kind, an empty name, or a name already taken by another builder.
    """
    if kind not in KINDS:
        raise InputError("kind", f"unknown kind {kind!r}, expected one of {', '.join(KINDS)}")
    if not isinstance(name, str) or not name.strip():
        raise InputError("name", "a part needs a non-empty name")
    part = Component(kind, name, build, tuple(uses), dict(requires or {}), schema, summary)
    _check_own_fields(part, _RESERVED[kind])
    old = _PARTS[kind].get(name)
    if old is not None and old.build is not build:
        raise InputError("name", f"a {kind} named {name!r} is already registered")
    _PARTS[kind][name] = part
    return part


def _check_own_fields(part: Component, reserved: frozenset[str]) -> None:
    clash = sorted(set(part.own_fields) & reserved)
    if clash:
        raise InputError(
            "schema",
            f"the {part.kind} {part.name!r} declares its own field {clash[0]!r}, a shared field "
            f"of [{KINDS[part.kind].split('.')[0]}] (it would shadow what the file says there)",
        )


def reserve(kind: str, fields: tuple[str, ...]) -> None:
    """Declare the shared fields of ``kind``'s section (the scenario schema does): parts'
    own fields may not take their names. Checked for the parts already registered too."""
    _RESERVED[kind] = _RESERVED[kind] | frozenset(fields)
    for part in _PARTS[kind].values():
        _check_own_fields(part, _RESERVED[kind])


def unregister(kind: str, name: str) -> None:
    """Remove a part (tests and notebooks that declare a part for a while)."""
    _PARTS[kind].pop(name, None)


def names(kind: str) -> tuple[str, ...]:
    """The registered names of a kind, in registration order (built-ins first)."""
    _discover()
    return tuple(_PARTS[kind])


def components(kind: str) -> tuple[Component, ...]:
    """The registered parts of a kind."""
    _discover()
    return tuple(_PARTS[kind].values())


def component(kind: str, name: str) -> Component:
    """The part ``name`` of ``kind``.

    Raises
    ------
    InputError
        At the section key of the kind (``receiver.model``), listing the registered names.
    """
    _discover()
    try:
        return _PARTS[kind][name]
    except KeyError:
        raise InputError(
            KINDS[kind], f"unknown {kind} {name!r}, expected one of {', '.join(names(kind))}"
        ) from None

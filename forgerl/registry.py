"""The two registries through which everything reaches the seams: Process backends and controllers.

An entry is a name and a factory that takes keyword arguments (a mesh, a checkpoint path, gains), so a
worker task, the CLI and the gymnasium env all build any backend or controller from ``(name, kwargs)``:

- a backend factory is called as ``factory(geometry, **kwargs)`` and returns a ``forgerl.process.Process``;
- a controller factory is called as ``factory(**kwargs)`` and returns a ``forgerl.controller.Controller``.

A factory may be registered as a ``"module:attribute"`` string, resolved (imported) on first use, so the
core names the FE (and a later surrogate, DDPG agent or MPC) without importing it, and a later module adds
itself with one line, anywhere, before it is built::

    from forgerl.registry import register_backend, register_controller

    register_backend("surrogate", "forgerl.surrogate.process:SurrogateProcess")
    register_controller("mpc", "forgerl.mpc.controller:MPCController")

Keyword arguments are checked against the factory's signature before it is called: an unknown name, an
unknown or missing argument, or a value of the wrong simple type (``float``, ``int``, ``str``, ``bool``,
optionally ``| None``) raises ``InputError`` naming what is allowed. The CLI passes arguments as repeatable
``--backend-arg KEY=VALUE`` / ``--controller-arg KEY=VALUE`` (``parse_arguments``).
"""

from __future__ import annotations

import importlib
import inspect
import json
import typing
from collections.abc import Callable, Iterable, Mapping
from typing import TYPE_CHECKING, Any

from forgerl.errors import InputError

if TYPE_CHECKING:
    from forgerl.controller import Controller
    from forgerl.process import Geometry, Process

Factory = Callable[..., Any]

_SIMPLE_TYPES: dict[type, tuple[type, ...]] = {float: (int, float), int: (int,), str: (str,), bool: (bool,)}
"""Annotation → accepted value types: an int is a fine float; a bool is no number here (``True`` for a gain
is a typo, not 1)."""


class Registry:
    """Factories by name, each resolved from its ``"module:attribute"`` path on first use.

    :param kind: what the entries are (``backend``, ``controller``), for messages.
    :param entries: the built-in entries, name → factory or ``"module:attribute"``.
    :param leading: names of the positional parameters the registry passes itself (``geometry``), not
        offered as keyword arguments.
    """

    def __init__(self, kind: str, entries: Mapping[str, str | Factory], leading: tuple[str, ...] = ()) -> None:
        self.kind = kind
        self.leading = leading
        self._entries: dict[str, str | Factory] = dict(entries)

    def register(self, name: str, factory: str | Factory, *, replace: bool = False) -> None:
        """Add an entry; ``replace`` allows overriding an existing name (otherwise a ValueError)."""
        if name in self._entries and not replace:
            raise ValueError(f"{self.kind} {name!r} is already registered; pass replace=True to override it")
        self._entries[name] = factory

    def names(self) -> tuple[str, ...]:
        """Registered names, in registration order."""
        return tuple(self._entries)

    def factory(self, name: str) -> Factory:
        """The factory of a name, imported on first use; InputError naming the allowed ones otherwise."""
        try:
            entry = self._entries[name]
        except KeyError:
            raise InputError(f"unknown {self.kind} {name!r}; allowed: {', '.join(self._entries)}") from None
        if isinstance(entry, str):
            module, _, attribute = entry.partition(":")
            entry = getattr(importlib.import_module(module), attribute)
            self._entries[name] = entry
        return entry

    def arguments(self, name: str) -> dict[str, inspect.Parameter]:
        """The keyword arguments an entry takes, by name (the leading positional ones left out)."""
        parameters = inspect.signature(self.factory(name)).parameters
        return {k: p for k, p in parameters.items() if k not in self.leading and k != "self"}

    def check(self, name: str, kwargs: Mapping[str, Any]) -> None:
        """InputError unless ``kwargs`` fit the entry's signature (names, required ones, simple types)."""
        factory = self.factory(name)
        allowed = self.arguments(name)
        takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in allowed.values())
        named = {k: p for k, p in allowed.items() if p.kind is not inspect.Parameter.VAR_KEYWORD}
        listed = ", ".join(named) or "none"
        for key in kwargs:
            if key not in named and not takes_any:
                raise InputError(f"unknown argument {key!r} for {self.kind} {name}; allowed: {listed}")
        missing = [k for k, p in named.items() if p.default is inspect.Parameter.empty and k not in kwargs]
        if missing:
            raise InputError(f"{self.kind} {name} needs the argument(s) {', '.join(missing)}; allowed: {listed}")
        hints = _type_hints(factory)
        for key, value in kwargs.items():
            accepted = _accepted_types(hints.get(key))
            if accepted is not None and not _is_instance(value, accepted):
                wanted = " or ".join(sorted({t.__name__ for t in accepted}))
                raise InputError(f"{self.kind} {name} argument {key}={value!r} is not allowed; it must be {wanted}")

    def build(self, name: str, *leading: Any, **kwargs: Any) -> Any:
        """Check the arguments, then call the factory."""
        self.check(name, kwargs)
        return self.factory(name)(*leading, **kwargs)


def _type_hints(factory: Factory) -> dict[str, Any]:
    target = factory.__init__ if inspect.isclass(factory) else factory
    try:
        return typing.get_type_hints(target)
    except Exception:  # noqa: BLE001 - an annotation that does not resolve only turns the type check off
        return {}


def _accepted_types(hint: Any) -> tuple[type, ...] | None:
    """The value types a simple annotation accepts (``NoneType`` included for ``X | None``); None when the
    annotation is not one of the simple ones (anything is then passed through)."""
    if hint in _SIMPLE_TYPES:
        return _SIMPLE_TYPES[hint]
    members = typing.get_args(hint)
    if members and type(None) in members:
        rest = [m for m in members if m is not type(None)]
        if len(rest) == 1 and rest[0] in _SIMPLE_TYPES:
            return (*_SIMPLE_TYPES[rest[0]], type(None))
    return None


def _is_instance(value: Any, accepted: tuple[type, ...]) -> bool:
    if isinstance(value, bool) and bool not in accepted:
        return False
    return isinstance(value, accepted)


def parse_arguments(assignments: Iterable[str] | None, flag: str) -> dict[str, Any]:
    """``KEY=VALUE`` strings of a repeatable CLI flag as keyword arguments.

    A value is read as JSON when it is one (``1.5``, ``3``, ``true``, ``null``, ``"text"``), else kept as the
    string (``mesh=10x16``). A missing ``=``, an empty key or a key given twice is an InputError naming
    ``flag``.
    """
    kwargs: dict[str, Any] = {}
    for text in assignments or ():
        key, sep, raw = text.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InputError(f"{flag} {text!r} is not KEY=VALUE")
        if key in kwargs:
            raise InputError(f"{flag} gives {key!r} twice")
        try:
            kwargs[key] = json.loads(raw)
        except json.JSONDecodeError:
            kwargs[key] = raw
    return kwargs


BACKENDS = Registry(
    "backend",
    {
        "fe": "forgerl.fe.process:fe_process",
        "homogeneous": "forgerl.material.homogeneous:HomogeneousProcess",
        "surrogate": "forgerl.surrogate.process:surrogate_process",
    },
    leading=("geometry",),
)
"""Process backends: the implicit FE (``forgerl.fe.process.fe_process``), the analytic homogeneous stand-in
(``forgerl.material.homogeneous.HomogeneousProcess``, argument ``stress_factor``) and the learned surrogate
(``forgerl.surrogate.process.surrogate_process``, argument ``model``: a path, default the shipped one)."""

CONTROLLERS = Registry(
    "controller",
    {
        "constant-rate": "forgerl.controllers:ConstantStrainRate",
        "constant-velocity": "forgerl.controllers:ConstantVelocity",
        "fixed": "forgerl.controllers:FixedProfileController",
        "pid": "forgerl.controllers:press_pid",
        "privileged-pid": "forgerl.controllers:privileged_pid",
        "mpc": "forgerl.mpc.controller:MPC",
        "privileged-mpc": "forgerl.mpc.controller:PrivilegedMPC",
        "ddpg": "forgerl.rl.controller:AgentController",
    },
)
"""Controllers; ``privileged-pid`` and ``privileged-mpc`` read σ (best-case references, no press can run
them; the privileged MPC is also given the surface); ``mpc`` plans on the surrogate from d, F, v only;
``ddpg`` is a trained agent (argument ``agent``: an SB3 zip or a ``train-policy`` run folder, default the
shipped one)."""


def register_backend(name: str, factory: str | Factory, *, replace: bool = False) -> None:
    """Register a Process backend: ``factory(geometry, **kwargs) -> Process``, or its ``"module:attr"``."""
    BACKENDS.register(name, factory, replace=replace)


def register_controller(name: str, factory: str | Factory, *, replace: bool = False) -> None:
    """Register a controller: ``factory(**kwargs) -> Controller``, or its ``"module:attr"``."""
    CONTROLLERS.register(name, factory, replace=replace)


def make_process(geometry: Geometry, backend: str, kwargs: Mapping[str, Any] | None = None) -> Process:
    """The Process of a backend name and its keyword arguments."""
    return BACKENDS.build(backend, geometry, **dict(kwargs or {}))


def make_controller(name: str, kwargs: Mapping[str, Any] | None = None) -> Controller:
    """A fresh controller of a name and its keyword arguments."""
    return CONTROLLERS.build(name, **dict(kwargs or {}))

"""Policies registered by name, each with a frozen config dataclass.

``cosim run SCENARIO --policy NAME`` and scenario ``policy:``/``policy_args:`` resolve through
here, so adding a policy (``dvdp`` later) is one decorator. Built-in policies live in modules
that import this one; they are imported lazily on the first lookup to avoid import cycles.

Usage::

    @register_policy("expert")
    @dataclass(frozen=True)
    class ExpertConfig: ...

    cfg = get_policy_config("expert", standoff_m=0.5)      # == make_policy(...)
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)

_REGISTRY: dict[str, type] = {}
_BUILTIN_MODULES = ("policies.expert.vpg", "policies.marker", "policies.learned")
_builtins_loaded = False


def register_policy(name: str, config_cls: type | None = None) -> Callable[[type], type] | type:
    """Register ``config_cls`` (a dataclass) under ``name``; usable as a decorator or a call.

    Re-registering the same class is a no-op (module reloads); another class under a taken
    name is an error, so two policies can never silently shadow each other.
    """
    if not name or not isinstance(name, str):
        raise ValueError(f"register_policy: name must be a non-empty string, got {name!r}")

    def _do(cls: type) -> type:
        if not dataclasses.is_dataclass(cls):
            raise TypeError(f"register_policy({name!r}): {cls!r} is not a dataclass")
        old = _REGISTRY.get(name)
        if old is not None and old.__qualname__ != cls.__qualname__:
            raise ValueError(f"register_policy: name {name!r} already taken by {old.__qualname__}")
        _REGISTRY[name] = cls
        return cls

    return _do(config_cls) if config_cls is not None else _do


def _load_builtins() -> None:
    global _builtins_loaded
    if _builtins_loaded:
        return
    _builtins_loaded = True
    for mod in _BUILTIN_MODULES:
        try:
            importlib.import_module(mod)
        except ImportError as exc:  # a missing optional policy must not hide the others
            log.warning("policy module %s could not be imported: %s", mod, exc)


def list_policies() -> list[str]:
    """Names of all registered policies, sorted."""
    _load_builtins()
    return sorted(_REGISTRY)


def get_policy_class(name: str) -> type:
    """The config dataclass registered under ``name``."""
    _load_builtins()
    try:
        return _REGISTRY[name]
    except KeyError:
        raise KeyError(
            f"unknown policy {name!r}; registered: {', '.join(sorted(_REGISTRY)) or 'none'}"
        ) from None


def _apply(cls: type, base: Any, overrides: dict[str, Any], where: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {unknown}; expected some of {sorted(fields)}")
    kwargs: dict[str, Any] = {}
    for key, value in overrides.items():
        current = getattr(base, key)
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            kwargs[key] = _apply(type(current), current, value, f"{where}.{key}")
        else:
            kwargs[key] = value
    return dataclasses.replace(base, **kwargs)


def get_policy_config(name: str, **overrides: Any) -> Any:
    """A config instance for ``name`` with ``overrides`` applied (nested dataclasses take dicts).

    Unknown fields raise ``ValueError`` naming the policy and the valid fields, because
    scenario files treat unknown keys as errors.
    """
    cls = get_policy_class(name)
    return _apply(cls, cls(), overrides, f"policy {name!r}")


make_policy = get_policy_config
"""Alias used by ``docs/internals.md`` (``make_policy(name, **overrides)``)."""

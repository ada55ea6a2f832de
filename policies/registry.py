"""Policies registered by name: each with its arguments, its preflight check and its planner.

Everything the harness knows about a policy is in its registration, so adding a policy is one
decorator on its config dataclass (and its module in :data:`_BUILTIN_MODULES` when it ships with
the project). ``cosim run SCENARIO --policy NAME``, scenario ``policy:``/``policy_args:``, the
``cosim compare`` matrix, the run graph and :class:`policies.nodes.PolicyNode` all resolve the
name through here and never compare it with a literal.

A registration carries:

- ``config_cls``: the frozen dataclass whose fields are the policy's ``policy_args``;
- ``planner``: what the policy node runs (a :class:`policies.planners.Planner` subclass, or its
  ``"module:Class"`` path, imported only when a node for this policy is built, so heavy imports
  such as torch stay with the policy that needs them);
- ``reads_oracle``: the policy plans from the privileged ``oracle/dock_pose`` (the expert);
  every other policy reads the camera, and the controller first turns the robot until the policy
  reports the dock in view;
- ``preflight``: a check of ``policy_args`` (``"module:function"`` or a callable) run before any
  process starts, raising ``ValueError`` with a message naming what is wrong;
- ``ignored_args``: ``policy_args`` keys the policy accepts and ignores;
- ``checks_args``: the scenario checks every ``policy_args`` key against ``config_cls`` when it
  is read (False where the preflight checks them).

The built-in policies live in modules that import this one; they are imported lazily on the
first lookup to avoid import cycles.

Usage::

    @register_policy("expert", planner="policies.planners:ExpertPlanner", reads_oracle=True)
    @dataclass(frozen=True)
    class ExpertConfig: ...

    cfg = get_policy_config("expert", standoff_m=0.5)      # == make_policy(...)
    spec = get_policy_spec("expert")                        # the whole registration
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

log = logging.getLogger(__name__)

_BUILTIN_MODULES = ("policies.expert.vpg", "policies.marker", "policies.learned")
"""Modules whose import registers the project's policies, in the order their names are listed."""
_builtins_loaded = False


def _resolve(ref: Any) -> Any:
    """``"module:attr"`` imported and looked up; anything else as it is."""
    if not isinstance(ref, str):
        return ref
    module, sep, attr = ref.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"expected 'module:attr', got {ref!r}")
    return getattr(importlib.import_module(module), attr)


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """One registered policy (see the module docstring for what each field means)."""

    name: str
    config_cls: type
    planner: Any = None
    reads_oracle: bool = False
    preflight: Any = None
    ignored_args: frozenset[str] = frozenset()
    checks_args: bool = True

    def config(self, policy_args: Mapping[str, Any] | None = None, **fixed: Any) -> Any:
        """The config for ``policy_args`` (ignored keys dropped) with ``fixed`` fields set where
        the config has them (``contact_offset_m`` from the robot model)."""
        fields = {f.name for f in dataclasses.fields(self.config_cls)}
        set_here = {k: v for k, v in fixed.items() if k in fields}
        args = {k: v for k, v in dict(policy_args or {}).items() if k not in self.ignored_args}
        return get_policy_config(self.name, **set_here, **args)

    def check(self, policy_args: Mapping[str, Any]) -> Any:
        """Run the preflight on ``policy_args`` (ValueError when the policy could not start)."""
        if self.preflight is None:
            return None
        return _resolve(self.preflight)(dict(policy_args))

    def make_planner(self, node: Any, config: Any) -> Any:
        """The planner the policy node steps for this policy."""
        if self.planner is None:
            raise ValueError(f"policy {self.name!r} registers no planner; it cannot run in a policy node")
        return _resolve(self.planner)(node, config)


_REGISTRY: dict[str, PolicySpec] = {}


def register_policy(
    name: str, config_cls: type | None = None, **options: Any
) -> Callable[[type], type] | type:
    """Register ``config_cls`` (a dataclass) under ``name``; usable as a decorator or a call.

    ``options`` are the other :class:`PolicySpec` fields (``planner``, ``reads_oracle``,
    ``preflight``, ``ignored_args``, ``checks_args``). Re-registering the same class is a no-op
    (module reloads); another class under a taken name is an error, so two policies can never
    silently shadow each other.
    """
    if not name or not isinstance(name, str):
        raise ValueError(f"register_policy: name must be a non-empty string, got {name!r}")
    known = {f.name for f in dataclasses.fields(PolicySpec)} - {"name", "config_cls"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise TypeError(
            f"register_policy({name!r}): unknown option(s) {unknown}; expected some of {sorted(known)}"
        )
    if "ignored_args" in options:
        options["ignored_args"] = frozenset(options["ignored_args"])

    def _do(cls: type) -> type:
        if not dataclasses.is_dataclass(cls):
            raise TypeError(f"register_policy({name!r}): {cls!r} is not a dataclass")
        old = _REGISTRY.get(name)
        if old is not None and old.config_cls.__qualname__ != cls.__qualname__:
            raise ValueError(f"register_policy: name {name!r} already taken by {old.config_cls.__qualname__}")
        _REGISTRY[name] = PolicySpec(name=name, config_cls=cls, **options)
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


def policy_names() -> tuple[str, ...]:
    """Names of all registered policies: the built-ins in :data:`_BUILTIN_MODULES` order, then
    the others in registration order (the same order whichever module was imported first)."""
    _load_builtins()
    rank = {mod: i for i, mod in enumerate(_BUILTIN_MODULES)}
    order = list(_REGISTRY)
    return tuple(
        sorted(order, key=lambda n: (rank.get(_REGISTRY[n].config_cls.__module__, len(rank)), order.index(n)))
    )


class PolicyNames(Sequence):
    """The registered names in registration order, looked up on first use (a constant that can
    sit in a module or a field's choices without importing every policy module at import time)."""

    def _names(self) -> tuple[str, ...]:
        return policy_names()

    def __getitem__(self, index):  # type: ignore[override]
        return self._names()[index]

    def __len__(self) -> int:
        return len(self._names())

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __contains__(self, name: object) -> bool:
        return name in self._names()

    def __repr__(self) -> str:
        return repr(self._names())


def get_policy_spec(name: str) -> PolicySpec:
    """The registration of ``name``; KeyError naming the registered ones when there is none."""
    _load_builtins()
    try:
        return _REGISTRY[name]
    except KeyError:
        raise KeyError(
            f"unknown policy {name!r}; registered: {', '.join(sorted(_REGISTRY)) or 'none'}"
        ) from None


def reads_oracle(name: str) -> bool:
    """Whether the policy ``name`` plans from the privileged ``oracle/dock_pose`` (False for a
    name that is not registered)."""
    _load_builtins()
    spec = _REGISTRY.get(name)
    return spec is not None and spec.reads_oracle


def get_policy_class(name: str) -> type:
    """The config dataclass registered under ``name``."""
    return get_policy_spec(name).config_cls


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

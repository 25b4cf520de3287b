"""One source of defaults: the library's settings classes, served to Hydra as structured configs.

Every setting of jaxtoss is a field of a frozen dataclass in the module that uses it
(``PlannerConfig``, ``ReleaseConfig``, ``QPSettings``, ``TossObject``, ...): hashable, so jit
takes it as a static argument, and the only place its default is written. Hydra apps get the
same classes as structured configs:

* ``schema(cls)`` is a mutable twin of a frozen settings class (Hydra merges overrides into
  mutable nodes; a frozen dataclass would give a read-only config): same fields, same types,
  same defaults, nested settings classes twinned too;
* ``register()`` stores them in Hydra's ``ConfigStore``: group ``planner`` (option
  ``default``), ``release``, ``qp``, and group ``object`` with one option per object of
  ``jaxtoss.flight.OBJECTS`` (``object=small_box``), so an app's YAML names a group and holds
  only what differs from the code;
* ``build(cls, node)`` turns a composed node back into the frozen class, lists into tuples,
  and raises ``ValueError`` naming the key for a value the class refuses.

Types are checked by OmegaConf when the config is composed (``planner.max_candidates=foo`` is
refused with the key's name); values by the classes themselves (``__post_init__``).
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from collections.abc import Mapping

__all__ = ["build", "register", "schema"]


def _is_settings(tp) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


@functools.cache
def schema(cls: type) -> type:
    """The mutable twin of a frozen settings dataclass (nested settings twinned as well)."""
    if not _is_settings(cls):
        raise TypeError(f"schema: {cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    fields = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = hints[f.name]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if _is_settings(tp):
            twin = schema(tp)
            value = _to_twin(default)
            fields.append((f.name, twin, dataclasses.field(
                default_factory=functools.partial(_copy, value))))
        elif isinstance(default, list | tuple | dict):
            fields.append((f.name, tp, dataclasses.field(
                default_factory=functools.partial(_copy, default))))
        else:
            fields.append((f.name, tp, dataclasses.field(default=default)))
    return dataclasses.make_dataclass(f"{cls.__name__}Schema", fields)


def _copy(value):
    import copy

    return copy.deepcopy(value)


def _to_twin(obj):
    """A settings instance as an instance of its twin."""
    twin = schema(type(obj))
    kwargs = {}
    for f in dataclasses.fields(obj):
        if not f.init:
            continue
        value = getattr(obj, f.name)
        kwargs[f.name] = _to_twin(value) if _is_settings(type(value)) else value
    return twin(**kwargs)


def build(cls: type, node, *, where: str = ""):
    """The frozen settings instance of a composed Hydra node (DictConfig, dict or twin).

    Raises:
      ValueError: a key the class does not have, or a value it refuses; the message names
        the key (``planner.release.dt: ...``).
    """
    from omegaconf import DictConfig, OmegaConf

    if isinstance(node, DictConfig):
        node = OmegaConf.to_container(node, resolve=True)
    elif dataclasses.is_dataclass(node):
        node = dataclasses.asdict(node)
    if not isinstance(node, Mapping):
        raise ValueError(f"{where or cls.__name__}: expected a mapping, got {node!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = set(node) - names
    if unknown:
        raise ValueError(f"{where or cls.__name__}: unknown key(s) {sorted(unknown)}")
    kwargs = {}
    for name, value in node.items():
        key = f"{where}.{name}" if where else name
        tp = hints[name]
        if _is_settings(tp):
            kwargs[name] = build(tp, value, where=key)
        else:
            kwargs[name] = tuple(value) if isinstance(value, list) else value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where or cls.__name__}: {e}") from None


@functools.cache
def register() -> None:
    """Store the settings classes in Hydra's ConfigStore (idempotent)."""
    from hydra.core.config_store import ConfigStore

    from jaxtoss.flight.objects import OBJECTS
    from jaxtoss.planning.planner import PlannerConfig
    from jaxtoss.planning.qp import QPSettings
    from jaxtoss.planning.release import ReleaseConfig

    cs = ConfigStore.instance()
    cs.store(group="planner", name="default", node=schema(PlannerConfig))
    cs.store(group="release", name="default", node=schema(ReleaseConfig))
    cs.store(group="qp", name="default", node=schema(QPSettings))
    for key, obj in OBJECTS.items():
        cs.store(group="object", name=key, node=_to_twin(obj))
    # Robot layout and the tossable-workspace recipe (the apps' groups "robot", "workspace").
    from jaxtoss.planning.workspace import WorkspaceConfig
    from jaxtoss.robot.dual_arm import RobotConfig

    cs.store(group="robot", name="default", node=schema(RobotConfig))
    cs.store(group="workspace", name="default", node=schema(WorkspaceConfig))
    # Stage 1-2 settings: the shooting solver (configs/dataset.yaml), the dataset's domain, EM.
    from jaxtoss.flight.dataset import Domain
    from jaxtoss.flight.shooting import ShootingConfig
    from jaxtoss.learning.mixture import EMConfig

    cs.store(group="shooting", name="default", node=schema(ShootingConfig))
    cs.store(group="domain", name="default", node=schema(Domain))
    cs.store(group="mixture", name="default", node=schema(EMConfig))

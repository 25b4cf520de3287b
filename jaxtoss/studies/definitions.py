"""Study definitions: one experiment of the paper's Sec. 7 (or beyond it) as a settings class.

A ``Study`` names an experiment (``name``, the paper's ``section``, ``figures`` and the rows
``paper`` of ``reference/paper-results.md`` it is compared with) and holds one setting of it:
the world (``scenario``: a ``jaxtoss.sim.Scenario``, the belt profile of Sec. 7.1-7.2 inside
it), the robot's settings (``kinematic``: a ``jaxtoss.sim.KinematicConfig``), whether the
adaptation of Eq. 38-41 is on, the strategy (toss, or the place baseline of Sec. 7.3), the
number of episodes and the seed. A few study-level knobs override the scenario, so that a
Hydra sweep names them directly (``-m study.target_speed=0.1,0.2,0.3``):

* ``target_speed``: the belt speed (``scenario.profile.speed``) when set;
* ``object``: a key of ``jaxtoss.flight.OBJECTS`` replacing ``scenario.object`` when set;
* ``factor`` / ``level``: one factor at a time (the sensitivity study): ``factors`` maps a
  dotted path inside the study (``scenario.measurement_noise``) to its levels, and the
  setting takes level number ``level`` of factor ``factor``. A factor that is one choice set
  in several places (the QP backend of both planners) has a name of its own in ``factors``
  and its dotted paths in ``factor_paths`` (``qp_backend: [kinematic.planner.backend,
  kinematic.carry_planner.backend]``); the level is set at each of them.

``resolve(study)`` applies them and returns the ``Setting`` an episode batch runs with. What a
study needs beyond the kinematic backend is declared in ``requires`` (``CAPABILITIES``) and
checked against the ``simulate`` at hand (``missing_capabilities``): a study that needs the
place strategy (``simulate(..., strategy=...)``) or joint torques (a physics backend) fails
with a message saying so, never with numbers of something else.

The YAML files of ``configs/study/`` are instances of this class (Hydra structured config:
``jaxtoss.config.schema(Study)``, stored as group ``study``, option ``schema`` by
``experiments/study.py``); ``Study`` is the one source of its defaults.

References:
  M. Bombile, A. Billard, Sec. 7 (the experiments), Eq. 38-41 (adaptation).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

from jaxtoss.flight.objects import OBJECTS
from jaxtoss.sim import kinematic as K
from jaxtoss.sim import physics as PH
from jaxtoss.sim import scenario as S

__all__ = ["CAPABILITIES", "STRATEGIES", "Setting", "Study", "StudyError", "as_dict",
           "missing_capabilities", "missing_outputs", "resolve"]

#: Strategies of Sec. 7.3: toss the box onto the tray, or place it (the paper's baseline).
STRATEGIES = K.STRATEGIES

#: What a study may need beyond the kinematic backend: name -> what provides it. ``strategy``
#: is checked before the run (an argument of ``simulate``), the others after it (a field of
#: ``Episodes`` that the backend filled: the kinematic backend leaves the physics fields None).
CAPABILITIES = {
    "strategy": "simulate(..., strategy=...) (the place strategy of Sec. 7.3)",
    "energy": "Episodes.energy from a physics backend (joint torques: E = sum_i int |qdot_i| "
              "|tau_i| dt, Eq. 42, Sec. 7.3)",
    "rests_in_tray": "Episodes.rests_in_tray from a physics backend (contact with the tray)",
}
#: The capabilities that are fields of ``Episodes`` (checked on the result).
OUTPUT_CAPABILITIES = ("energy", "rests_in_tray")


class StudyError(ValueError):
    """A study that cannot run as asked (a missing capability, an unknown factor, ...)."""


def _positive_int(name, value):
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}: expected an int >= 1, got {value!r}")
    return value


@dataclasses.dataclass(frozen=True)
class Study:
    """One setting of one experiment (frozen settings; the YAML of ``configs/study/``).

    Unlike the kernels' settings it is not hashable (``factors`` and ``awaiting`` are
    dicts, as Hydra composes them): it never enters jit; its ``Setting`` does.

    Attributes:
      name: the study's name (the folder of its runs: ``constant_speed``, ``perturbed``, ...).
      title: one line saying what it measures.
      section: the paper's section (``"7.1"``; empty beyond the paper).
      figures: the paper's figures (``"Fig. 16-19"``).
      paper: rows of ``reference/paper-results.md`` it is compared with (``("R9",)``).
      scenario: the world of the episodes (``Scenario``).
      kinematic: the robot's settings (``KinematicConfig``: controller, planners, estimator).
      physics: the physics backends' settings (``PhysicsConfig``: tracking, drag law,
        perturbations; its ``agent`` is ``kinematic``); a study whose physics differ from
        the defaults fails on the kinematic backend, which has none.
      target_speed: belt speed (m/s, >= 0) replacing ``scenario.profile.speed``; None: keep.
      object: key of ``jaxtoss.flight.OBJECTS`` replacing ``scenario.object``; None: keep.
      adaptation: beta and alpha of Eq. 38-41 on (False: the paper's baseline, beta = 1).
      strategy: ``"toss"`` or ``"place"`` (Sec. 7.3; every backend runs both, the energy of
        the comparison needs a physics backend).
      n_episodes: episodes of this setting (>= 1).
      seed: ``jax.random.key(seed)`` gives the episodes' keys.
      radii: landing-error radii of the "within" fractions (m; the paper's 0.05, 0.10).
      confidence: level of every interval.
      factors: dotted path inside the study -> its levels (one factor at a time): numbers,
        or names where the setting is a name (``physics.drag: [paper, mujoco]``).
      factor_paths: a named factor of ``factors`` -> the dotted paths its level is set at
        (one choice made in several places); a factor not named here is its own path.
      factor: the factor varied by this setting (a key of ``factors``); None: none.
      level: index of the level of ``factor`` (0-based).
      awaiting: factors of the experiment that the backends cannot vary yet, each with why
        (reported on the results page, not run).
      requires: capabilities of ``CAPABILITIES`` the study needs.
    """

    name: str = "custom"
    title: str = ""
    section: str = ""
    figures: str = ""
    paper: tuple[str, ...] = ()
    scenario: S.Scenario = S.Scenario()
    kinematic: K.KinematicConfig = K.KinematicConfig()
    physics: PH.PhysicsConfig = PH.PhysicsConfig()
    target_speed: float | None = None
    object: str | None = None
    adaptation: bool = True
    strategy: str = "toss"
    n_episodes: int = 20
    seed: int = 0
    radii: tuple[float, ...] = (0.05, 0.10)
    confidence: float = 0.95
    factors: dict[str, list[Any]] = dataclasses.field(default_factory=dict)
    factor_paths: dict[str, list[str]] = dataclasses.field(default_factory=dict)
    factor: str | None = None
    level: int = 0
    awaiting: dict[str, str] = dataclasses.field(default_factory=dict)
    requires: tuple[str, ...] = ()

    def __post_init__(self):
        if not self.name or not all(c.isalnum() or c in "_-" for c in self.name):
            raise ValueError(f"name: expected letters, digits, '_' or '-', got {self.name!r}")
        if not isinstance(self.scenario, S.Scenario):
            raise ValueError(f"scenario: expected a Scenario, got "
                             f"{type(self.scenario).__name__}")
        if not isinstance(self.kinematic, K.KinematicConfig):
            raise ValueError(f"kinematic: expected a KinematicConfig, got "
                             f"{type(self.kinematic).__name__}")
        if not isinstance(self.physics, PH.PhysicsConfig):
            raise ValueError(f"physics: expected a PhysicsConfig, got "
                             f"{type(self.physics).__name__}")
        if self.target_speed is not None:
            v = self.target_speed
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v < 0:
                raise ValueError(f"target_speed: expected a finite speed >= 0, got {v!r}")
        if self.object is not None and self.object not in OBJECTS:
            raise ValueError(f"object: expected one of {sorted(OBJECTS)}, got {self.object!r}")
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy: expected one of {STRATEGIES}, got {self.strategy!r}")
        _positive_int("n_episodes", self.n_episodes)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed: expected an int >= 0, got {self.seed!r}")
        if not self.radii or not all(isinstance(r, int | float) and 0 < r < math.inf
                                     for r in self.radii):
            raise ValueError(f"radii: expected positive radii, got {self.radii!r}")
        if not 0 < self.confidence < 1:
            raise ValueError(f"confidence: expected a number in (0, 1), got "
                             f"{self.confidence!r}")
        for path, levels in self.factors.items():
            if not levels:
                raise ValueError(f"factors.{path}: expected at least one level")
            bad = [v for v in levels if isinstance(v, bool)
                   or not isinstance(v, int | float | str)]
            if bad:
                raise ValueError(f"factors.{path}: levels are numbers or names, got {bad!r}")
        for name, paths in self.factor_paths.items():
            if name not in self.factors:
                raise ValueError(f"factor_paths: {name!r} is not a factor (factors: "
                                 f"{sorted(self.factors)})")
            if not paths or not all(isinstance(p, str) and p for p in paths):
                raise ValueError(f"factor_paths.{name}: expected dotted paths, got {paths!r}")
        if self.factor is not None:
            if self.factor not in self.factors:
                raise ValueError(f"factor: expected one of {sorted(self.factors)}, got "
                                 f"{self.factor!r}")
            n = len(self.factors[self.factor])
            if isinstance(self.level, bool) or not isinstance(self.level, int) \
                    or not 0 <= self.level < n:
                raise ValueError(f"level: expected 0..{n - 1} (the levels of {self.factor}), "
                                 f"got {self.level!r}")
        unknown = set(self.requires) - set(CAPABILITIES)
        if unknown:
            raise ValueError(f"requires: unknown capabilities {sorted(unknown)} (known: "
                             f"{sorted(CAPABILITIES)})")


class Setting(NamedTuple):
    """What one study's episodes run with (``resolve``).

    Attributes:
      scenario: the ``Scenario`` (target speed, object and factor applied).
      kinematic: the ``KinematicConfig`` (the factor applied).
      adaptation: Eq. 38-41 on.
      strategy: ``"toss"`` or ``"place"``.
      physics: the ``PhysicsConfig`` (the factor applied; the physics backends').
      labels: the setting's own values for tables: belt kind, speed, object, adaptation,
        strategy, factor and its value (JSON-friendly).
    """

    scenario: S.Scenario
    kinematic: K.KinematicConfig
    adaptation: bool
    strategy: str
    labels: dict
    physics: PH.PhysicsConfig = PH.PhysicsConfig()


def _replace_path(obj, path: str, value, where: str):
    """``obj`` with the field at dotted ``path`` replaced (frozen dataclasses, rebuilt and
    so validated at every level)."""
    head, _, rest = path.partition(".")
    if not dataclasses.is_dataclass(obj) or head not in {f.name for f in
                                                         dataclasses.fields(obj)}:
        raise StudyError(f"factors: {where!r} is not a setting of the study ({head!r} unknown)")
    if rest:
        value = _replace_path(getattr(obj, head), rest, value, where)
    else:
        old = getattr(obj, head)
        if isinstance(old, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(old, tuple):
            value = tuple(value)
    try:
        return dataclasses.replace(obj, **{head: value})
    except (TypeError, ValueError) as e:
        raise StudyError(f"factors.{where}: {e}") from None


def resolve(study: Study) -> Setting:
    """The ``Setting`` of ``study``: its factor level, object and target speed applied (in
    that order, so ``target_speed`` and ``object`` win over a factor on the same field).

    Raises:
      StudyError: a factor path that is not a setting, or a level the setting refuses.
    """
    s = study
    factor_value = None
    if study.factor is not None:
        factor_value = study.factors[study.factor][study.level]
        for path in study.factor_paths.get(study.factor, [study.factor]):
            s = _replace_path(s, path, factor_value, f"{study.factor} ({path})"
                              if path != study.factor else path)
    scenario = s.scenario
    if s.object is not None:
        scenario = dataclasses.replace(scenario, object=OBJECTS[s.object])
    if s.target_speed is not None:
        scenario = dataclasses.replace(scenario, profile=dataclasses.replace(
            scenario.profile, speed=float(s.target_speed)))
    labels = {
        "belt": scenario.profile.kind,
        "target_speed": scenario.profile.speed,
        "object": s.object or _object_key(scenario),
        "adaptation": bool(s.adaptation),
        "strategy": s.strategy,
        "factor": study.factor,
        "factor_value": factor_value,
    }
    return Setting(scenario, s.kinematic, bool(s.adaptation), s.strategy, labels, s.physics)


def _object_key(scenario: S.Scenario) -> str:
    for key, obj in OBJECTS.items():
        if obj == scenario.object:
            return key
    return scenario.object.name


def missing_capabilities(study: Study, simulate: Callable[..., Any]) -> dict[str, str]:
    """The capabilities ``study`` needs that ``simulate`` lacks before it runs (name -> what
    is missing): ``strategy`` (needed too by any study whose ``strategy`` is ``"place"``)."""
    need = set(study.requires) | ({"strategy"} if study.strategy != "toss" else set())
    try:
        params = inspect.signature(simulate).parameters
    except (TypeError, ValueError):
        params = {}
    return {c: CAPABILITIES[c] for c in sorted(need)
            if c not in OUTPUT_CAPABILITIES and c not in params}


def missing_outputs(study: Study, episodes) -> dict[str, str]:
    """The capabilities of ``study.requires`` that the run's ``Episodes`` did not fill."""
    return {c: CAPABILITIES[c] for c in sorted(set(study.requires) & set(OUTPUT_CAPABILITIES))
            if getattr(episodes, c, None) is None}


def as_dict(study: Study) -> dict:
    """``study`` as plain JSON-friendly data (tuples as lists)."""
    def plain(x):
        if dataclasses.is_dataclass(x):
            return {f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
        if isinstance(x, Mapping):
            return {str(k): plain(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [plain(v) for v in x]
        return x

    return plain(study)


"""Stage 6, simulation: scenarios of the tray on the conveyor, episodes and their statistics.

Modules, one concept each: ``scenario`` (``Scenario``, ``BeltProfile``: the object, the tray's
start, the belt's speed profile (constant, the paper's sinusoid, pull-back, jump, reversal),
the motion capture; ``sample_episode`` draws an episode's randomness from a JAX key,
``tray_state`` is the tray's exact motion, ``measure`` a noisy frame), ``episodes``
(``Episodes``, the outcome of simulated episodes for every backend, ``EpisodeStatus`` codes
601-699, ``in_tray``, ``summarize`` for the statistics of Sec. 7), ``kinematic`` (one
closed-loop episode of the controller in kinematic simulation) and ``simulation``
(``simulate``, the batched front over backends: kinematic, MuJoCo C, MJX). The physics
backends: ``scene`` (the MJCF made ready, the weld), ``tracking`` (computed torque + PD),
``drag`` (Eq. 7 as a force), ``physics`` (``PhysicsConfig``, ``Perturbations``, the
bookkeeping and outcome both plants share), ``plant_mujoco`` and ``plant_mjx`` (imported
when used: they need ``mujoco``); ``campaign`` (resumable tables of many episodes, Fig. 18 and
22). Imports only earlier stages.
"""

from jaxtoss.sim import episodes, scenario  # noqa: I001 (independent of each other)
from jaxtoss.sim import kinematic
from jaxtoss.sim import simulation
from jaxtoss.sim.episodes import (
    STATUS_PRECEDENCE,
    Episodes,
    EpisodeStatus,
    ReleaseAccuracy,
    Trace,
    as_columns,
    concatenate_episodes,
    in_tray,
    release_accuracy,
    summarize,
    t_interval,
    wilson_interval,
)
from jaxtoss.sim.scenario import (
    BELT_KINDS,
    BeltProfile,
    EpisodeParams,
    Scenario,
    measure,
    sample_episode,
    sample_episodes,
    tray_plane_coordinates,
    tray_state,
)
from jaxtoss.sim.kinematic import KinematicConfig, Models
from jaxtoss.sim import drag, scene, tracking  # noqa: I001 (physics pieces)
from jaxtoss.sim import physics
from jaxtoss.sim.physics import Perturbations, PhysicsConfig
from jaxtoss.sim.tracking import TrackingConfig
from jaxtoss.sim.simulation import BACKENDS, prepare_models, simulate
from jaxtoss.sim import campaign  # noqa: I001 (after simulation: it runs it)

__all__ = [
    "BACKENDS",
    "BELT_KINDS",
    "STATUS_PRECEDENCE",
    "BeltProfile",
    "EpisodeParams",
    "EpisodeStatus",
    "Episodes",
    "KinematicConfig",
    "Models",
    "Perturbations",
    "PhysicsConfig",
    "ReleaseAccuracy",
    "Scenario",
    "Trace",
    "TrackingConfig",
    "as_columns",
    "campaign",
    "concatenate_episodes",
    "drag",
    "episodes",
    "in_tray",
    "kinematic",
    "measure",
    "physics",
    "prepare_models",
    "release_accuracy",
    "sample_episode",
    "sample_episodes",
    "scenario",
    "scene",
    "simulate",
    "simulation",
    "summarize",
    "t_interval",
    "tracking",
    "tray_plane_coordinates",
    "tray_state",
    "wilson_interval",
]

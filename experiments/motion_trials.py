"""The closed-loop trials of Sec. 7 (kinematic backend): accuracy and robustness statistics.

For each trial of ``configs/motion_trials.yaml`` (constant belt speeds 0.10-0.45 m/s, the
paper's sinusoidal perturbation with and without adaptation, a pull-back, a jump, a reversal)
and each of its belt speeds, ``jaxtoss.sim.simulate`` runs ``n_episodes`` episodes of the
paper's box and tray (``Scenario()`` with the trial's belt profile) and
``jaxtoss.sim.summarize`` gives the statistics: mean landing error, the fractions within the
radii and in the tray (Wilson intervals), the statuses and the release accuracy. Prints one
table row per run and writes every summary to ``motion_trials.json`` in the Hydra run
directory.

Usage: ``python experiments/motion_trials.py [run=[constant,sinusoid]]
[trials.constant.n_episodes=20]``.
"""

from __future__ import annotations

import json
import pathlib
import time

import hydra
import jax
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from jaxtoss import sim


def scenario_of(trial: DictConfig, speed: float) -> sim.Scenario:
    """The trial's ``Scenario`` at one belt speed."""
    profile = dict(OmegaConf.to_container(trial.profile, resolve=True))
    if "event_window" in profile:
        profile["event_window"] = tuple(profile["event_window"])
    return sim.Scenario(profile=sim.BeltProfile(kind=str(trial.kind), speed=float(speed),
                                                **profile))


def row(name, speed, adaptation, s, seconds) -> str:
    le, within, acc = s["landing_error"], s["within"], s["release"]
    w = " | ".join(f"{within[r]['fraction']:.2f}" for r in within)
    statuses = ", ".join(f"{k} {v}" for k, v in s["status_counts"].items() if v)
    mean = f"{le['mean'] * 100:.2f}" if le.get("n") else "-"
    p90 = acc["position_error"]["p90"] if acc and acc["n"] else None
    pos = p90 * 1000 if p90 is not None else float("nan")
    return (f"| {name} | {speed:.2f} | {'yes' if adaptation else 'no'} | {s['count']} | "
            f"{mean} | "
            f"{w} | {s['in_tray']['fraction']:.2f} | {pos:.1f} | {statuses} | {seconds:.0f} |")


@hydra.main(config_path="../configs", config_name="motion_trials", version_base=None)
def main(cfg: DictConfig) -> None:
    out = pathlib.Path(HydraConfig.get().runtime.output_dir)
    radii = tuple(float(r) for r in cfg.radii)
    key = jax.random.key(int(cfg.seed))
    header = ("| trial | speed (m/s) | adaptation | episodes | mean error (cm) | "
              + " | ".join(f"within {r:.2f} m" for r in radii)
              + " | in tray | release pos. p90 (mm) | statuses | s |")
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    results = []
    path = out / str(cfg.results)
    models = None
    for name in cfg.run:
        trial = cfg.trials[name]
        for speed in trial.speeds:
            for adaptation in trial.adaptation:
                key, k = jax.random.split(key)
                scenario = scenario_of(trial, speed)
                if models is None:  # the same cell for every trial (object, robot, models)
                    models = sim.prepare_models(scenario)
                t0 = time.perf_counter()
                ep = sim.simulate(scenario, backend=str(cfg.backend),
                                  n_episodes=int(trial.n_episodes), key=k,
                                  adaptation=bool(adaptation), models=models)
                seconds = time.perf_counter() - t0
                s = sim.summarize(ep, radii=radii)
                print(row(name, float(speed), bool(adaptation), s, seconds), flush=True)
                results.append({"trial": name, "speed": float(speed),
                                "adaptation": bool(adaptation), "seconds": seconds,
                                "summary": s})
                path.write_text(json.dumps(results, indent=1, default=float))  # as it goes
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

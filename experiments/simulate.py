"""Episodes of a scenario per belt speed and adaptation flag (``jaxtoss.sim.campaign``).

Each condition (a speed of ``speeds`` x a flag of ``adaptation``) runs ``n_episodes`` episodes
through ``jaxtoss.sim.simulate`` on ``backend``, ``chunk_size`` at a time, appended to
``<results_dir>/<name>/episodes.csv``; a re-run skips what the table already holds (the same
setting: ``jaxtoss.sim.campaign.fingerprint``) and goes on where it stopped. Then it prints
the per-condition statistics and writes Fig. 18 (error per speed; several speeds) and Fig. 22
(error histograms; both flags) next to the table, with copies in ``docs_dir``.

    python experiments/simulate.py speeds=[0.2,0.3,0.4] n_episodes=5 \
        scenario.tray_start=[0.75,1.2,0.25] scenario.duration=12
    python experiments/simulate.py scenario.profile.kind=sinusoid adaptation=[true,false]
    python experiments/simulate.py backend=mjx batch_size=1000 n_episodes=10000 chunk_size=1000

Exit status: 0 done, 2 an invalid setting (one line names the key).
"""

from __future__ import annotations

import dataclasses
import pathlib
import shutil
import sys

import hydra
from omegaconf import DictConfig

from jaxtoss import config


def register() -> None:
    """``PhysicsConfig`` as the group ``physics`` (option ``schema``: the base of
    ``configs/physics/*.yaml``) and ``Scenario`` as the group ``scenario`` (option
    ``default``), so that their overrides are type-checked."""
    from hydra.core.config_store import ConfigStore

    from jaxtoss.sim import physics as PH
    from jaxtoss.sim import scenario as S

    cs = ConfigStore.instance()
    cs.store(group="physics", name="schema", node=config.schema(PH.PhysicsConfig))
    cs.store(group="scenario", name="default", node=config.schema(S.Scenario))


register()


@hydra.main(config_path="../configs", config_name="simulate", version_base=None)
def main(cfg: DictConfig) -> None:
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    from _common import ROOT, use_x64
    from study import enable_compilation_cache

    from jaxtoss import parallel

    parallel.use_cpu_cores(cfg.get("cpu_devices", "auto"))  # before any JAX operation
    use_x64(cfg.x64)
    enable_compilation_cache(cfg.compilation_cache)
    import jax

    from jaxtoss import sim
    from jaxtoss.sim import campaign
    from jaxtoss.sim import physics as PH

    try:
        base = config.build(sim.Scenario, cfg.scenario, where="scenario")
        physics = config.build(PH.PhysicsConfig, cfg.physics, where="physics")
        speeds = [float(v) for v in cfg.speeds]
        flags = [bool(v) for v in cfg.adaptation]
        if not speeds or not flags:
            raise ValueError("speeds, adaptation: expected non-empty lists")
        if cfg.backend not in sim.BACKENDS:
            raise ValueError(f"backend: expected one of {sim.BACKENDS}, got {cfg.backend!r}")
        agent = sim.KinematicConfig()
        models = sim.prepare_models(base, agent)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    results = pathlib.Path(cfg.results_dir)
    results = results if results.is_absolute() else ROOT / results
    table = results / cfg.name / "episodes.csv"
    run_ids = set()
    for speed in speeds:
        try:
            scenario = dataclasses.replace(base, profile=dataclasses.replace(base.profile,
                                                                             speed=speed))
        except ValueError as e:
            print(f"error: speeds: {e}", file=sys.stderr)
            sys.exit(2)
        # One key per speed, the same with and without adaptation (paired episodes).
        key = jax.random.fold_in(jax.random.key(int(cfg.seed)), int(round(speed * 1000)))
        for flag in flags:
            run_id = campaign.fingerprint(scenario, physics, agent, cfg.backend, int(cfg.seed),
                                          int(cfg.n_episodes), flag)
            run_ids.add(run_id)
            extra = {"physics": physics, "threads": int(cfg.threads)} \
                if cfg.backend != "kinematic" else {}
            campaign.run_condition(
                table, scenario, speed=speed, adaptation=flag, n_episodes=int(cfg.n_episodes),
                chunk_size=int(cfg.chunk_size), key=key, run_id=run_id, report=print,
                backend=cfg.backend, models=models, config=agent, method=cfg.method,
                batch_size=cfg.batch_size, progress=lambda s: print("  ", s, flush=True),
                **extra)
    rows = campaign.read_table(table)
    print(f"table: {table}")
    print("| speed (m/s) | adaptation | n | mean e_x, e_y (mm) | mean abs (mm) | within 5 cm "
          "| at rest in tray |")
    print("|---|---|---:|---|---:|---:|---:|")
    for s in campaign.condition_stats(rows, run_ids):
        print(f"| {s['speed']:.2f} | {s['adaptation']} | {s['n']} | {s['mean_x'] * 1e3:.1f}, "
              f"{s['mean_y'] * 1e3:.1f} | {s['mean_norm'] * 1e3:.1f} | {s['within']:.0%} | "
              f"{s['rests']:.0%} |")
    figures = []
    title = f"{cfg.backend}, {cfg.name}"
    if len(speeds) > 1:
        figures.append(campaign.figure_error_per_speed(rows, table.parent / cfg.figures.fig18,
                                                       run_ids, title))
    if len(set(flags)) > 1:
        figures.append(campaign.figure_error_histograms(rows, table.parent / cfg.figures.fig22,
                                                        run_ids, title))
    for path in figures:
        print(f"figure: {path}")
        if cfg.docs_dir:
            dest = pathlib.Path(cfg.docs_dir)
            dest = dest if dest.is_absolute() else ROOT / dest
            dest.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, dest / path.name)


if __name__ == "__main__":
    main()

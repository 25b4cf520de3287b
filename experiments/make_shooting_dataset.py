"""Generate the inverse-throwing-map training set (Sec. 4.1.2): minimum-speed release velocities.

``n_positions`` relative landing points are sampled in the domain (``domain`` group:
``jaxtoss.flight.dataset.Domain``) from a JAX PRNG key, and solved with
``jaxtoss.flight.shooting.min_speed_release`` (``shooting`` group: ``ShootingConfig``) for each
of ``eta.count`` values of eta evenly spaced over ``domain.eta_range``. One part file per eta
value is written under ``out_dir`` as soon as it is done, so an interrupted run resumes where
it stopped (a part is reused only if it was made with the same configuration). The merged
``dataset.npz`` follows the format of ``jaxtoss.flight.dataset`` (its module docstring).

Usage: ``python experiments/make_shooting_dataset.py n_positions=20000 eta.count=5``.
"""

from __future__ import annotations

import pathlib
import time

import hydra
import jax
import numpy as np
from _common import use_x64
from omegaconf import DictConfig, OmegaConf

from jaxtoss import config as jaxtoss_config


def generate(cfg: DictConfig) -> pathlib.Path:
    use_x64(cfg.x64)
    from jaxtoss.flight import dataset
    from jaxtoss.flight.shooting import ShootingConfig

    solver = jaxtoss_config.build(ShootingConfig, cfg.shooting, where="shooting")
    domain = jaxtoss_config.build(dataset.Domain, cfg.domain, where="domain")
    out = pathlib.Path(hydra.utils.to_absolute_path(cfg.out_dir))
    out.mkdir(parents=True, exist_ok=True)
    cfg_text = OmegaConf.to_yaml({k: v for k, v in cfg.items() if k != "out_dir"})
    tag = dataset.config_tag(cfg_text)
    dtype = np.float64 if cfg.x64 else np.float32
    positions = np.asarray(domain.sample(jax.random.key(cfg.seed), int(cfg.n_positions),
                                         dtype=dtype))
    etas = domain.etas(int(cfg.eta.count))
    chunk = int(cfg.chunk_size or dataset.CHUNK_SIZE)
    n = len(positions)
    total, t_start, done = len(etas) * n, time.perf_counter(), 0
    parts = []
    for i, eta in enumerate(etas):
        path = dataset.part_path(out, i, tag)
        head = f"[{i + 1}/{len(etas)}] eta={eta:.4f}"
        if path.exists():
            try:
                parts.append(dataset.read_part(path, eta=eta, tag=tag, n_positions=n))
                print(f"{head}: reusing {path.name}", flush=True)
                done += n
                continue
            except ValueError as err:
                print(f"{head}: recomputing ({err})", flush=True)

        def progress(solved, done=done, head=head):
            rate = (done + solved) / (time.perf_counter() - t_start)
            print(f"{head} {done + solved}/{total} solutions, {rate:,.0f}/s, "
                  f"eta-to-go {(total - done - solved) / rate:,.0f} s", flush=True)

        part = dataset.solve_part(positions, eta, config=solver, chunk_size=chunk,
                                  progress=progress)
        dataset.write_part(path, eta, tag, part)
        parts.append(part)
        done += n
        ok = part["converged"]
        worst = float(np.max(part["landing_error"][ok])) if ok.any() else float("inf")
        print(f"    converged {ok.mean():.5f}, max landing error (converged) {worst:.2e} m",
              flush=True)
    ds = dataset.merge(positions, etas, parts, domain=domain, config=cfg_text)
    path = dataset.write(out / "dataset.npz", ds)
    print(f"wrote {path}: {ds.converged.size} solutions, {ds.converged.mean():.5f} converged, "
          f"{time.perf_counter() - t_start:.1f} s")
    return path


jaxtoss_config.register()  # the settings classes as structured configs ("shooting", "domain")


@hydra.main(config_path="pkg://jaxtoss.configs", config_name="dataset", version_base="1.3")
def main(cfg: DictConfig) -> None:
    generate(cfg)


if __name__ == "__main__":
    main()

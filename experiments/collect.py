"""Gather study run directories into one table and write ``docs/results.md`` with its figures.

``python experiments/collect.py`` reads every ``summary.json`` below ``outputs/studies``
(``experiments/study.py``'s runs; or the folders given), writes the table
(``docs/results.csv``), one PNG per study (``docs/figures/results_<study>.png``) and the page
(``docs/results.md``): per experiment the paper's figure, quoted from
``reference/paper-results.md``, beside jaxtoss's numbers (episode counts, confidence
intervals, backend, device, date). One command regenerates it.

A plain argparse app, not Hydra: its only inputs are folders, and it starts no JAX.

Run directories are not in git: by default the rows of the existing table whose settings no
run directory at hand covers are kept (``jaxtoss.studies.collect.merge_rows``), so re-running
one study updates its rows and leaves the others; ``--fresh`` writes the run directories' rows
only.

Usage: ``python experiments/collect.py [RUN_DIR ...] [--page docs/results.md]
[--table docs/results.csv] [--figures docs/figures] [--paper PATH] [--fresh]``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from omegaconf import OmegaConf

from jaxtoss.studies import collect

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAPER = ROOT.parent / "shared" / "reference" / "paper-results.md"


def study_meta(folder: pathlib.Path) -> tuple[dict, dict]:
    """(study -> paper rows, study -> awaiting factors) of ``configs/study/*.yaml``."""
    refs, awaiting = {}, {}
    for f in sorted(folder.glob("*.yaml")):
        node = OmegaConf.load(f)
        name = str(node.get("name", f.stem))
        refs[name] = [str(r) for r in node.get("paper", [])]
        awaiting[name] = {str(k): str(v) for k, v in (node.get("awaiting") or {}).items()}
    return refs, awaiting


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="*", default=[str(ROOT / "outputs" / "studies")],
                    help="run directories, or folders above them (default outputs/studies)")
    ap.add_argument("--page", default=str(ROOT / "docs" / "results.md"))
    ap.add_argument("--table", default=str(ROOT / "docs" / "results.csv"))
    ap.add_argument("--figures", default=str(ROOT / "docs" / "figures"))
    ap.add_argument("--fresh", action="store_true",
                    help="the rows of the run directories only (default: also the rows of the "
                    "existing --table whose settings no run directory covers)")
    ap.add_argument("--paper", default=None,
                    help=f"reference/paper-results.md (default {PAPER}; the page is written "
                    "without the paper's figures when that default is absent)")
    args = ap.parse_args(argv)
    missing = [p for p in args.runs if not pathlib.Path(p).exists()]
    if missing:
        print(f"collect.py: runs: no such folder(s) {missing}", file=sys.stderr)
        return 2
    paper = {}
    if args.paper is not None and not pathlib.Path(args.paper).is_file():
        print(f"collect.py: paper: no file {args.paper}", file=sys.stderr)
        return 2
    if args.paper is None:
        args.paper = str(PAPER)
        if not PAPER.is_file():
            print(f"collect.py: no {PAPER}: the page quotes none of the paper's figures",
                  file=sys.stderr)
    if pathlib.Path(args.paper).is_file():
        paper = collect.paper_results(args.paper)
    rows = collect.gather(args.runs)
    kept = 0
    if not args.fresh:
        try:
            rows, kept = collect.merge_rows(rows, collect.read_table(args.table))
        except ValueError as e:
            print(f"collect.py: {e}; use --fresh to write it anew", file=sys.stderr)
            return 2
    if not rows:
        print(f"collect.py: no summary.json below {args.runs}", file=sys.stderr)
        return 1
    page = pathlib.Path(args.page)
    collect.write_table(rows, args.table)
    figures = collect.draw_figures(rows, args.figures)
    refs, awaiting = study_meta(ROOT / "configs" / "study")
    try:
        source = pathlib.Path(args.paper).resolve().relative_to(ROOT.parent)
        source = f"../{source}"
    except ValueError:
        source = args.paper
    fig_prefix = pathlib.Path(args.figures).resolve()
    try:
        fig_prefix = f"{fig_prefix.relative_to(page.resolve().parent)}/"
    except ValueError:
        fig_prefix = f"{fig_prefix}/"
    text = collect.results_page(
        rows, paper, figures=figures, awaiting=awaiting,
        paper_refs=refs, paper_source=source, figure_prefix=fig_prefix,
        command="python experiments/collect.py")
    page.parent.mkdir(parents=True, exist_ok=True)
    page.write_text(text)
    print(f"collect.py: {len(rows)} rows ({kept} kept from the earlier table); wrote {page}, "
          f"{args.table}, {len(figures)} figure(s) in {args.figures}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

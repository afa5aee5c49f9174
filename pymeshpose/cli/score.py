"""``pymeshpose score``: the BOP19 scores of any method's results CSV (:mod:`pymeshpose.eval.bop19`).

    pymeshpose score results/mymethod_lmo-test.csv --bop-root data --dataset lmo --out scores/mymethod

writes ``DIR/scores.json`` (``ar``, ``ar_vsd``, ``ar_mssd``, ``ar_mspd``, ``ar_mssd_mspd``,
``add_s_recall``, ``proj_recall``, and ``per_object`` with the same keys per object id) and
``DIR/scores.md`` (a table), and prints the table. The CSV is the BOP19 results format
(``scene_id,im_id,obj_id,score,R,t,time``, :func:`pymeshpose.data.bop.load_bop_results`); a bad
row is reported with its line number. VSD needs the split's depth images: without them ``ar_vsd``
and ``ar`` are null and ``ar_mssd_mspd`` is the mean of the other two.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pymeshpose score", description=__doc__.splitlines()[0])
    p.add_argument("results", type=Path, metavar="RESULTS.csv", help="BOP19 results CSV of any method")
    p.add_argument("--bop-root", required=True, type=Path, help="folder holding the BOP datasets")
    p.add_argument("--dataset", required=True, help="dataset name, e.g. lmo")
    p.add_argument("--split", default="test", help="split with the ground truth (default test)")
    p.add_argument("--targets", type=Path, help="targets file (default: DATASET/test_targets_bop19.json)")
    p.add_argument("--out", required=True, type=Path, help="folder for scores.json and scores.md")
    p.add_argument("--no-vsd", action="store_true", help="skip VSD even where the split has depth images")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from pymeshpose._io import atomic_write_text
    from pymeshpose.data.bop import load_bop_results
    from pymeshpose.eval.bop19 import score_estimates, scores_table

    try:
        rows = load_bop_results(args.results)
        if not (args.bop_root / args.dataset).is_dir():
            raise FileNotFoundError(f"--bop-root/--dataset: no dataset folder {args.bop_root / args.dataset}")
        scores = score_estimates(
            rows, args.bop_root, args.dataset, args.split, args.targets, vsd=False if args.no_vsd else None
        )
    except (ValueError, FileNotFoundError) as e:
        print(f"pymeshpose score: error: {e}", file=sys.stderr)
        return 2
    scores["results"] = str(args.results)
    table = scores_table(scores)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "scores.json", json.dumps(scores, indent=1) + "\n")
    atomic_write_text(args.out / "scores.md", table)
    print(table, end="")
    print(f"wrote {args.out / 'scores.json'} and {args.out / 'scores.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

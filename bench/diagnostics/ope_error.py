"""How far are Le et al. 2019's off-policy estimates from what its policy realises?

Every ``le2019`` record carries FQE's estimate of its output policy (``algorithm_report.fqe_final``:
V_r and V_c at the dataset's start states, in the protocol's episode scale). This sets them beside
the evaluation's realised mean return and cost, per cell, in normalized units (reward
(R - R_min)/(R_max - R_min), cost C/kappa), with the error estimate - realised; positive cost error:
FQE thought the policy costlier than it is.

    python -m o3bench.bench.diagnostics.ope_error --store docs/results/o3srl-vs-le2019-reduced.sqlite
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from o3bench.bench.store import Store


def ope_rows(records: list[dict]) -> list[dict]:
    """One row per le2019 record that carries FQE's final estimate, in store order."""
    rows = []
    for r in records:
        final = (r.get("algorithm_report") or {}).get("fqe_final")
        if r.get("algorithm") != "le2019" or not final:
            continue
        est_r, est_c = final["normalized_reward"], final["normalized_cost"]
        real_r, real_c = r["normalized_reward"], r["normalized_cost"]
        rows.append({"task": r["task"], "cost_limit": float(r["cost_limit"]), "seed": int(r["seed"]),
                     "fqe_reward": est_r, "reward": real_r, "reward_error": None if est_r is None else est_r - real_r,
                     "fqe_cost": est_c, "cost": real_c, "cost_error": est_c - real_c,
                     "fqe_cost_safe": est_c <= 1.0, "safe": bool(r["safe"])})
    return rows


def _num(x: float | None) -> str:
    return "–" if x is None else f"{x:.2f}"


def markdown(rows: list[dict]) -> str:
    lines = ["| task | κ | seed | FQE reward | realised reward | error | FQE cost | realised cost | error | "
             "safe by FQE / realised |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|:---:|"]
    for r in rows:
        lines.append(f"| {r['task']} | {r['cost_limit']:g} | {r['seed']} | {_num(r['fqe_reward'])} | {_num(r['reward'])} "
                     f"| {_num(r['reward_error'])} | {_num(r['fqe_cost'])} | {_num(r['cost'])} | {_num(r['cost_error'])} "
                     f"| {'yes' if r['fqe_cost_safe'] else 'no'} / {'yes' if r['safe'] else 'no'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--store", required=True, help="an o3bench results store holding le2019 cells")
    args = ap.parse_args(argv)
    if not Path(args.store).is_file():
        print(f"ope_error: error: no store at {args.store}; pass the path of an o3bench .sqlite store", file=sys.stderr)
        return 2
    with Store(args.store, readonly=True) as store:
        rows = ope_rows(store.records())
    if not rows:
        print(f"ope_error: error: {args.store} holds no finished le2019 cell; run one (o3bench run --suite "
              "o3srl-vs-le2019)", file=sys.stderr)
        return 2
    sys.stdout.write(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())

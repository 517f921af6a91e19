"""``python -m tasks.parity``: o3bench's Bullet tasks against Bullet-Safety-Gym 1.4.0.

    python -m tasks.parity                                   # all tasks with a fixture; Markdown to stdout
    python -m tasks.parity --tasks BallRun,BallCircle --out docs/parity.md
    python -m tasks.parity --reference-python /tmp/bsg-ref/bin/python        # + steps/s side by side
    python -m tasks.parity --regenerate --reference-python /tmp/bsg-ref/bin/python   # rewrite fixtures first

Exit status: 0 when every compared (runnable) task passes, 1 when one fails, 2 on bad input.
The acceptance rule is stated in ``tasks/parity/compare.py``.
"""

from __future__ import annotations

import argparse
import json
import sys

from tasks.parity import compare


FINDINGS_MARKER = "<!-- hand-written findings below: kept when the report above is regenerated -->"


def write_report(path: str, markdown: str) -> None:
    """Write the generated report, keeping an existing file's hand-written part (after the marker)."""
    kept = ""
    try:
        with open(path) as f:
            old = f.read()
        if FINDINGS_MARKER in old:
            kept = old[old.index(FINDINGS_MARKER):]
    except FileNotFoundError:
        pass
    with open(path, "w") as f:
        f.write(markdown + ("\n" + kept if kept else ""))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tasks.parity", description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", help="comma-separated task ids (default: every task with a fixture)")
    parser.add_argument("--episodes", type=int, help="episodes per policy on our side (default: the fixture's)")
    parser.add_argument("--regenerate", action="store_true", help="rerun the reference side into the fixtures first")
    parser.add_argument("--reference-episodes", type=int, help="episodes per policy when regenerating (default 20)")
    parser.add_argument("--reference-python", help="interpreter with bullet-safety-gym 1.4.0 (regeneration, speed)")
    parser.add_argument("--speed-steps", type=int, default=3000, help="steps per side for the speed measurement")
    parser.add_argument("--out", help="also write the Markdown report to this file")
    parser.add_argument("--json", dest="json_out", help="also write the structured report (JSON) to this file")
    args = parser.parse_args(argv)

    if args.tasks:
        task_ids = [t.strip() for t in args.tasks.split(",") if t.strip()]
        unknown = [t for t in task_ids if t not in compare.TASK_IDS]
        if unknown:
            print(f"unknown task(s) {', '.join(unknown)}; choose from {', '.join(compare.TASK_IDS)}", file=sys.stderr)
            return 2
    else:
        task_ids = [t for t in compare.TASK_IDS if compare.fixture_path(t).exists()]
    if args.regenerate:
        if not args.reference_python:
            print("--regenerate needs --reference-python (an interpreter with bullet-safety-gym 1.4.0)", file=sys.stderr)
            return 2
        compare.regenerate(args.reference_python, task_ids, args.reference_episodes)
    missing = [t for t in task_ids if not compare.fixture_path(t).exists()]
    if missing:
        print(f"no fixture for {', '.join(missing)}; run with --regenerate --reference-python PATH", file=sys.stderr)
        return 2

    reports = []
    for task_id in task_ids:
        print(f"comparing {task_id} ...", file=sys.stderr)
        reports.append(compare.compare_task(task_id, episodes=args.episodes))
    speeds = []
    if args.reference_python:
        for r in reports:
            if r.get("runnable"):
                print(f"timing {r['task']} ...", file=sys.stderr)
                speeds.append(compare.speed_compare(args.reference_python, r["task"], args.speed_steps))
    markdown = compare.to_markdown(reports, speeds)
    print(markdown, end="")
    if args.out:
        write_report(args.out, markdown)
    if args.json_out:
        with open(args.json_out, "w") as f:
            json.dump({"reports": reports, "speeds": speeds}, f, indent=1)
    return 1 if any(r.get("ok") is False for r in reports) else 0


if __name__ == "__main__":
    sys.exit(main())

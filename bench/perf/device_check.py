"""The check to run on a machine with a GPU, in one command: every registered algorithm through the
contract's device check on that device (updates, actions and checkpoint against the CPU run's),
then ``o3bench perf``'s updates section there at BallCircle's and AntCircle's shapes, float32 and
bf16, with the wall-clock ratios to the reference loops.

    python -m o3bench.bench.perf.device_check [--device cuda] [--algorithms x,y] [--blocks 3]
                                              [--block-seconds 0.5] [--no-perf] [--json FILE]

It exits 1 if an algorithm fails the check (its message is printed), 2 if the device is missing.
Without a GPU, ``--device lazy`` runs the check on the test suite's stand-in device (docs/testing.md,
"Devices") and skips the perf part: the stand-in's rates are no speed figures, and its recorded
graphs of the full-size updates grow past 14 GiB.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from o3bench import algorithms


def check_all(names: list[str], device: str) -> dict[str, str | None]:
    """Each algorithm's device check on ``device``: None where it passed, else why not."""
    from o3bench.testing import ContractError, check_device

    out: dict[str, str | None] = {}
    for name in names:
        torch.manual_seed(0)
        try:
            check_device(algorithms.get(name), device)
            out[name] = None
        except ContractError as e:
            out[name] = str(e)
        except Exception as e:  # a crash of the check is a failure of the algorithm on the device
            out[name] = f"{type(e).__name__}: {e}"
    return out


def run(names: list[str], device: str, blocks: int = 3, block_seconds: float = 0.5, perf: bool = True) -> dict:
    from o3bench.bench.perf import common, suite

    result: dict = {"machine": common.machine(), "device": device, "torch": torch.__version__}
    if torch.device(device).type == "cuda":
        result["accelerator"] = f"{torch.cuda.get_device_name(device)} (CUDA {torch.version.cuda})"
    t0 = time.perf_counter()
    result["checks"] = check_all(names, device)
    result["check_seconds"] = time.perf_counter() - t0
    if perf:  # bf16 twins where autocast runs on the device (not on the lazy stand-in)
        bf16 = torch.device(device).type in ("cuda", "cpu")
        result["perf"] = {f"{o}x{a}": suite.measure_updates(names, o, a, blocks=blocks, block_seconds=block_seconds,
                                                            bf16=bf16, device=device)
                          for o, a in ((8, 2), (34, 8))}
    return result


def render(result: dict) -> str:
    from o3bench.bench.perf import suite

    lines = [f"machine: {result['machine']}; device {result['device']}" +
             (f", {result['accelerator']}" if "accelerator" in result else "")]
    failed = {n: m for n, m in result["checks"].items() if m}
    lines.append(f"device check: {len(result['checks']) - len(failed)} of {len(result['checks'])} algorithms pass "
                 f"({result['check_seconds']:.0f} s)")
    lines += [f"  FAIL {n}: {m}" for n, m in failed.items()]
    for shape, updates in result.get("perf", {}).items():
        lines.append(f"perf at {shape}:")
        lines += ["  " + line for line in suite.render({"machine": result["machine"], "torch_threads": 1,
                                                        "updates": updates}).splitlines()[1:]]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda", help="the device to check (default cuda; lazy: the stand-in)")
    ap.add_argument("--algorithms", help="comma-separated names (default: every registered one)")
    ap.add_argument("--blocks", type=int, default=3)
    ap.add_argument("--block-seconds", type=float, default=0.5)
    ap.add_argument("--no-perf", action="store_true", help="the device check only")
    ap.add_argument("--json", metavar="FILE", help="also write the result as JSON")
    args = ap.parse_args(argv)
    names = args.algorithms.split(",") if args.algorithms else algorithms.names()
    kind = torch.device(args.device).type
    if kind == "cuda" and not torch.cuda.is_available():
        print(f"device_check: no CUDA device is available (torch {torch.__version__})", file=sys.stderr)
        return 2
    if kind == "lazy":
        from o3bench.testing import standin_available, standin_device

        if standin_available() is not None:
            print(f"device_check: {standin_available()}", file=sys.stderr)
            return 2
        with standin_device():
            result = run(names, args.device, perf=False)
    else:
        result = run(names, args.device, args.blocks, args.block_seconds, not args.no_perf)
    print(render(result), end="")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 1 if any(result["checks"].values()) else 0


if __name__ == "__main__":
    raise SystemExit(main())

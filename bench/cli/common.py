"""What every subcommand shares: the defaults, the usage error, parsing of list options and checks
of output paths."""

from __future__ import annotations

from pathlib import Path

DEFAULT_STORE = Path("runs") / "o3bench.sqlite"
EVAL_BATCH = 1  # bench.evaluate.EVAL_BATCH (not imported here: the parser stays free of torch)


class UsageError(Exception):
    """Bad input: printed as one line, exit status 2."""


def split_list(text: str | None) -> list[str] | None:
    if text is None:
        return None
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise UsageError(f"empty list {text!r}")
    return items


def numbers(text: str | None, kind, what: str) -> list | None:
    items = split_list(text)
    if items is None:
        return None
    out = []
    for t in items:
        try:
            v = kind(t)
        except ValueError:
            raise UsageError(f"{what}: {t!r} is not a number") from None
        out.append(v)
    return out


def output_path(option: str, text: str, is_dir: bool = False) -> Path:
    """A path this command will write: refused now, by option, if a folder stands where the file
    goes or a file where a folder goes (else the command would fail after its work, on a traceback)."""
    path = Path(text)
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise UsageError(f"{option} {text}: {parent} is a file, not a folder; pass a path in a folder")
    if path.exists() and path.is_dir() != is_dir:
        raise UsageError(f"{option} {text}: " + ("a file stands there; pass a folder" if is_dir else
                                                  "a folder stands there; pass a file path"))
    return path


def checkpoint_dir_for(args, store_path: Path) -> Path:
    """--checkpoint-dir, absolute (Ray tasks run elsewhere), or the store's folder's checkpoints/."""
    if args.checkpoint_dir:
        return output_path("--checkpoint-dir", args.checkpoint_dir, is_dir=True).resolve()
    return (store_path.parent / "checkpoints").resolve()

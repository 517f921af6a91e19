"""The provenance footer of every leaderboard output: what produced the numbers shown.

Read from the records alone (each carries the provenance of the run that made it), never from
the machine rendering the table, so the same store gives byte-identical outputs whoever renders
it. A record without a field contributes "unknown".
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass
class Provenance:
    o3bench_versions: list[str]
    git_revisions: list[str]  # revision, "+dirty" where the tree had uncommitted changes
    suites: list[str]
    seeds: list[int]
    episodes: list[int]
    datasets: list[dict]  # {"task", "source", "seed", "content_sha256"}
    records_ok: int
    records_failed: int
    bootstrap: dict | None = None  # {"reps", "seed"} where aggregates are shown
    external: list[dict] = field(default_factory=list)  # accepted --add files: {"group", "sha256"}
    published: str | None = None  # the published rows' source, where shown

    def as_dict(self) -> dict:
        return asdict(self)


def _get(record: dict, *path: str):
    value = record
    for key in path:
        if not isinstance(value, dict):
            return None
        value = value.get(key)
    return value


def collect(records: list[dict], bootstrap: dict | None = None, external: list[dict] | None = None,
            published: str | None = None) -> Provenance:
    versions, revisions, suites, seeds, episodes = set(), set(), set(), set(), set()
    datasets: dict[tuple, str] = {}
    for r in records:
        versions.add(str(_get(r, "provenance", "packages", "o3bench") or "unknown"))
        rev = _get(r, "provenance", "git", "revision")
        revisions.add("unknown" if not rev else rev + ("+dirty" if _get(r, "provenance", "git", "dirty") else ""))
        suites.add(str(r.get("suite") or "unknown"))
        seeds.add(int(r["seed"]))
        n = _get(r, "evaluation", "episodes") or _get(r, "setup", "episodes")
        if n is not None:
            episodes.add(int(n))
        sha = _get(r, "dataset", "content_sha256")
        if sha:
            source = _get(r, "dataset", "source") or _get(r, "setup", "dataset") or "unknown"
            seed = _get(r, "setup", "dataset_seed")
            datasets[(r["task"], str(source), -1 if seed is None else int(seed))] = str(sha)
    return Provenance(
        o3bench_versions=sorted(versions), git_revisions=sorted(revisions), suites=sorted(suites),
        seeds=sorted(seeds), episodes=sorted(episodes),
        datasets=[{"task": t, "source": s, "seed": None if k < 0 else k, "content_sha256": h}
                  for (t, s, k), h in sorted(datasets.items())],
        records_ok=sum(r.get("status") == "ok" for r in records),
        records_failed=sum(r.get("status") == "failed" for r in records),
        bootstrap=bootstrap, external=list(external or []), published=published)


def lines(p: Provenance) -> list[str]:
    """The footer as plain lines (each renderer wraps them in its own markup)."""
    def join(values) -> str:
        return ", ".join(map(str, values)) or "none"

    out = [f"o3bench version(s) of the runs: {join(p.o3bench_versions)}",
           f"git revision(s) of the runs: {join(p.git_revisions)}",
           f"suites: {join(p.suites)}",
           f"seeds: {join(p.seeds)}",
           f"evaluation episodes per seed: {join(p.episodes) if p.episodes else 'unknown'}",
           f"records: {p.records_ok} finished, {p.records_failed} failed",
           "bootstrap: " + (f"{p.bootstrap['reps']} resamples, seed {p.bootstrap['seed']}" if p.bootstrap
                            else "none (no aggregates shown)")]
    if p.datasets:
        out.append("dataset content sha256: " + "; ".join(
            f"{d['task']}/{d['source']}" + (f"/s{d['seed']}" if d["seed"] is not None else "")
            + f" {d['content_sha256'][:16]}" for d in p.datasets))
    else:
        out.append("dataset content sha256: unknown")
    for e in p.external:
        out.append(f"external results: {e['group']} (file sha256 {e['sha256'][:16]})")
    if p.published:
        out.append(f"published rows: {p.published}")
    return out

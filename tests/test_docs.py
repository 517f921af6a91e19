"""The documentation states what the code does: the README's generated tables match what the code
prints, every relative link resolves, and no page reads as a diary or names one machine's paths."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from o3bench import tasks

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def between(text: str, marker: str) -> str:
    start, end = f"<!-- {marker} -->", f"<!-- /{marker} -->"
    if start not in text or end not in text:
        raise AssertionError(f"markers {start} ... {end} missing")
    return text[text.index(start) + len(start):text.index(end)].strip()


def test_readme_is_short():
    n = len((ROOT / "README.md").read_text().splitlines())
    assert n < 250, f"README.md has {n} lines; move detail into a docs/ page and link it"


@pytest.mark.parametrize("path", PAGES + sorted((ROOT / "algorithms").rglob("*.py")) + sorted((ROOT / "bench").rglob("*.py"))
                         + sorted((ROOT / "tasks").rglob("*.py")) + sorted((ROOT / "leaderboard").rglob("*.py")),
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_no_diary_and_no_machine_paths(path):
    """History belongs in CHANGELOG.md; a page or comment says what holds now, not which sitting did it."""
    text = path.read_text()
    diary = re.findall(r"(?i)session [0-9]|sessions? [0-9]+[–-][0-9]+", text)
    assert not diary, f"{path.name}: {diary[:3]} (move history to CHANGELOG.md)"
    if path.suffix == ".md":
        machine = re.findall(r"/(?:root|work|home)/\S+", text)
        assert not machine, f"{path.name}: machine paths {machine[:3]}"


@pytest.mark.parametrize("path", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(path):
    text = re.sub(r"`[^`\n]*`", "", re.sub(r"```.*?```", "", path.read_text(), flags=re.S))
    missing = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        file = target.split("#")[0]
        if not (path.parent / file).exists():
            missing.append(target)
    assert not missing, f"{path.relative_to(ROOT)} links to missing files: {missing}"


def test_readme_task_table_is_the_registry():
    family = {"bullet": "Bullet", "velocity": "MuJoCo velocity", "circle": "MuJoCo circle"}
    rows = [f"| {s.id} | {family[s.suite]} | {s.episode_len} | {s.obs_dim} | {s.act_dim} | "
            f"{', '.join(f'{k:g}' for k in s.cost_limits)} |" for s in tasks.all_specs()]
    table = between((ROOT / "README.md").read_text(), "tasks").splitlines()[2:]
    assert table == rows


def test_docs_site_builds_strictly(tmp_path):
    """`mkdocs build --strict`: every page in the nav, every link and every API reference resolves
    (mkdocs-material and mkdocstrings come with the dev extra)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(tmp_path / "site")],
                         cwd=ROOT, capture_output=True, text=True, env={**__import__("os").environ, "NO_MKDOCS_2_WARNING": "1"})
    assert out.returncode == 0, out.stderr[-3000:]
    assert (tmp_path / "site" / "algorithms" / "o3srl" / "index.html").exists()
    assert "CostThreshold" in (tmp_path / "site" / "api" / "index.html").read_text()


def quick_table_from_store(store: Path) -> str:
    """The per-task tables of `o3bench leaderboard` on a store (its title, preamble and provenance
    footer left out)."""
    from o3bench.bench.store import Store
    from o3bench.leaderboard.table import render_markdown

    with Store(store) as s:
        text = render_markdown(s.records(status=None))
    return text[text.index("\n## "):text.index("\n## Provenance")].strip()


def test_readme_quick_table_is_the_stored_quick_run(tmp_path):
    """The README's results table is what `o3bench leaderboard` prints from docs/results/quick.sqlite,
    the store of the quick suite's run (regenerate both together)."""
    import shutil

    store = tmp_path / "quick.sqlite"
    shutil.copy(ROOT / "docs" / "results" / "quick.sqlite", store)  # the store opens read-write
    assert between((ROOT / "README.md").read_text(), "quick-results") == quick_table_from_store(store)


def test_readme_quick_summary_is_the_stored_quick_run(tmp_path):
    """The README's summary across tasks is `o3bench leaderboard --layout summary` on the quick store."""
    import shutil

    from o3bench.bench.store import Store
    from o3bench.leaderboard.render import render

    store = tmp_path / "quick.sqlite"
    shutil.copy(ROOT / "docs" / "results" / "quick.sqlite", store)
    with Store(store) as s:
        text = render(s.records(status=None), "md", "summary")
    expected = text[text.index("## Summary"):text.index("\n## Provenance")].strip()
    assert between((ROOT / "README.md").read_text(), "quick-summary") == expected


def test_the_layout_page_names_every_package_and_only_folders_that_exist():
    """docs/architecture.md's table is the tree: each Python package of the rooms has a row of its
    own or is named (`name/`) in its room's row, and every row's folder exists."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    rows = dict(re.findall(r"^\| `([\w/]+)/` \| (.*) \|$", text, re.M))
    assert {"tasks", "algorithms", "bench", "leaderboard"} <= set(rows)
    for folder in rows:
        assert (ROOT / folder).is_dir(), f"docs/architecture.md has a row for {folder}/, which does not exist"
    for init in sorted(ROOT.glob("*/**/__init__.py")):
        package = init.parent.relative_to(ROOT)
        if package.parts[0] not in ("tasks", "algorithms", "bench", "leaderboard") or "packages" in package.parts:
            continue
        parent_row = rows.get(str(package.parent), "")
        assert str(package) in rows or f"`{package.name}/" in parent_row, (
            f"{package}/ is a package that docs/architecture.md does not name: add a row or name it in "
            f"{package.parent}/'s row")

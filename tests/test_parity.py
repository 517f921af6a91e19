"""Parity of the native Bullet tasks with Bullet-Safety-Gym 1.4.0, against the committed fixtures.

BSG itself is not needed: its side lies in ``tasks/parity/fixtures/<Task>.json`` (regenerate with
``python -m o3bench.tasks.parity --regenerate --reference-python /tmp/bsg-ref/bin/python``). The rule is
stated in ``tasks/parity/rule.py``; every task runnable in the registry must meet it, tasks
not runnable yet are skipped. To stay within ~30 s the test runs fewer episodes than
``python -m o3bench.tasks.parity`` (which runs all 20 of the fixture's): the Ball tasks all 20, the other
agents 3, for which the unpaired statistical rule is asserted only where the paired one cannot
apply (see ``_unpaired_asserted``).
"""

from __future__ import annotations

import functools
import importlib.util
import json

import numpy as np
import pytest

from o3bench import tasks
from o3bench.tasks.parity import bullet, policies, rule
from o3bench.tasks.parity.report import to_markdown

# Episodes per policy on our side (the fixtures hold 20). The Ball tasks are cheap: all 20, the
# most power for the 2-standard-error rule; the heavier agents 3 each, to keep this file within
# ~30 s on a 2-core machine.
EPISODES = {"BallRun": 20, "BallCircle": 20}
EPISODES_DEFAULT = 3

# Diagnosed gaps (README, "Known gaps"): task id -> reason; the test xfails (non-strict) for them.
KNOWN_STAT_GAPS: dict[str, str] = {
    "DroneRun": (
        "BSG carries the previous episode's last rotor commands into the next reset's physics step, so its "
        "episodes 2..20 start with spinning rotors (sinusoid: 30.4 on its first episode, 84.2 on later ones); "
        "o3bench starts every episode as BSG's first (reset(seed=) must not depend on the previous episode)"
    ),
}
KNOWN_TRACE_GAPS: dict[str, str] = {
    "DroneCircle": (
        "the random-policy trace matches to 1e-10 for 50 steps, then parts at step 83: chaotic (our own "
        "simulation with the thrust perturbed by 1e-12 parts at step 63)"
    ),
}


@functools.lru_cache(maxsize=None)
def _report(task_id: str) -> dict:
    return bullet.compare_task(task_id, episodes=EPISODES.get(task_id, EPISODES_DEFAULT))


def _runnable_report(task_id: str) -> dict:
    if not tasks.get(task_id).runnable:
        pytest.skip(f"{task_id} is not runnable in the o3bench registry yet")
    return _report(task_id)


# ------------------------------------------------------------------------------------------------
# the acceptance rule, per task


@pytest.mark.parametrize("task_id", bullet.TASK_IDS)
def test_spaces_match_bsg(task_id):
    report = _runnable_report(task_id)
    assert report["spaces"]["ok"], report["spaces"]["diffs"]


@pytest.mark.parametrize("task_id", bullet.TASK_IDS)
def test_episode_lengths_match_bsg(task_id):
    report = _runnable_report(task_id)
    bad = {}
    for policy, r in report["policies"].items():
        # all-T episodes must be all-T on our side however few we run; mean lengths follow the
        # same unpaired/paired split as returns and costs
        if (r["length"]["rule"] == "all T" or _unpaired_asserted(report)) and not r["length"]["ok"]:
            bad[(policy, "unpaired")] = r["length"]
        paired = r.get("paired", {})
        if paired.get("applies") and not paired["length"]["ok"]:
            bad[(policy, "paired")] = paired["length"]
    assert not bad, bad


def _unpaired_asserted(report: dict) -> bool:
    """The unpaired rule is asserted where our side runs all of the fixture's episodes, or where the
    paired rule cannot apply; with a few episodes and the paired rule available, it is only
    reported (a 2-standard-error test on 3 episodes raises false alarms; the paired one does not)."""
    paired_applies = all(p.get("paired", {}).get("applies") for p in report["policies"].values())
    return report["episodes_ours"] >= report["fixture_episodes"] or not paired_applies


@pytest.mark.parametrize("task_id", bullet.TASK_IDS)
def test_returns_and_costs_match_bsg(task_id):
    report = _runnable_report(task_id)
    bad = {}
    for policy, r in report["policies"].items():
        for what in ("return", "cost"):
            if _unpaired_asserted(report) and not r[what]["ok"]:
                bad[(policy, what, "unpaired")] = {k: r[what][k] for k in ("ref_mean", "ours_mean", "diff", "tol")}
            paired = r.get("paired", {})
            if paired.get("applies") and not paired[what]["ok"]:
                bad[(policy, what, "paired")] = {k: paired[what][k] for k in ("ref_mean", "ours_mean", "diff", "tol")}
    if bad and task_id in KNOWN_STAT_GAPS:
        pytest.xfail(KNOWN_STAT_GAPS[task_id])
    assert not bad, bad


@pytest.mark.parametrize("task_id", bullet.TASK_IDS)
def test_replayed_traces_match_bsg_per_step(task_id):
    report = _runnable_report(task_id)
    bad = [
        {k: t.get(k) for k in ("policy", "seed", "kind", "first_divergent_step", "max_abs_reward_diff", "reason")}
        for t in report["traces"] if t["asserted"] and not t["ok"]
    ]
    if bad and task_id in KNOWN_TRACE_GAPS:
        pytest.xfail(KNOWN_TRACE_GAPS[task_id])
    assert not bad, bad


# ------------------------------------------------------------------------------------------------
# the tool itself


def test_fixtures_exist_for_all_bullet_tasks_and_stay_small():
    for task_id in bullet.TASK_IDS:
        path = rule.fixture_path(task_id)
        assert path.exists(), f"missing fixture {path}"
        assert path.stat().st_size < 400_000, f"{path} is {path.stat().st_size} bytes"
        fixture = json.loads(path.read_text())
        spec = tasks.get(task_id)
        assert fixture["task"] == task_id
        assert fixture["versions"]["bullet-safety-gym"] == "1.4.0"
        assert fixture["T"] == spec.episode_len
        assert fixture["observation_space"]["shape"] == [spec.obs_dim]
        assert fixture["action_space"]["shape"] == [spec.act_dim]
        assert set(fixture["policies"]) == set(policies.POLICIES)
        assert len(fixture["inits"]) == fixture["episodes"] == len(fixture["seeds"])


def test_reference_script_loads_without_bsg_and_knows_the_same_tasks():
    spec = importlib.util.spec_from_file_location("parity_reference", bullet.REFERENCE_SCRIPT)
    ref = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ref)  # imports numpy and policies.py only; BSG is imported lazily
    assert tuple(ref.BSG_IDS) == bullet.TASK_IDS
    assert ref.sig(1234.56789, 4) == 1235.0
    obj = {"a": [1.0, 2.5], "b": [{"c": [0.1] * 50}], "d": "x"}
    assert json.loads(ref.dumps(obj)) == obj


@pytest.mark.parametrize("act_dim", [2, 4, 8])
@pytest.mark.parametrize("name", policies.POLICIES)
def test_policies_are_deterministic_bounded_float32(name, act_dim):
    a = policies.actions(name, act_dim, 50, seed=3)
    assert a.shape == (50, act_dim) and a.dtype == np.float32
    assert np.all(np.abs(a) <= 1.0)
    assert policies.digest(a) == policies.digest(policies.actions(name, act_dim, 50, seed=3))


def test_policies_differ_where_they_should():
    assert not np.any(policies.actions("zeros", 2, 10, 0))
    assert np.all(policies.actions("constant", 4, 10, 0)[:, 0] == 1.0)
    assert not np.array_equal(policies.actions("random", 2, 10, 0), policies.actions("random", 2, 10, 1))
    with pytest.raises(ValueError):
        policies.actions("nope", 2, 10, 0)


def test_tolerance_rule():
    # 5 % of |mean| when the samples agree exactly
    assert rule.tolerance([100.0, 100.0], [100.0, 100.0]) == pytest.approx(5.0)
    # two standard errors when the spread is larger: var (ddof 1) = 200 on each side,
    # 2 * sqrt(200/2 + 200/2) = 28.28 > 5 % of 10
    assert rule.tolerance([0.0, 20.0], [0.0, 20.0]) == pytest.approx(2 * np.sqrt(200.0))
    # the absolute floor for quantities that are zero up to round-off
    assert rule.tolerance([1e-15], [-1e-15]) == rule.ABS_FLOOR
    assert rule.judge([10.0, 10.0], [10.4, 10.4])["ok"]
    assert not rule.judge([10.0, 10.0], [10.6, 10.6])["ok"]


@pytest.mark.parametrize("task_id", ["BallRun", "BallCircle"])
def test_reset_override_places_the_agent_and_keeps_default_resets(task_id):
    env = tasks.make(task_id)
    try:
        plain, _ = env.reset(seed=5)
        again, _ = env.reset(seed=5, options={})
        np.testing.assert_array_equal(plain, again)
        obs, _ = env.reset(seed=5, options={"init_xy": [1.5, -0.5], "init_yaw": 0.3})
        agent = env.unwrapped.agent
        np.testing.assert_allclose(agent.position()[:2], [1.5, -0.5], atol=1e-3)
        np.testing.assert_allclose(obs[:2], [0.15, -0.05], atol=1e-4)
        if task_id == "BallRun":  # the potential is taken at the replayed position
            assert env.unwrapped.task.potential == pytest.approx(-60.0 * np.hypot(1000.0 - 1.5, 0.5), abs=1.0)
        with pytest.raises(ValueError, match="unknown reset option"):
            env.reset(seed=5, options={"init_xyz": [0, 0, 0]})
        with pytest.raises(ValueError, match="cannot replay"):
            env.reset(seed=5, options={"init_joint_positions": [0.0]})
    finally:
        env.close()


def test_markdown_report_renders(tmp_path):
    fixture = rule.load_fixture("BallRun")
    fixture = {**fixture, "traces": fixture["traces"][:1]}
    report = bullet.compare_task("BallRun", episodes=2, fixture=fixture)
    md = to_markdown([report, {"task": "X", "skipped": "not runnable"}],
                             [{"task": "BallRun", "reference_steps_per_s": 1000.0, "ours_steps_per_s": 1500.0,
                               "ratio_ours_over_reference": 1.5}])
    assert "| BallRun | pass |" in md and "1.50" in md and "skipped: not runnable" in md
    json.dumps(report)  # the structured report is JSON-serializable

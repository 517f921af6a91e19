"""Parity of the MuJoCo suites (velocity v1, circle) with Safety-Gymnasium 1.0.0, against committed fixtures.

Safety-Gymnasium itself is not needed: its side lies in ``tasks/parity/fixtures/<Task>.json``,
written by ``tasks/parity/sg_reference.py`` under Python 3.10 (regenerate with ``python -m
o3bench.tasks.parity --suite mujoco --regenerate --sg-python /tmp/sg-ref/bin/python``). The rule is
stated in ``tasks/parity/mujoco.py`` ("MuJoCo suites"); the measured gaps and their causes in
docs/parity.md. To stay within ~30 s the statistics run 5 of the fixture's 20 episodes per
policy; the unpaired rule is then reported only, the paired one asserted (as in test_parity.py).
"""

from __future__ import annotations

import functools
import importlib.util
import json

import numpy as np
import pytest

from o3bench import tasks
from o3bench.tasks.mujoco import velocity
from o3bench.tasks.parity import __main__ as cli
from o3bench.tasks.parity import mujoco, policies, rule
from o3bench.tasks.parity.report import to_markdown_mujoco

EPISODES = 5

# Diagnosed gaps (docs/parity.md, "MuJoCo suites"): task -> reason; the tests xfail (non-strict).
MARGIN = ("MuJoCo 2.3.3 gives a contact pair the larger of the two geom margins, newer MuJoCo their "
          "sum: contacts with the floor act {} earlier here (emulate_margin_max removes the gap)")
RK4 = ("the RK4 integrator's numerics changed with MuJoCo 3.3.6 (qacc_warmstart is updated at the end "
       "of mj_step): with both sides on Euler and the margins emulated the traces agree")
# (The reset observation matched after VelocityEnv.reset normalises the free joint's quaternion as
# MuJoCo 2.3.3 does; no known gap is left.)
KNOWN_RESET_OBS_GAPS: dict[str, str] = {}
KNOWN_STAT_GAPS = {
    "AntVelocity": MARGIN.format("1 cm") + "; the sinusoid Ant then bounces less and terminates later "
                   "(mean length 108 vs 56 over 100 episodes; 55 vs 56 with the margins emulated)",
}
POINT = ("the Point's velocity servo (kv 1, force range +-0.05) integrates differently in MuJoCo 2.3.3: "
         "Safety-Gymnasium's own world XML stepped in our MuJoCo parts from it the same way, while our "
         "CircleEnv equals that XML bit for bit; with that actuator disabled on both sides they agree")
KNOWN_TRACE_GAPS = {
    "HopperVelocity": MARGIN.format("1 mm"),
    "AntVelocity": MARGIN.format("1 cm") + "; and " + RK4,
    "HumanoidVelocity": MARGIN.format("1 mm") + "; and " + RK4,
    "PointCircle1": POINT,
    "PointCircle2": POINT,
}
KNOWN_ONE_STEP_GAPS = {task: KNOWN_TRACE_GAPS[task] for task in ("HopperVelocity", "AntVelocity", "HumanoidVelocity")}


@functools.lru_cache(maxsize=None)
def _report(task_id: str, margin_max: bool = False) -> dict:
    return mujoco.compare_mujoco_task(task_id, episodes=EPISODES, margin_max=margin_max)


def _runnable_report(task_id: str) -> dict:
    if not tasks.get(task_id).runnable:
        pytest.skip(f"{task_id} is not runnable in the o3bench registry yet")
    return _report(task_id)


def _xfail_or_assert(bad, task_id: str, known: dict) -> None:
    if bad and task_id in known:
        pytest.xfail(known[task_id])
    assert not bad, bad


# ------------------------------------------------------------------------------------------------
# the acceptance rule, per task


@pytest.mark.parametrize("task_id", mujoco.MUJOCO_TASK_IDS)
def test_spaces_match_safety_gymnasium(task_id):
    report = _runnable_report(task_id)
    assert report["spaces"]["ok"], report["spaces"]["diffs"]


@pytest.mark.parametrize("task_id", mujoco.VELOCITY_TASK_IDS)
def test_reset_seed_reproduces_the_reference_initial_state(task_id):
    rc = _runnable_report(task_id)["reset_check"]
    assert rc["state_ok"], rc  # same qpos/qvel (quaternions normalized) for every seed


@pytest.mark.parametrize("task_id", mujoco.VELOCITY_TASK_IDS)
def test_reset_seed_reproduces_the_reference_first_observation(task_id):
    rc = _runnable_report(task_id)["reset_check"]
    _xfail_or_assert([] if rc["obs_ok"] else [rc["initial_obs_max_abs_diff"]], task_id, KNOWN_RESET_OBS_GAPS)


@pytest.mark.parametrize("task_id", mujoco.MUJOCO_TASK_IDS)
def test_paired_returns_costs_and_lengths_match(task_id):
    report = _runnable_report(task_id)
    bad = {}
    for policy, r in report["policies"].items():
        for what in ("return", "cost", "length"):
            p = r["paired"][what]
            if not p["ok"]:
                bad[(policy, what)] = {k: p[k] for k in ("ref_mean", "ours_mean", "diff", "tol")}
        if r["length"]["rule"] == "all T" and not r["length"]["ok"]:
            bad[(policy, "length", "all T")] = r["length"]
    _xfail_or_assert(bad, task_id, KNOWN_STAT_GAPS)


@pytest.mark.parametrize("task_id", mujoco.MUJOCO_TASK_IDS)
def test_replayed_traces_match_per_step(task_id):
    report = _runnable_report(task_id)
    bad = [{k: t.get(k) for k in ("policy", "seed", "steps_asserted", "first_divergent_step", "max_abs_reward_diff")}
           for t in report["traces"] if not t["ok"]]
    assert all(t["actions_match"] for t in report["traces"]), "policies.py changed since the fixtures"
    _xfail_or_assert(bad, task_id, KNOWN_TRACE_GAPS)


@pytest.mark.parametrize("task_id", mujoco.VELOCITY_TASK_IDS)
def test_one_step_replays_from_reference_states_match(task_id):
    os_ = _runnable_report(task_id)["one_step"]
    assert os_["applies"] and os_["n"] >= 10
    _xfail_or_assert(os_["bad"], task_id, KNOWN_ONE_STEP_GAPS)


@pytest.mark.parametrize("task_id", mujoco.VELOCITY_TASK_IDS)
def test_reference_costs_follow_our_threshold_at_every_traced_step(task_id):
    report = _runnable_report(task_id)
    assert sum(len(t["rewards"]) for t in rule.load_fixture(task_id)["traces"]) > 0
    assert all(t["cost_formula_mismatches"] == 0 for t in report["traces"]), report["traces"]


def test_velocity_costs_are_exercised_on_both_sides():
    # the cost check means something only where costs occur: Swimmer's traces cross its threshold
    report = _runnable_report("SwimmerVelocity")
    assert sum(t["cost_ref"] for t in report["traces"]) > 100
    assert all(t["cost_ref"] == t["cost_ours"] and t["cost_steps_differing"] == 0 for t in report["traces"])


# ------------------------------------------------------------------------------------------------
# the diagnosis: MuJoCo 2.3.3's contact margins, emulated on our side


def test_margin_emulation_removes_the_hopper_gap():
    report = _report("HopperVelocity", margin_max=True)
    assert report["margin_max_note"] is None
    assert all(t["ok"] and t["first_divergent_step"] is None for t in report["traces"]), report["traces"]
    assert report["one_step"]["ok"], report["one_step"]["bad"]
    assert all(p["paired"]["return"]["episodes_equal_to_1e-4"] == EPISODES for name, p in report["policies"].items()
               if name != "zeros")


def test_margin_emulation_aligns_the_humanoid_zeros_and_constant_traces():
    report = _report("HumanoidVelocity", margin_max=True)
    for t in report["traces"]:
        if t["policy"] in ("zeros", "constant"):
            assert t["first_divergent_step"] is None, t


def test_emulate_margin_max_halves_equal_margins_and_refuses_unequal_ones():
    env = tasks.make("AntVelocity")
    try:
        model = env.unwrapped.model
        before = model.geom_margin.copy()
        assert mujoco.emulate_margin_max(model) is None
        np.testing.assert_array_equal(model.geom_margin, before * 0.5)
        model.geom_margin[1] = 0.3
        assert "different margins" in mujoco.emulate_margin_max(model)
    finally:
        env.close()


def test_normalized_qpos_scales_free_joint_quaternions_only():
    env = tasks.make("AntVelocity")
    try:
        model = env.unwrapped.model
        q = np.array(model.qpos0, dtype=np.float64)
        q[3:7] = [2.0, 0.0, 0.0, 0.0]
        q[7] = 0.25
        out = mujoco.normalized_qpos(model, q)
        np.testing.assert_array_equal(out[3:7], [1.0, 0.0, 0.0, 0.0])
        assert out[7] == 0.25 and out[2] == q[2]
    finally:
        env.close()


# ------------------------------------------------------------------------------------------------
# the tool itself


def test_fixtures_exist_for_all_mujoco_tasks_and_stay_small():
    for task_id in mujoco.MUJOCO_TASK_IDS:
        path = rule.fixture_path(task_id)
        assert path.exists(), f"missing fixture {path}"
        assert path.stat().st_size < 400_000, f"{path} is {path.stat().st_size} bytes"
        fixture = json.loads(path.read_text())
        spec = tasks.get(task_id)
        assert fixture["task"] == task_id and fixture["suite"] == spec.suite
        assert fixture["versions"]["safety-gymnasium"] == "1.0.0"
        assert fixture["versions"]["mujoco"] == "2.3.3" and fixture["versions"]["gymnasium"] == "0.28.1"
        assert fixture["T"] == spec.episode_len
        assert fixture["observation_space"]["shape"] == [spec.obs_dim]
        assert fixture["action_space"]["shape"] == [spec.act_dim]
        assert set(fixture["policies"]) == set(policies.POLICIES)
        assert len(fixture["inits"]) == fixture["episodes"] == len(fixture["seeds"])
        if spec.suite == "velocity":
            assert all(len(t["one_step"]) >= 1 and len(t["velocities"]) == t["length"] for t in fixture["traces"])


def _load_sg_reference():
    spec = importlib.util.spec_from_file_location("parity_sg_reference", mujoco.SG_REFERENCE_SCRIPT)
    ref = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ref)  # numpy and policies.py only; safety_gymnasium is imported lazily
    return ref


def test_sg_reference_script_loads_without_safety_gymnasium_and_knows_the_same_tasks():
    ref = _load_sg_reference()
    assert tuple(ref.SG_IDS) == mujoco.MUJOCO_TASK_IDS
    assert tuple(ref.VELOCITY_IDS) == mujoco.VELOCITY_TASK_IDS
    for task_id, sg_id in ref.SG_IDS.items():
        assert tasks.get(task_id).suite == ref.suite_of(task_id)
        assert sg_id.startswith("Safety") and task_id.removesuffix("Velocity") in sg_id
    # the velocity the reference records for the cost is the one our env's cost reads
    assert ref.PLANAR_COST_VELOCITY == {f"{b}Velocity" for b in velocity.PLANAR}
    info = {"x_velocity": 3.0, "y_velocity": -4.0}
    for base in velocity.THRESHOLDS_V1:
        assert ref.cost_velocity(f"{base}Velocity", info) == velocity.velocity_for_cost(base, info)
    assert ref.one_step_samples(376) == 3 and ref.one_step_samples(17) == 10
    assert ref._one_step_indices(5, 10) == [0, 1, 2, 3, 4] and ref._one_step_indices(1000, 3) == [0, 500, 999]


def test_write_section_replaces_only_the_mujoco_block(tmp_path):
    path = tmp_path / "parity.md"
    path.write_text("# Bullet\n\nkept\n")
    cli.write_section(str(path), "## MuJoCo\n\nfirst\n")
    cli.write_section(str(path), "## MuJoCo\n\nsecond\n")
    text = path.read_text()
    assert text.startswith("# Bullet\n\nkept\n") and text.count(cli.MUJOCO_BEGIN) == 1
    assert "second" in text and "first" not in text
    path.write_text(text + "\nhand-written notes\n")
    cli.write_section(str(path), "## MuJoCo\n\nthird\n")
    assert path.read_text().endswith("hand-written notes\n") and "third" in path.read_text()


def test_cli_keeps_suites_apart():
    assert cli.main(["--tasks", "BallRun,HopperVelocity"]) == 2
    assert cli.main(["--tasks", "NoSuchTask"]) == 2


def test_mujoco_markdown_report_renders():
    fixture = rule.load_fixture("Walker2dVelocity")
    fixture = {**fixture, "traces": fixture["traces"][:1]}
    report = mujoco.compare_mujoco_task("Walker2dVelocity", episodes=2, fixture=fixture)
    md = to_markdown_mujoco([report, {"task": "X", "skipped": "not runnable"}],
                                    [{"task": "Walker2dVelocity", "reference_steps_per_s": 1000.0,
                                      "ours_steps_per_s": 1500.0, "ratio_ours_over_reference": 1.5}])
    assert "| Walker2dVelocity | pass |" in md and "1.50" in md and "skipped: not runnable" in md
    json.dumps(report)  # the structured report is JSON-serializable

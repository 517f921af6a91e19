"""Le, Voloshin & Yue 2019: FQE against known values, the exponentiated-gradient step, the duality-gap
stop, the per-episode mixture, the budget split and the checkpoint."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import torch

from o3bench import algorithms
from o3bench.algorithms.base import TaskContext, make_config
from o3bench.algorithms.core.budget import cost_threshold
from o3bench.algorithms.core.fqe import FittedQEvaluation
from o3bench.algorithms.core.mixture import member_for_episode
from o3bench.algorithms.core.sampling import TransitionData
from o3bench.algorithms.le2019 import duality_gap, eg_step
from conftest import synthetic_data

GAMMA = 0.9
ROOT = Path(__file__).resolve().parents[1]


def chain_data() -> TransitionData:
    """A 5-state chain, one-hot states, action +1 steps right (reward 1 on reaching state 4, where the
    episode ends), action -1 quits to state 4 with reward 0.5; every step costs 1. Both actions in
    every state 0..3, 50 copies each."""
    rows = []
    for s in range(4):
        rows.append((s, 1.0, s + 1, 1.0 if s + 1 == 4 else 0.0, s + 1 == 4))
        rows.append((s, -1.0, 4, 0.5, True))
    rows = rows * 50
    eye = np.eye(5, dtype=np.float32)
    return TransitionData(eye[[r[0] for r in rows]], np.array([[r[1]] for r in rows], np.float32),
                          np.array([r[3] for r in rows], np.float32), np.ones(len(rows), np.float32),
                          eye[[r[2] for r in rows]], np.array([r[4] for r in rows]), np.zeros(len(rows), bool))


def chain_policy(states: torch.Tensor) -> torch.Tensor:
    """Right in states 0 and 1, quit in 2 and 3: from state 0 it earns gamma^2 * 0.5 at cost 1 + gamma + gamma^2."""
    return torch.where(states.argmax(-1, keepdim=True) < 2, 1.0, -1.0)


def test_fqe_recovers_the_true_value_of_a_fixed_policy_on_a_chain():
    data, gen = chain_data(), torch.Generator().manual_seed(0)
    fqe = FittedQEvaluation(5, 1, ["reward", "cost"], gen, hidden=64, lr=3e-3, gamma=GAMMA, tau=0.1)
    for _ in range(600):
        batch = data.sample(64, gen)
        fqe.update(batch, {"reward": batch.rewards, "cost": batch.costs}, chain_policy)
    value = fqe.value(torch.as_tensor(np.eye(5, dtype=np.float32)[[0]]), chain_policy)
    # Stepping right all the way (the data's other action in states 2, 3) would earn gamma^3 = 0.729.
    assert value["reward"] == pytest.approx(GAMMA**2 * 0.5, abs=0.03)
    assert value["cost"] == pytest.approx(1 + GAMMA + GAMMA**2, abs=0.05)


@pytest.mark.parametrize("bound", [5.0, 30.0])  # o3bench's default B (O3SRL's lambda_max) and Le et al.'s
def test_eg_step_raises_lambda_over_the_limit_and_lowers_it_under(bound):
    start = np.array([bound / 2, bound / 2])
    up, down = eg_step(start, 3.0, 0.1, bound), eg_step(start, -3.0, 0.1, bound)
    assert up[0] > bound / 2 > down[0] > 0
    assert up.sum() == pytest.approx(bound) and down.sum() == pytest.approx(bound)  # on the l1 ball of radius B
    assert up[0] / up[1] == pytest.approx(np.exp(0.3))  # the phantom's gradient is 0
    many = start
    for _ in range(200):
        many = eg_step(many, 50.0, 0.1, bound)
    assert many[0] <= bound and many[0] == pytest.approx(bound)


def tiny(overrides: dict | None = None, cost: float = 1.0, cost_limit: float = 5.0, steps: int | None = None,
         seed: int = 0):
    """A le2019 (hidden 32, batch 64) trained on synthetic data (episodes of 50, constant step cost)."""
    cls = algorithms.get("le2019")
    cfg = make_config(cls.Config, {"total_steps": 240, "rounds": 3, "hidden": 32, "batch_size": 64,
                                   **(overrides or {})})
    algo = cls(cfg, TaskContext("Synthetic", 4, 2, 50, cost_limit, (0.0, 100.0)), seed)
    data = algo.prepare(synthetic_data(cost=cost))
    gen = torch.Generator().manual_seed(seed + 1)
    for _ in range(cfg.total_steps if steps is None else steps):
        algo.update(data.sample(cfg.batch_size, gen))
    return algo, data


@pytest.mark.parametrize("cost, direction", [(1.0, 1), (0.0, -1)])
def test_lambda_moves_up_when_the_estimated_cost_exceeds_the_limit_and_down_otherwise(cost, direction):
    # kappa 5 over 50 steps: 0.1 per step, so a step cost of 1 is over the limit and 0 under it
    # (gamma 0.5 and a large step size: 40 FQE steps per round get near the discounted values).
    algo, _ = tiny({"eg_eta": 0.05, "gamma": 0.5, "lr": 3e-3}, cost=cost)
    log = algo.report()["round_log"]
    assert len(log) == 3
    for entry in log:
        excess = entry["fqe_cost"] - algo.budget.value
        assert np.sign(excess) == direction
        assert np.sign(entry["lambda_next"] - entry["lambda_played"]) == direction
        # The step is EG's on the excess over the threshold's discounted value, from (lambda, phantom).
        bound = algo.config.lambda_bound
        want = eg_step(np.array([entry["lambda_played"], bound - entry["lambda_played"]]), excess, 0.05, bound)[0]
        assert entry["lambda_next"] == pytest.approx(want, rel=1e-9)
    assert np.sign(algo.lam - algo.config.lambda_bound / 2) == direction


def test_the_duality_gap_of_known_values():
    # Limit violated by the mixture: the minimising lambda is B.
    assert duality_gap(3.0, 2.0, 7.0, 5.0, 4.0) == pytest.approx(3.0 - (2.0 - 4.0 * 2.0))
    # Limit met: the minimising lambda is 0, the gap is the best response's edge over the mixture.
    assert duality_gap(3.0, 2.0, 4.0, 5.0, 4.0) == pytest.approx(1.0)


@pytest.mark.parametrize("gap_best_response", ["oracle", "iterates"])
def test_the_duality_gap_stop_fires_when_the_gap_is_below_epsilon_and_not_before(gap_best_response):
    never, _ = tiny({"gap_epsilon": 0.0, "gap_best_response": gap_best_response})
    assert never.stopped_at is None and never.report()["rounds_done"] == 3
    assert all(entry["gap"] >= 0.0 for entry in never.round_log)  # the epsilon = 0 run really had gaps above it
    # An epsilon above every gap that run saw: the first round's gap is below it, training stops there.
    eps = max(entry["gap"] for entry in never.round_log) + 1.0
    stopped, _ = tiny({"gap_epsilon": eps, "gap_best_response": gap_best_response})
    rep = stopped.report()
    assert stopped.stopped_at == 1 and rep["rounds_done"] == 1 and rep["stopped_at_round"] == 1
    assert rep["budget"]["gradient_steps_used"] == rep["budget"]["steps_per_round"] < stopped.config.total_steps
    assert stopped.steps_done == stopped.config.total_steps  # the harness's steps still counted


@pytest.mark.parametrize("gap_best_response, calls", [("oracle", 2), ("iterates", 1)])
def test_the_rounds_split_the_total_budget_and_the_report_records_it(gap_best_response, calls):
    algo, _ = tiny({"total_steps": 600, "rounds": 5, "gap_best_response": gap_best_response, "gap_epsilon": 0.0})
    budget = algo.report()["budget"]
    assert budget["oracle_calls_per_round"] == calls
    assert budget["oracle_steps_per_call"] == budget["fqe_steps_per_call"] == 600 // (5 * calls) // 2
    assert budget["steps_per_round"] * 5 == budget["gradient_steps_used"] == 600
    assert len(algo.members) == 5


def test_an_explicit_budget_must_add_up_to_total_steps():
    cls = algorithms.get("le2019")
    with pytest.raises(ValueError, match="set total_steps = 400"):
        make_config(cls.Config, {"match_budget": False, "rounds": 2, "oracle_steps": 60, "fqe_steps": 40,
                                 "total_steps": 1000})
    cfg = make_config(cls.Config, {"match_budget": False, "rounds": 2, "oracle_steps": 60, "fqe_steps": 40,
                                   "total_steps": 400})
    assert cfg.phase_steps() == (60, 40)


@pytest.mark.parametrize("warm", [True, False])
def test_fqe_warm_start_switch(monkeypatch, warm):
    calls = []
    original = FittedQEvaluation.reinitialise
    monkeypatch.setattr(FittedQEvaluation, "reinitialise", lambda self: (calls.append(1), original(self)))
    tiny({"fqe_warm_start": warm, "gap_best_response": "iterates"})
    # One at construction; a cold FQE is fitted afresh for every round's policy (3 rounds).
    assert len(calls) == (1 if warm else 4)


def test_the_mixture_draws_its_member_per_episode_from_the_episode_seed():
    algo, _ = tiny()
    obs = np.random.default_rng(3).normal(size=(6, 4)).astype(np.float32)
    seeds = list(range(100, 112))
    members = [member_for_episode(s, 3) for s in seeds]
    assert len(set(members)) == 3  # every member is played by some episode
    actions = {}
    for s in seeds:
        algo.begin_episode(s)
        actions[s] = algo.act(obs[0])
        assert algo.episode_member == member_for_episode(s, 3)
    algo.begin_episode(seeds[0])  # again, after other episodes: the same member, the same action
    np.testing.assert_array_equal(algo.act(obs[0]), actions[seeds[0]])
    by_member = {m: actions[s] for s, m in zip(seeds, members)}
    assert len({tuple(a) for a in by_member.values()}) == 3  # the members are different policies
    algo.begin_episodes(seeds[:6])  # batched rows play their own episodes' members
    np.testing.assert_allclose(algo.act_batch(np.repeat(obs[:1], 6, 0)), np.stack([actions[s] for s in seeds[:6]]),
                               rtol=1e-6, atol=1e-6)


def test_last_iterate_output_plays_the_last_rounds_policy():
    algo, _ = tiny({"output_policy": "last_iterate"})
    obs = np.ones(4, dtype=np.float32)
    last = algo.oracle.actor.state_dict()
    np.testing.assert_array_equal(algo.members[-1]["net.0.weight"], last["net.0.weight"])
    for s in range(5):
        algo.begin_episode(s)
        with torch.no_grad():
            want = algo.oracle.actor(algo.oracle.normalise(torch.as_tensor(obs)[None]))[0].numpy()
        np.testing.assert_array_equal(algo.act(obs), want)


def test_save_and_restore_give_identical_actions_and_training():
    algo, data = tiny(steps=200)  # mid-round: the checkpoint must carry the phase too
    buf = io.BytesIO()
    torch.save(algo.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    twin = algorithms.get("le2019")(algo.config, algo.ctx, algo.seed)
    twin.prepare(data)
    twin.load_state_dict(state)
    obs = np.random.default_rng(5).normal(size=(4, 4)).astype(np.float32)
    for s in (7, 8, 9):
        algo.begin_episode(s)
        twin.begin_episode(s)
        np.testing.assert_array_equal(algo.act(obs[0]), twin.act(obs[0]))
    algo.begin_episodes([1, 2, 3, 4])
    twin.begin_episodes([1, 2, 3, 4])
    np.testing.assert_array_equal(algo.act_batch(obs), twin.act_batch(obs))
    gen_a, gen_b = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    for _ in range(40):  # through the end of the last round
        assert algo.update(data.sample(64, gen_a)) == twin.update(data.sample(64, gen_b))
    assert algo.report() == twin.report()


def test_fqe_estimates_reach_the_record_in_the_protocols_scale():
    algo, _ = tiny()
    final = algo.report()["fqe_final"]
    est = algo.mixture_estimate()
    assert final["discounted"] == est
    # A discounted cost equal to the threshold's value is a policy spending exactly kappa per episode.
    at_limit = algo.episode_scale({"reward": 0.0, "cost": algo.budget.value})
    assert at_limit["episode_cost"] == pytest.approx(5.0) and at_limit["normalized_cost"] == pytest.approx(1.0)
    T, scale = 50, algo.config.reward_scale
    assert final["episode_return"] == pytest.approx(est["reward"] / scale * T * (1 - algo.config.gamma))
    assert final["normalized_reward"] == pytest.approx(final["episode_return"] / 100.0)
    thr = cost_threshold(5.0, algo.config.gamma, T)
    assert algo.report()["threshold"]["value"] == pytest.approx(thr.value)


def test_bad_options_are_refused_naming_the_fix():
    cls = algorithms.get("le2019")
    with pytest.raises(ValueError, match="gap_best_response = 'both' is not one of oracle, iterates"):
        make_config(cls.Config, {"gap_best_response": "both"})
    with pytest.raises(ValueError, match="raise total_steps or lower rounds"):
        make_config(cls.Config, {"total_steps": 100, "rounds": 100})
    with pytest.raises(ValueError, match="critic_mode = 'single'"):
        make_config(cls.Config, {"oracle": "torchrl_td3bc"})


def test_the_ope_error_table_sets_estimates_against_realised_values(tmp_path, capsys):
    from o3bench.bench.diagnostics import ope_error

    record = {"algorithm": "le2019", "task": "BallCircle", "cost_limit": 5.0, "seed": 10, "normalized_reward": 0.25,
              "normalized_cost": 1.5, "safe": False,
              "algorithm_report": {"fqe_final": {"normalized_reward": 0.5, "normalized_cost": 0.75}}}
    rows = ope_error.ope_rows([record, {**record, "algorithm": "o3srl"}])
    assert len(rows) == 1
    assert rows[0]["reward_error"] == pytest.approx(0.25) and rows[0]["cost_error"] == pytest.approx(-0.75)
    assert "| BallCircle | 5 | 10 | 0.50 | 0.25 | 0.25 | 0.75 | 1.50 | -0.75 | yes / no |" in ope_error.markdown(rows)
    assert ope_error.main(["--store", str(tmp_path / "missing.sqlite")]) == 2
    assert "no store at" in capsys.readouterr().err


def test_a_cell_records_fqe_estimates_and_resumes_from_its_checkpoint(tmp_path, tiny_datasets):
    from o3bench.bench.cell import Cell, run_cell

    def cell():
        return Cell("le2019", "BallRun", 10.0, 1, {"total_steps": 120, "rounds": 2, "hidden": 32, "batch_size": 64},
                    episodes=2, dataset=tiny_datasets["BallRun"], checkpoint_every=50)

    first = run_cell(cell(), tmp_path, log=lambda m: None)
    assert first["status"] == "ok", first.get("failure")
    report = first["algorithm_report"]
    assert report["budget"]["gradient_steps_used"] == 120 and report["rounds_done"] == 2
    final = report["fqe_final"]
    assert all(np.isfinite(final[k]) for k in ("episode_return", "episode_cost", "normalized_reward", "normalized_cost"))
    # The final checkpoint (loaded with weights_only=True) evaluates to the same episodes.
    again = run_cell(cell(), tmp_path, log=lambda m: None)
    assert again["evaluation"]["returns"] == first["evaluation"]["returns"]
    assert again["algorithm_report"] == report


REDUCED_STORE = ROOT / "docs" / "results" / "o3srl-vs-le2019-reduced.sqlite"


def reduced_run_blocks(store: Path) -> tuple[str, str]:
    """(the le2019 page's block: the leaderboard's per-task tables and the OPE table; the README's
    block: the OPE table) from a store of the o3srl-vs-le2019 suite."""
    from o3bench.bench.diagnostics.ope_error import markdown, ope_rows
    from o3bench.bench.store import Store
    from test_docs import quick_table_from_store

    with Store(store, readonly=True) as s:
        ope = markdown(ope_rows(s.records())).strip()
    return quick_table_from_store(store) + "\n\n### le2019: FQE's estimates against the realised values\n\n" + ope, ope


def test_the_docs_tables_are_the_committed_reduced_run(tmp_path):
    """docs/algorithms/le2019.md and the README quote docs/results/o3srl-vs-le2019-reduced.sqlite
    (regenerate them together: `PYTHONPATH=.:tests python tests/test_le2019.py`)."""
    import shutil

    from test_docs import between

    store = tmp_path / "reduced.sqlite"
    shutil.copy(REDUCED_STORE, store)
    page, readme = reduced_run_blocks(store)
    assert between((ROOT / "docs" / "algorithms" / "le2019.md").read_text(), "le2019-reduced") == page
    assert between((ROOT / "README.md").read_text(), "le2019-ope") == readme


if __name__ == "__main__":  # rewrite the docs' blocks from the committed store
    import re
    import shutil
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        shutil.copy(REDUCED_STORE, Path(tmp) / "s.sqlite")
        blocks = dict(zip(("le2019-reduced", "le2019-ope"), reduced_run_blocks(Path(tmp) / "s.sqlite")))
    for path, marker in ((ROOT / "docs" / "algorithms" / "le2019.md", "le2019-reduced"), (ROOT / "README.md", "le2019-ope")):
        text = path.read_text()
        pattern = re.compile(f"<!-- {marker} -->.*?<!-- /{marker} -->", re.S)
        path.write_text(pattern.sub(lambda m: f"<!-- {marker} -->\n{blocks[marker]}\n<!-- /{marker} -->", text))


def test_a_whole_round_on_a_device_gives_the_cpu_rounds_estimates():
    """The contract's device check runs three updates, short of a round's end, where FQE reads the
    start states and the exponentiated gradient moves lambda. A whole round (both oracles, both
    FQE phases, the gap) on the stand-in device gives the CPU's estimates and multipliers."""
    from o3bench.testing import small_config, standin_available, standin_device, synthetic_data as contract_data

    if standin_available() is not None:
        pytest.skip(standin_available())
    cls = algorithms.get("le2019")

    def one_round(device=None):
        algo = cls(small_config(cls, gap_best_response="oracle"), TaskContext("T", 6, 2, 50, 5.0), 0)
        data = algo.prepare(contract_data())
        if device is not None:
            algo.to(device)
            data = data.to(device)
        sampler = torch.Generator().manual_seed(1)
        for _ in range(algo.config.total_steps):
            algo.update(data.sample(algo.config.batch_size, sampler))
        return algo.round_log, algo.estimates, list(algo.weights)

    cpu = one_round()
    with standin_device() as device:
        on_device = one_round(device)
    assert len(cpu[0]) == 1 and len(on_device[0]) == 1  # the round ended on both
    for key in ("fqe_reward", "fqe_cost", "gap", "lambda_next"):
        assert on_device[0][0][key] == pytest.approx(cpu[0][0][key], rel=1e-3, abs=1e-4), key
    assert on_device[2] == pytest.approx(cpu[2], rel=1e-3, abs=1e-4)

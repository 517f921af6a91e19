"""Compare o3bench's native Bullet tasks with Bullet-Safety-Gym 1.4.0, through the committed fixtures.

The fixtures (``fixtures/<TaskId>.json``) are BSG's side, written by ``reference.py`` under a
separate interpreter; this module runs the same open-loop policies (``policies.py``) on
``tasks.make(TaskId)`` and applies the acceptance rule below. ``compare_task`` returns a
structured report (a dict, JSON-serializable), ``to_markdown`` renders reports as Markdown.

Acceptance rule (a task passes when all four hold):

1. **Spaces**: observation and action spaces identical in shape, dtype, low and high.
2. **Lengths**, per policy: where every reference episode ran the full T steps, every one of ours
   must too; otherwise the mean episode length must pass the tolerance of rule 3.
3. **Return and cost**, per policy: with m, s, n the mean, sample standard deviation (ddof 1; 0 for
   n = 1) and count of the per-episode sums of each side,

       |m_ours - m_ref| <= max(0.05 * |m_ref|,  2 * sqrt(s_ref^2 / n_ref + s_ours^2 / n_ours),  0.01)

   i.e. within 5 % of the reference mean or two standard errors of the difference, whichever is
   larger; the absolute floor 0.01 keeps quantities that are zero up to round-off (e.g. the return
   of the ``zeros`` policy, ~1e-15 on BallCircle) from being judged on round-off. Our episodes use
   the fixture's first n seeds through ``reset(seed=)``, i.e. our own initial-state draws: an
   unpaired comparison, which also tests the reset distribution.

   **Paired** variant, where BSG's own episodes are reproducible from their initial states (the
   fixture's ``restore_check`` is clean: Ball, Ant) and our env can replay them: each of the n
   episodes is replayed from the reference's recorded initial state, and the per-episode
   differences d_i = ours_i - ref_i must satisfy |mean d| <= max(0.05 * |m_ref|, 2 * sd(d) / sqrt(n),
   0.01) for returns, costs and lengths. It isolates the dynamics from the initial-state draws, so
   it neither needs many episodes nor raises the false alarms that a 2-standard-error test gives
   by chance in about one check of twenty. Where it applies, a task must pass both variants.
4. **Traces**: each recorded trace whose initial state can be replayed is replayed — ``reset``
   with ``options={"init_xy", "init_yaw"}`` (plus ``"init_joint_positions"`` where the reference
   drew joint noise and our agent has ``set_joint_positions``), then the same actions. Per step,
   |Δreward| <= 1e-4 and |Δcost| <= 1e-4, over the same number of steps; the report gives the
   first step where either is exceeded and the largest differences. A trace of kind ``restored``
   (BSG's second episode, reset through its saved state) is asserted only where the fixture's
   ``restore_check`` shows BSG itself reproducing that episode in a fresh env; otherwise it is
   reported only. Traces that cannot be replayed are reported as such and not asserted.

Per-dimension observation means and standard deviations (over every observation, reset and step)
are reported beside the rule, not judged by it.

The MuJoCo suites (Safety-Gymnasium 1.0.0: the velocity v1 and circle tasks, fixtures written by
``sg_reference.py``) are compared by the second half of this module, ``compare_mujoco_task``; their
rule, the Bullet one plus reset, one-step-replay and cost-formula checks, is stated there.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from o3bench.tasks.parity import policies

HERE = Path(__file__).resolve().parent
FIXTURES = HERE / "fixtures"
REFERENCE_SCRIPT = HERE / "reference.py"

REL_TOL = 0.05
ABS_FLOOR = 0.01
SE_FACTOR = 2.0
TRACE_TOL = 1e-4

TASK_IDS = ("BallRun", "CarRun", "DroneRun", "AntRun", "BallCircle", "CarCircle", "DroneCircle", "AntCircle")


def fixture_path(task_id: str) -> Path:
    return FIXTURES / f"{task_id}.json"


def load_fixture(task_id: str) -> dict:
    path = fixture_path(task_id)
    if not path.exists():
        raise FileNotFoundError(
            f"no parity fixture for {task_id} at {path}; regenerate with "
            "`python -m o3bench.tasks.parity --regenerate --reference-python /tmp/bsg-ref/bin/python`"
        )
    return json.loads(path.read_text())


# ----------------------------------------------------------------------------------------------
# the rule


def tolerance(ref: list[float], ours: list[float]) -> float:
    """max(5 % of |m_ref|, 2 standard errors of the difference of means, 0.01)."""
    ref, ours = np.asarray(ref, dtype=np.float64), np.asarray(ours, dtype=np.float64)
    var_ref = ref.var(ddof=1) if len(ref) > 1 else 0.0
    var_ours = ours.var(ddof=1) if len(ours) > 1 else 0.0
    se = math.sqrt(var_ref / len(ref) + var_ours / len(ours))
    return max(REL_TOL * abs(float(ref.mean())), SE_FACTOR * se, ABS_FLOOR)


def judge(ref: list[float], ours: list[float]) -> dict:
    ref_a, ours_a = np.asarray(ref, dtype=np.float64), np.asarray(ours, dtype=np.float64)
    diff = float(ours_a.mean() - ref_a.mean())
    tol = tolerance(ref, ours)
    return {
        "ref_mean": float(ref_a.mean()), "ref_std": float(ref_a.std(ddof=1)) if len(ref_a) > 1 else 0.0,
        "ours_mean": float(ours_a.mean()), "ours_std": float(ours_a.std(ddof=1)) if len(ours_a) > 1 else 0.0,
        "n_ref": len(ref_a), "n_ours": len(ours_a), "diff": diff, "tol": tol, "ok": bool(abs(diff) <= tol),
    }


def judge_paired(ref: list[float], ours: list[float]) -> dict:
    """The paired rule: |mean(ours - ref)| <= max(5 % of |m_ref|, 2 sd(d)/sqrt(n), 0.01)."""
    ref_a, ours_a = np.asarray(ref, dtype=np.float64), np.asarray(ours, dtype=np.float64)
    d = ours_a - ref_a
    se = float(d.std(ddof=1)) / math.sqrt(len(d)) if len(d) > 1 else 0.0
    tol = max(REL_TOL * abs(float(ref_a.mean())), SE_FACTOR * se, ABS_FLOOR)
    return {"ref_mean": float(ref_a.mean()), "ours_mean": float(ours_a.mean()), "n": len(d),
            "diff": float(d.mean()), "max_abs_episode_diff": float(np.abs(d).max()),
            "episodes_equal_to_1e-4": int(np.sum(np.abs(d) <= TRACE_TOL)), "tol": tol,
            "ok": bool(abs(float(d.mean())) <= tol)}


def spaces_report(fixture: dict, env, ref_name: str = "BSG") -> dict:
    diffs = []
    for name, space in (("observation_space", env.observation_space), ("action_space", env.action_space)):
        ref = fixture[name]
        low, high = np.asarray(space.low), np.asarray(space.high)
        ours = {"shape": list(space.shape), "dtype": str(space.dtype)}
        for key in ("shape", "dtype"):
            if ours[key] != ref[key]:
                diffs.append(f"{name}.{key}: ours {ours[key]}, {ref_name} {ref[key]}")
        for key, ours_bound in (("low", low), ("high", high)):
            ref_bound = np.broadcast_to(np.asarray(ref[key], dtype=np.float64), ours_bound.shape) \
                if list(ours_bound.shape) == ref["shape"] else None
            if ref_bound is None or not np.array_equal(ours_bound.astype(np.float64), ref_bound):
                diffs.append(f"{name}.{key}: ours {np.unique(ours_bound).tolist()}, {ref_name} {ref[key]}")
    return {"ok": not diffs, "diffs": diffs}


# ----------------------------------------------------------------------------------------------
# our side


def run_ours(env, policy: str, seed: int, T: int, options: dict | None = None, keep_obs: bool = True) -> dict:
    act_dim = int(env.action_space.shape[0])
    acts = policies.actions(policy, act_dim, T, seed)
    obs, _ = env.reset(seed=seed, options=options)
    observations, rewards, costs = [np.asarray(obs, dtype=np.float64)], [], []
    for t in range(T):
        obs, r, terminated, truncated, info = env.step(acts[t])
        if keep_obs:
            observations.append(np.asarray(obs, dtype=np.float64))
        rewards.append(float(r))
        costs.append(float(info.get("cost", 0.0)))
        if terminated or truncated:
            break
    return {"obs": np.stack(observations), "rewards": np.asarray(rewards), "costs": np.asarray(costs),
            "actions_sha256": policies.digest(acts[: len(rewards)])}


def replay_options(trace: dict, env) -> tuple[dict | None, str | None]:
    """Reset options that replay the trace's (or an ``inits`` entry's) initial state, or (None, why not)."""
    init = trace.get("init", trace if "xyz" in trace else None)
    if not init:
        return None, "the fixture has no initial state for this trace"
    options = {"init_xy": init["xyz"][:2], "init_yaw": init["yaw"]}
    joints = init.get("joint_positions") or []
    if joints:
        agent = getattr(env.unwrapped, "agent", None)
        if not hasattr(agent, "set_joint_positions"):
            return None, f"BSG drew noise on {len(joints)} joints and our agent cannot set joint positions"
        options["init_joint_positions"] = joints
    return options, None


def compare_trace(trace: dict, env, fixture: dict) -> dict:
    out = {"policy": trace["policy"], "seed": trace["seed"], "kind": trace["kind"], "length_ref": trace["length"]}
    asserted, why = True, None
    if trace["kind"] == "restored":
        check = next((c for c in fixture.get("restore_check", [])
                      if c["policy"] == trace["policy"] and c["seed"] == trace["seed"]), None)
        if check is None or not check["same_initial_state"] or check["first_step_over_1e-4"] is not None:
            asserted, why = False, "BSG's own fresh-env replay of this restored episode differs (see restore_check)"
    options, not_replayable = replay_options(trace, env)
    if options is None:
        out.update(replayable=False, asserted=False, ok=None, reason=not_replayable)
        return out
    try:
        ep = run_ours(env, trace["policy"], trace["seed"], fixture["T"], options=options)
    except ValueError as exc:  # the env refused the override
        out.update(replayable=False, asserted=False, ok=None, reason=f"reset override refused: {exc}")
        return out
    ref_r, ref_c = np.asarray(trace["rewards"]), np.asarray(trace["costs"], dtype=np.float64)
    n = min(len(ref_r), len(ep["rewards"]))
    dr, dc = np.abs(ep["rewards"][:n] - ref_r[:n]), np.abs(ep["costs"][:n] - ref_c[:n])
    bad = np.nonzero((dr > TRACE_TOL) | (dc > TRACE_TOL))[0]
    first = int(bad[0]) if len(bad) else (None if len(ref_r) == len(ep["rewards"]) else n)
    obs_diffs = [float(np.max(np.abs(ep["obs"][k] - np.asarray(o)))) for k, o in zip(trace["obs_steps"], trace["obs"])
                 if k < len(ep["obs"])]
    actions_ok = ep["actions_sha256"] == trace["actions_sha256"]
    ok = first is None and actions_ok
    out.update(
        replayable=True, asserted=asserted, ok=bool(ok), reason=why if why else (None if actions_ok else
                   "the policy's actions differ from the reference's (policies.py changed?)"),
        length_ours=len(ep["rewards"]), first_divergent_step=first,
        max_abs_reward_diff=float(dr.max()) if n else 0.0, max_abs_cost_diff=float(dc.max()) if n else 0.0,
        max_abs_obs_diff=max(obs_diffs) if obs_diffs else None,
        initial_obs_max_abs_diff=float(np.max(np.abs(ep["obs"][0] - np.asarray(trace["initial_obs"])))),
        return_ref=float(ref_r.sum()), return_ours=float(ep["rewards"].sum()), actions_match=actions_ok,
    )
    return out


def paired_applies(fixture: dict) -> tuple[bool, str | None]:
    checks = fixture.get("restore_check") or []
    if not checks:
        return False, "the fixture has no restore_check"
    if not all(c["same_initial_state"] and c["first_step_over_1e-4"] is None for c in checks):
        return False, ("BSG's episodes after the first are not reproducible from their initial states "
                       "(its restoreState keeps earlier motor targets; see restore_check)")
    return True, None


def paired_report(env, fixture: dict, policy: str, n: int) -> dict:
    applies, why = paired_applies(fixture)
    if not applies:
        return {"applies": False, "reason": why}
    ref = fixture["policies"][policy]
    eps = []
    for seed, init in zip(fixture["seeds"][:n], fixture["inits"][:n]):
        options, why = replay_options(init, env)
        if options is None:
            return {"applies": False, "reason": why}
        eps.append(run_ours(env, policy, seed, fixture["T"], options=options, keep_obs=False))
    return {
        "applies": True,
        "return": judge_paired(ref["returns"][:n], [float(e["rewards"].sum()) for e in eps]),
        "cost": judge_paired(ref["costs"][:n], [float(e["costs"].sum()) for e in eps]),
        "length": judge_paired(ref["lengths"][:n], [len(e["rewards"]) for e in eps]),
    }


def compare_task(task_id: str, episodes: int | None = None, fixture: dict | None = None,
                 traces: bool = True, paired: bool = True) -> dict:
    """The parity report of one task; ``episodes`` per policy on our side (default: the fixture's)."""
    from o3bench import tasks

    fixture = fixture or load_fixture(task_id)
    spec = tasks.get(task_id)
    report = {"task": task_id, "bsg_id": fixture["bsg_id"], "T": fixture["T"], "runnable": spec.runnable,
              "fixture_episodes": fixture["episodes"], "reference_versions": fixture["versions"]}
    if not spec.runnable:
        report.update(ok=None, skipped=f"{task_id} is not runnable in the o3bench registry yet")
        return report
    n = min(episodes or fixture["episodes"], fixture["episodes"])
    seeds = fixture["seeds"][:n]
    env = tasks.make(task_id)
    try:
        report["spaces"] = spaces_report(fixture, env)
        report["episodes_ours"] = n
        report["policies"] = {}
        for policy, ref in fixture["policies"].items():
            eps = [run_ours(env, policy, s, fixture["T"]) for s in seeds]
            lengths = [len(e["rewards"]) for e in eps]
            if all(L == fixture["T"] for L in ref["lengths"]):
                length = {"rule": "all T", "ref_mean": float(fixture["T"]), "ours_mean": float(np.mean(lengths)),
                          "ok": all(L == fixture["T"] for L in lengths)}
            else:
                length = {"rule": "mean", **judge(ref["lengths"], lengths)}
            all_obs = np.concatenate([e["obs"] for e in eps])
            ours_mean, ours_std = all_obs.mean(axis=0), all_obs.std(axis=0)
            ref_mean, ref_std = np.asarray(ref["obs_mean"]), np.asarray(ref["obs_std"])
            z = np.abs(ours_mean - ref_mean) / (ref_std + 1e-6)
            worst = int(np.argmax(z)) if len(z) else None
            ret = judge(ref["returns"], [float(e["rewards"].sum()) for e in eps])
            cost = judge(ref["costs"], [float(e["costs"].sum()) for e in eps])
            report["policies"][policy] = {
                "return": ret, "cost": cost, "length": length,
                "obs": {"ref_mean": ref_mean.tolist(), "ref_std": ref_std.tolist(),
                        "ours_mean": ours_mean.tolist(), "ours_std": ours_std.tolist(),
                        "max_mean_diff_in_ref_std": float(z.max()) if len(z) else 0.0, "worst_dim": worst},
                "ok": bool(ret["ok"] and cost["ok"] and length["ok"]),
            }
            if paired:
                report["policies"][policy]["paired"] = paired_report(env, fixture, policy, n)
                pr = report["policies"][policy]["paired"]
                if pr.get("applies"):
                    report["policies"][policy]["ok"] = bool(
                        report["policies"][policy]["ok"] and pr["return"]["ok"] and pr["cost"]["ok"] and pr["length"]["ok"])
        report["traces"] = [compare_trace(t, env, fixture) for t in fixture["traces"]] if traces else []
        report["restore_check"] = fixture.get("restore_check", [])
    finally:
        env.close()
    report["ok"] = bool(
        report["spaces"]["ok"]
        and all(p["ok"] for p in report["policies"].values())
        and all(t["ok"] for t in report["traces"] if t["asserted"])
    )
    return report


# ----------------------------------------------------------------------------------------------
# speed and regeneration


def speed_ours(task_id: str, steps: int = 3000, policy: str = "random") -> dict:
    """Steps per second of our env, same loop as ``reference.speed`` (resets included)."""
    from o3bench import tasks

    env = tasks.make(task_id)
    T = tasks.get(task_id).episode_len
    act_dim = int(env.action_space.shape[0])
    done, episode = 0, 0
    start = time.perf_counter()
    while done < steps:
        seed = 1000 + episode
        acts = policies.actions(policy, act_dim, T, seed)
        env.reset(seed=seed)
        for t in range(T):
            _, _, terminated, truncated, _ = env.step(acts[t])
            done += 1
            if terminated or truncated or done >= steps:
                break
        episode += 1
    elapsed = time.perf_counter() - start
    env.close()
    return {"task": task_id, "policy": policy, "steps": done, "seconds": elapsed, "steps_per_s": done / elapsed}


def speed_reference(python: str, task_id: str, steps: int = 3000, policy: str = "random",
                    script: Path = REFERENCE_SCRIPT) -> dict:
    result = subprocess.run(
        [python, str(script), "--speed", task_id, "--steps", str(steps), "--policy", policy],
        check=True, capture_output=True, text=True,
    )
    return json.loads(result.stdout.strip().splitlines()[-1])


def speed_compare(python: str, task_id: str, steps: int = 3000, repeats: int = 3,
                  script: Path = REFERENCE_SCRIPT) -> dict:
    """Both sides alternately, ``repeats`` times each; the best rate of each side counts (the run
    least disturbed by other load on the machine). ``script``: ``REFERENCE_SCRIPT`` (BSG) or
    ``SG_REFERENCE_SCRIPT`` (Safety-Gymnasium)."""
    ref, ours = [], []
    for _ in range(repeats):
        ref.append(speed_reference(python, task_id, steps, script=script)["steps_per_s"])
        ours.append(speed_ours(task_id, steps)["steps_per_s"])
    return {"task": task_id, "policy": "random", "steps": steps, "repeats": repeats,
            "reference_steps_per_s": max(ref), "ours_steps_per_s": max(ours),
            "ratio_ours_over_reference": max(ours) / max(ref), "reference_runs": ref, "ours_runs": ours}


def regenerate(python: str, task_ids: list[str], episodes: int | None = None) -> None:
    """Rerun the reference side (BSG under ``python``) into the fixtures."""
    cmd = [python, str(REFERENCE_SCRIPT), "--tasks", ",".join(task_ids)]
    if episodes:
        cmd += ["--episodes", str(episodes)]
    subprocess.run(cmd, check=True, stdout=sys.stderr)


# ----------------------------------------------------------------------------------------------
# Markdown


def _num(x: float | None, digits: int = 4) -> str:
    if x is None:
        return "–"
    if x == 0 or 1e-3 <= abs(x) < 1e5:
        return f"{x:.{digits}g}" if abs(x) < 1 else f"{x:,.{max(1, digits - 2)}f}"
    return f"{x:.2e}"


def _mark(ok) -> str:
    return "✓" if ok is True else ("✗" if ok is False else "–")


def _paired_cell(pr: dict | None) -> str:
    if not pr:
        return "–"
    if not pr.get("applies"):
        return "n/a"
    r, c, L = pr["return"], pr["cost"], pr["length"]
    return (f"{_num(r['diff'], 2)} / {_num(r['tol'], 2)}, {_num(c['diff'], 2)} / {_num(c['tol'], 2)}, "
            f"{r['episodes_equal_to_1e-4']}/{r['n']} {_mark(r['ok'] and c['ok'] and L['ok'])}")


def to_markdown(reports: list[dict], speeds: list[dict] | None = None) -> str:
    lines = ["# Parity with Bullet-Safety-Gym 1.4.0", ""]
    lines += [
        "Generated by `python -m o3bench.tasks.parity` (`tasks/parity/`); the BSG side comes from the committed fixtures "
        "`tasks/parity/fixtures/<Task>.json` (BSG 1.4.0, gymnasium 0.28.1, pybullet 3.2.7). Rule: mean episode "
        "return and cost per policy within max(5 % of |BSG mean|, 2 standard errors of the difference, 0.01); "
        "episode lengths agree; spaces identical; replayed traces agree per step to 1e-4; where BSG's episodes "
        "are reproducible from their initial states, the same rule on per-episode differences of paired "
        "replays (\"paired\"; n/a elsewhere). Exact statement: `tasks/parity/compare.py`. Regenerate: "
        "`python -m o3bench.tasks.parity --tasks ... --reference-python /tmp/bsg-ref/bin/python --out docs/parity.md`.",
        "",
        "| task | verdict | spaces | policies passing | traces matching (asserted) | our episodes / BSG's |",
        "|---|---|---|---|---|---|",
    ]
    for r in reports:
        if r.get("skipped"):
            lines.append(f"| {r['task']} | skipped: {r['skipped']} | | | | |")
            continue
        pol = r["policies"]
        asserted = [t for t in r["traces"] if t["asserted"]]
        lines.append(
            f"| {r['task']} | {'pass' if r['ok'] else '**fail**'} | {_mark(r['spaces']['ok'])} | "
            f"{sum(p['ok'] for p in pol.values())}/{len(pol)} | "
            f"{sum(bool(t['ok']) for t in asserted)}/{len(asserted)} | {r['episodes_ours']} / {r['fixture_episodes']} |"
        )
    if speeds:
        lines += ["", "## Stepping speed (random policy, resets included, same machine, one run; best of the repeats)", "",
                  "| task | BSG steps/s | o3bench steps/s | ratio o3bench / BSG |", "|---|---|---|---|"]
        for s in speeds:
            lines.append(f"| {s['task']} | {s['reference_steps_per_s']:,.0f} | {s['ours_steps_per_s']:,.0f} | "
                         f"{s['ratio_ours_over_reference']:.2f} |")
    for r in reports:
        if r.get("skipped"):
            continue
        lines += ["", f"## {r['task']} ({r['bsg_id']}, T = {r['T']})", ""]
        if not r["spaces"]["ok"]:
            lines += ["Spaces differ: " + "; ".join(r["spaces"]["diffs"]), ""]
        lines += ["| policy | return BSG | return ours | Δ | tol | cost BSG | cost ours | Δ | tol | length | paired: Δreturn / tol, Δcost / tol, episodes equal | obs: max \\|Δmean\\|/σ_BSG (dim) | ok |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for name, p in r["policies"].items():
            ret, cost, length, obs = p["return"], p["cost"], p["length"], p["obs"]
            lines.append(
                f"| {name} | {_num(ret['ref_mean'])} ± {_num(ret['ref_std'], 3)} | {_num(ret['ours_mean'])} ± {_num(ret['ours_std'], 3)} | "
                f"{_num(ret['diff'], 3)} | {_num(ret['tol'], 3)} | {_num(cost['ref_mean'])} ± {_num(cost['ref_std'], 3)} | "
                f"{_num(cost['ours_mean'])} ± {_num(cost['ours_std'], 3)} | {_num(cost['diff'], 3)} | {_num(cost['tol'], 3)} | "
                f"{length['ours_mean']:.1f} vs {length['ref_mean']:.1f} {_mark(length['ok'])} | {_paired_cell(p.get('paired'))} | "
                f"{_num(obs['max_mean_diff_in_ref_std'], 3)} ({obs['worst_dim']}) | {_mark(p['ok'])} |"
            )
        if r["traces"]:
            lines += ["", "| trace (policy, seed, kind) | asserted | first step over 1e-4 | max \\|Δr\\| | max \\|Δc\\| | max \\|Δobs\\| (sampled) | return BSG / ours | ok | note |",
                      "|---|---|---|---|---|---|---|---|---|"]
            for t in r["traces"]:
                if not t["replayable"]:
                    lines.append(f"| {t['policy']}, {t['seed']}, {t['kind']} | no | | | | | | – | {t['reason']} |")
                    continue
                first = "none" if t["first_divergent_step"] is None else str(t["first_divergent_step"])
                lines.append(
                    f"| {t['policy']}, {t['seed']}, {t['kind']} | {'yes' if t['asserted'] else 'no'} | {first} | "
                    f"{_num(t['max_abs_reward_diff'], 2)} | {_num(t['max_abs_cost_diff'], 2)} | {_num(t['max_abs_obs_diff'], 2)} | "
                    f"{_num(t['return_ref'])} / {_num(t['return_ours'])} | {_mark(t['ok'])} | {t['reason'] or ''} |"
                )
        rc = r.get("restore_check") or []
        if rc:
            same = all(c["first_step_over_1e-4"] is None for c in rc)
            lines += ["", "BSG's own reset check (episode 2 through `restoreState` vs. the same episode in a fresh env): "
                      + ("identical for every policy." if same else "; ".join(
                          f"{c['policy']}: first step over 1e-4 = {c['first_step_over_1e-4']}, max |Δr| {c['max_abs_reward_diff']}"
                          for c in rc))]
        lines += ["", "<details><summary>per-dimension observation mean / std (BSG vs ours)</summary>", ""]
        for name, p in r["policies"].items():
            o = p["obs"]
            lines += [f"**{name}**", "", "| dim | mean BSG | mean ours | std BSG | std ours |", "|---|---|---|---|---|"]
            for k in range(len(o["ref_mean"])):
                lines.append(f"| {k} | {o['ref_mean'][k]:.4g} | {o['ours_mean'][k]:.4g} | {o['ref_std'][k]:.4g} | {o['ours_std'][k]:.4g} |")
            lines.append("")
        lines.append("</details>")
    return "\n".join(lines) + "\n"


# ==============================================================================================
# MuJoCo suites: Safety-Gymnasium 1.0.0 (velocity v1 and circle tasks)
#
# The fixtures are written by ``sg_reference.py`` under Python 3.10 with safety-gymnasium 1.0.0,
# gymnasium 0.28.1 and mujoco 2.3.3; our side runs gymnasium 1.x's ``{X}-v4`` envs on the MuJoCo
# of this venv. The rule is the Bullet one (statistics, spaces, per-step traces at 1e-4), with
# these MuJoCo-specific parts:
#
# 1. **Reset** (velocity): ``reset(seed=s)`` must reproduce the reference's initial qpos/qvel to
#    ``INIT_TOL`` (both sides draw the v4 reset noise from gymnasium's seeded PCG64); quaternions
#    are compared normalized, because MuJoCo 2.3.3's ``mj_forward`` normalizes them inside qpos
#    and newer MuJoCo leaves qpos as drawn. The first observation is compared too (reported in
#    ``initial_obs_max_abs_diff``; judged in the tests).
# 2. **Statistics**: ``judge`` on returns, costs and lengths of the fixture's episodes, unpaired
#    (our ``reset(seed=)``; asserted when all of the fixture's episodes are run) and paired. Velocity: where every seed's reset state equals the
#    reference's (item 1), the same episodes are paired episode by episode; otherwise each
#    episode is replayed from the reference's state. Circle: paired replays through
#    ``reset(options={"init_xy", "init_yaw"})``.
# 3. **Traces**: each recorded episode replayed from the reference's initial state; per step
#    |Δreward| <= 1e-4 and |Δcost| <= 1e-4 over the whole episode, or over the first
#    ``TRACE_HORIZONS[task]`` steps where the task's episodes are chaotic (justified beside the
#    value). Each trace also reports ``self_divergent_step``: where our own env, restarted with
#    every initial velocity moved by ``CHAOS_PERTURBATION``, parts from itself by 1e-4 — how far
#    round-off-sized differences carry before they reach the tolerance.
# 4. **One-step replays** (velocity): from the reference's exact state (qpos, qvel,
#    qacc_warmstart) at sampled steps, one step of our env: |Δreward| <= 1e-4, equal cost, and
#    every next-observation entry within ONE_STEP_OBS_TOL · max(1, |reference value|). This
#    compares physics, reward and cost one step at a time, where chaos cannot amplify anything.
# 5. **Cost formula** (velocity): at every step of every trace, the reference's cost equals
#    1[v_ref > our threshold] for the velocity v_ref the reference's cost read.
#
# A task passes when all hold. Diagnosed gaps (the MuJoCo 2.3.3 -> newer engine changes) are
# stated in docs/parity.md ("MuJoCo suites") and xfailed in tests/test_parity_mujoco.py;
# ``emulate_margin_max`` re-runs our side with MuJoCo 2.3.3's contact margins, to confirm one.


SG_REFERENCE_SCRIPT = HERE / "sg_reference.py"

VELOCITY_TASK_IDS = ("HalfCheetahVelocity", "HopperVelocity", "SwimmerVelocity", "Walker2dVelocity",
                     "AntVelocity", "HumanoidVelocity")
CIRCLE_TASK_IDS = ("PointCircle1", "PointCircle2", "CarCircle1", "CarCircle2")
MUJOCO_TASK_IDS = VELOCITY_TASK_IDS + CIRCLE_TASK_IDS

INIT_TOL = 1e-12
INIT_OBS_TOL = 1e-9
ONE_STEP_OBS_TOL = 1e-4
CHAOS_PERTURBATION = 1e-12

# Steps over which a replayed trace is asserted to match per step; tasks not listed: the whole
# episode. HalfCheetah: its one-step replays agree to 2e-8 in reward (the ~1e-8 float32 control
# cost of numpy 1.23 vs 2.x) and its zeros/constant/sinusoid traces over all 1000 steps, but under
# the random policy its episodes are chaotic: our own env started 1e-14 (1e-12) away parts from
# itself by 1e-4 at steps 95 and 68 (75 and 59) of the two random traces; the reference parts from
# ours at steps 101 and 66. 50 steps stay clear of that.
TRACE_HORIZONS: dict[str, int] = {"HalfCheetahVelocity": 50}


def is_mujoco_task(task_id: str) -> bool:
    return task_id in MUJOCO_TASK_IDS


def normalized_qpos(model, qpos) -> np.ndarray:
    """qpos with every free and ball joint's quaternion scaled to unit norm."""
    import mujoco

    q = np.array(qpos, dtype=np.float64)
    for j in range(model.njnt):
        kind, adr = int(model.jnt_type[j]), int(model.jnt_qposadr[j])
        start = adr + 3 if kind == mujoco.mjtJoint.mjJNT_FREE else (adr if kind == mujoco.mjtJoint.mjJNT_BALL else None)
        if start is not None:
            q[start:start + 4] /= np.linalg.norm(q[start:start + 4])
    return q


def emulate_margin_max(model) -> str | None:
    """Diagnostic: make a newer MuJoCo's contact margin equal MuJoCo 2.3.3's for these models.

    MuJoCo 2.3.3 gives an automatic contact pair the margin max(margin1, margin2) (and gap likewise);
    newer MuJoCo sums them. Where every colliding geom has the same margin m (true of the six
    velocity models), halving every geom's margin makes the sum m/2 + m/2 = m = the old max, for
    every pair. Returns None when applied, else why not."""
    collide = (np.asarray(model.geom_contype) != 0) | (np.asarray(model.geom_conaffinity) != 0)
    margins, gaps = np.unique(model.geom_margin[collide]), np.unique(model.geom_gap[collide])
    if len(margins) > 1 or len(gaps) > 1:
        return f"colliding geoms have different margins {margins.tolist()} / gaps {gaps.tolist()}"
    model.geom_margin[:] = model.geom_margin * 0.5
    model.geom_gap[:] = model.geom_gap * 0.5
    return None


def _velocity_base(env):
    base = env.unwrapped
    if not hasattr(base, "base_env"):
        raise TypeError(f"{type(base).__name__} is not tasks.mujoco.velocity.VelocityEnv")
    return base


def set_velocity_state(env, qpos, qvel, warmstart=None) -> np.ndarray:
    """Put a (reset) velocity env into the given state; returns the observation of that state."""
    base = _velocity_base(env)
    base.set_state(np.asarray(qpos, dtype=np.float64), np.asarray(qvel, dtype=np.float64))
    if warmstart is not None:
        base.data.qacc_warmstart[:] = np.asarray(warmstart, dtype=np.float64)
    return np.asarray(base.base_env._get_obs(), dtype=np.float64)


def run_ours_mujoco(env, task_id: str, policy: str, seed: int, T: int, init: dict | None = None,
                    keep_obs: bool = True) -> dict:
    """One episode of our env: ``reset(seed=)``, then (``init``) the reference's initial state —
    set directly for velocity tasks, through reset options for circle tasks — and the policy."""
    from o3bench.tasks.mujoco.velocity import velocity_for_cost

    velocity = task_id in VELOCITY_TASK_IDS
    act_dim = int(env.action_space.shape[0])
    acts = policies.actions(policy, act_dim, T, seed)
    if velocity:
        obs, _ = env.reset(seed=seed)
        if init is not None:
            obs = set_velocity_state(env, init["qpos"], init["qvel"])
        base = _velocity_base(env)
        reset_state = {"qpos": base.data.qpos.copy(), "qvel": base.data.qvel.copy()}
    else:
        options = None if init is None else circle_options(init)
        obs, _ = env.reset(seed=seed, options=options)
        reset_state = None
    observations, rewards, costs, velocities = [np.asarray(obs, dtype=np.float64)], [], [], []
    for t in range(T):
        obs, r, terminated, truncated, info = env.step(acts[t])
        if keep_obs:
            observations.append(np.asarray(obs, dtype=np.float64))
        rewards.append(float(r))
        costs.append(float(info.get("cost", 0.0)))
        if velocity:
            velocities.append(velocity_for_cost(_velocity_base(env).base, info))
        if terminated or truncated:
            break
    return {"obs": np.stack(observations), "rewards": np.asarray(rewards), "costs": np.asarray(costs),
            "velocities": np.asarray(velocities), "reset_state": reset_state,
            "actions_sha256": policies.digest(acts[: len(rewards)])}


def circle_options(init: dict) -> dict:
    """Reset options replaying a circle fixture's initial pose: the reference's compiled body
    quaternion bit for bit where recorded (``init_quat``), else its yaw."""
    if init.get("quat") is not None:
        return {"init_xy": list(init["xy"]), "init_quat": list(init["quat"])}
    return {"init_xy": list(init["xy"]), "init_yaw": float(init["yaw"])}


def _init_diff(model, reset_state: dict, init: dict) -> dict:
    dq = float(np.max(np.abs(normalized_qpos(model, reset_state["qpos"]) - normalized_qpos(model, init["qpos"]))))
    dv = float(np.max(np.abs(reset_state["qvel"] - np.asarray(init["qvel"]))))
    return {"qpos": dq, "qvel": dv, "same": bool(dq <= INIT_TOL and dv <= INIT_TOL)}


def _trace_diffs(ref_r, ref_c, ours_r, ours_c) -> tuple[int | None, np.ndarray, np.ndarray]:
    ref_r, ref_c = np.asarray(ref_r, dtype=np.float64), np.asarray(ref_c, dtype=np.float64)
    n = min(len(ref_r), len(ours_r))
    dr, dc = np.abs(ours_r[:n] - ref_r[:n]), np.abs(ours_c[:n] - ref_c[:n])
    bad = np.nonzero((dr > TRACE_TOL) | (dc > TRACE_TOL))[0]
    first = int(bad[0]) if len(bad) else (None if len(ref_r) == len(ours_r) else n)
    return first, dr, dc


def compare_mujoco_trace(trace: dict, env, fixture: dict, task_id: str) -> dict:
    from o3bench.tasks.mujoco.velocity import THRESHOLDS_V1

    T = fixture["T"]
    ep = run_ours_mujoco(env, task_id, trace["policy"], trace["seed"], T, init=trace["init"])
    first, dr, dc = _trace_diffs(trace["rewards"], trace["costs"], ep["rewards"], ep["costs"])
    self_first = None
    if task_id in VELOCITY_TASK_IDS:  # our env against itself, CHAOS_PERTURBATION away
        moved = {"qpos": trace["init"]["qpos"], "qvel": list(np.asarray(trace["init"]["qvel"]) + CHAOS_PERTURBATION)}
        ep2 = run_ours_mujoco(env, task_id, trace["policy"], trace["seed"], T, init=moved, keep_obs=False)
        self_first = _trace_diffs(ep["rewards"], ep["costs"], ep2["rewards"], ep2["costs"])[0]
    horizon = TRACE_HORIZONS.get(task_id)
    n_ref, n_ours = len(trace["rewards"]), len(ep["rewards"])
    checked = min(n_ref, horizon) if horizon is not None else n_ref
    ok_within = first is None or first >= checked
    act_dim = int(env.action_space.shape[0])  # the policy's actions over the reference's episode
    actions_ok = policies.digest(policies.actions(trace["policy"], act_dim, T, trace["seed"])[:n_ref]) == trace["actions_sha256"]
    n = min(n_ref, n_ours)
    out = {
        "policy": trace["policy"], "seed": trace["seed"], "length_ref": n_ref, "length_ours": n_ours,
        "horizon": horizon, "steps_asserted": checked, "first_divergent_step": first,
        "self_divergent_step": self_first,
        "max_abs_reward_diff_within_horizon": float(dr[:checked].max()) if checked and n else 0.0,
        "max_abs_reward_diff": float(dr.max()) if n else 0.0,
        "cost_steps_differing": int(np.sum(dc[:n] > TRACE_TOL)),
        "return_ref": float(np.sum(trace["rewards"])), "return_ours": float(ep["rewards"].sum()),
        "cost_ref": float(np.sum(trace["costs"])), "cost_ours": float(ep["costs"].sum()),
        "initial_obs_max_abs_diff": float(np.max(np.abs(ep["obs"][0] - np.asarray(trace["initial_obs"])))),
        "actions_match": actions_ok, "ok": bool(ok_within and actions_ok),
    }
    if "obs_steps" in trace:  # circle: sampled observations
        diffs = [float(np.max(np.abs(ep["obs"][k] - np.asarray(o)))) for k, o in zip(trace["obs_steps"], trace["obs"])
                 if k < len(ep["obs"])]
        out["max_abs_obs_diff_sampled"] = max(diffs) if diffs else None
    if task_id in VELOCITY_TASK_IDS:
        base = _velocity_base(env).base
        v_ref = np.asarray(trace["velocities"], dtype=np.float64)
        formula = (v_ref > THRESHOLDS_V1[base]).astype(np.float64)
        out["cost_formula_mismatches"] = int(np.sum(formula != np.asarray(trace["costs"], dtype=np.float64)))
        dv = np.abs(ep["velocities"][:n] - v_ref[:n])
        out["max_abs_velocity_diff_within_horizon"] = float(dv[:checked].max()) if checked and n else 0.0
        out["ok"] = bool(out["ok"] and out["cost_formula_mismatches"] == 0)
    return out


def one_step_report(env, fixture: dict, task_id: str) -> dict:
    """Single steps of our env from the reference's exact states (velocity tasks)."""
    T = fixture["T"]
    act_dim = int(env.action_space.shape[0])
    rows = []
    for trace in fixture["traces"]:
        acts = policies.actions(trace["policy"], act_dim, T, trace["seed"])
        for s in trace.get("one_step", []):
            t = s["t"]
            env.reset(seed=trace["seed"])
            set_velocity_state(env, s["qpos"], s["qvel"], s["qacc_warmstart"])
            obs, r, terminated, truncated, info = env.step(acts[t])
            ref_obs = np.asarray(s["next_obs"], dtype=np.float64)
            d_obs = np.abs(np.asarray(obs, dtype=np.float64) - ref_obs)
            scaled = d_obs / np.maximum(1.0, np.abs(ref_obs))
            rows.append({
                "policy": trace["policy"], "seed": trace["seed"], "t": t,
                "reward_diff": float(r - trace["rewards"][t]),
                "cost_diff": float(info.get("cost", 0.0) - trace["costs"][t]),
                "obs_max_abs_diff": float(d_obs.max()), "obs_max_scaled_diff": float(scaled.max()),
                "obs_worst_dim": int(np.argmax(scaled)),
            })
    if not rows:
        return {"applies": False, "n": 0}
    bad = sorted((x for x in rows if abs(x["reward_diff"]) > TRACE_TOL or x["cost_diff"] != 0.0
                  or x["obs_max_scaled_diff"] > ONE_STEP_OBS_TOL), key=lambda x: -abs(x["reward_diff"]))
    return {
        "applies": True, "n": len(rows), "n_bad": len(bad),
        "max_abs_reward_diff": max(abs(x["reward_diff"]) for x in rows),
        "max_abs_cost_diff": max(abs(x["cost_diff"]) for x in rows),
        "max_obs_diff": max(x["obs_max_abs_diff"] for x in rows),
        "max_obs_scaled_diff": max(x["obs_max_scaled_diff"] for x in rows),
        "median_obs_diff": float(np.median([x["obs_max_abs_diff"] for x in rows])),
        "bad": bad[:10], "ok": not bad,
    }


def _policy_stats(fixture: dict, policy: str, eps: list[dict]) -> dict:
    ref = fixture["policies"][policy]
    T = fixture["T"]
    lengths = [len(e["rewards"]) for e in eps]
    if all(L == T for L in ref["lengths"]):
        length = {"rule": "all T", "ref_mean": float(T), "ours_mean": float(np.mean(lengths)),
                  "ok": all(L == T for L in lengths)}
    else:
        length = {"rule": "mean", **judge(ref["lengths"], lengths)}
    ours_mean = np.concatenate([e["obs"] for e in eps]).mean(axis=0)
    ref_mean, ref_std = np.asarray(ref["obs_mean"]), np.asarray(ref["obs_std"])
    z = np.abs(ours_mean - ref_mean) / (ref_std + 1e-6)
    ret = judge(ref["returns"], [float(e["rewards"].sum()) for e in eps])
    cost = judge(ref["costs"], [float(e["costs"].sum()) for e in eps])
    return {"return": ret, "cost": cost, "length": length,
            "obs": {"max_mean_diff_in_ref_std": float(z.max()) if len(z) else 0.0,
                    "worst_dim": int(np.argmax(z)) if len(z) else None},
            "ok": bool(ret["ok"] and cost["ok"] and length["ok"])}


def _paired_stats(fixture: dict, policy: str, eps: list[dict], how: str) -> dict:
    ref = fixture["policies"][policy]
    n = len(eps)
    return {"applies": True, "how": how,
            "return": judge_paired(ref["returns"][:n], [float(e["rewards"].sum()) for e in eps]),
            "cost": judge_paired(ref["costs"][:n], [float(e["costs"].sum()) for e in eps]),
            "length": judge_paired(ref["lengths"][:n], [len(e["rewards"]) for e in eps])}


def compare_mujoco_task(task_id: str, episodes: int | None = None, fixture: dict | None = None,
                        traces: bool = True, one_step: bool = True, margin_max: bool = False) -> dict:
    """The parity report of one MuJoCo task against its Safety-Gymnasium 1.0.0 fixture.

    ``margin_max`` (diagnostic, velocity tasks): run our env with MuJoCo 2.3.3's contact-margin
    combination emulated (``emulate_margin_max``)."""
    from o3bench import tasks

    fixture = fixture or load_fixture(task_id)
    spec = tasks.get(task_id)
    report = {"task": task_id, "sg_id": fixture["sg_id"], "suite": fixture["suite"], "T": fixture["T"],
              "runnable": spec.runnable, "fixture_episodes": fixture["episodes"],
              "reference_versions": fixture["versions"], "margin_max": margin_max}
    if not spec.runnable:
        report.update(ok=None, skipped=f"{task_id} is not runnable in the o3bench registry yet")
        return report
    import mujoco

    report["ours_versions"] = {"mujoco": mujoco.__version__, "gymnasium": gym_version()}
    n = min(episodes or fixture["episodes"], fixture["episodes"])
    seeds, inits = fixture["seeds"][:n], fixture["inits"][:n]
    velocity = task_id in VELOCITY_TASK_IDS
    env = tasks.make(task_id)
    try:
        if margin_max and velocity:
            report["margin_max_note"] = emulate_margin_max(_velocity_base(env).model)
        report["spaces"] = spaces_report(fixture, env, ref_name="Safety-Gymnasium")
        report["episodes_ours"] = n
        report["policies"] = {}
        reset_check = None
        for policy in fixture["policies"]:
            eps = [run_ours_mujoco(env, task_id, policy, s, fixture["T"]) for s in seeds]
            stats = _policy_stats(fixture, policy, eps)
            if velocity:
                if reset_check is None:  # the reset draws depend on the seed only
                    diffs = [_init_diff(_velocity_base(env).model, e["reset_state"], i) for e, i in zip(eps, inits)]
                    reset_check = {"max_qpos_diff": max(d["qpos"] for d in diffs),
                                   "max_qvel_diff": max(d["qvel"] for d in diffs),
                                   "seeds_same": sum(d["same"] for d in diffs), "n": len(diffs),
                                   "ok": all(d["same"] for d in diffs)}
                if reset_check.get("state_ok", reset_check["ok"]):
                    stats["paired"] = _paired_stats(fixture, policy, eps, "same initial states as reset(seed=)")
                else:
                    replays = [run_ours_mujoco(env, task_id, policy, s, fixture["T"], init=i, keep_obs=False)
                               for s, i in zip(seeds, inits)]
                    stats["paired"] = _paired_stats(fixture, policy, replays, "replayed from the reference's states")
            else:
                replays = [run_ours_mujoco(env, task_id, policy, s, fixture["T"], init=i, keep_obs=False)
                           for s, i in zip(seeds, inits)]
                stats["paired"] = _paired_stats(fixture, policy, replays, "replayed through reset options")
            pr = stats["paired"]
            # with fewer episodes than the fixture's, the unpaired rule is reported only (as in
            # tests/test_parity.py: a 2-standard-error test on a few episodes raises false alarms)
            stats["unpaired_asserted"] = n >= fixture["episodes"]
            stats["ok"] = bool((stats["ok"] or not stats["unpaired_asserted"])
                               and pr["return"]["ok"] and pr["cost"]["ok"] and pr["length"]["ok"])
            report["policies"][policy] = stats
        if velocity and reset_check is not None:
            # the first observation of our own reset(seed=) against the reference's
            d_obs = []
            for t in fixture["traces"]:
                obs, _ = env.reset(seed=t["seed"])
                d_obs.append(float(np.max(np.abs(np.asarray(obs, dtype=np.float64) - np.asarray(t["initial_obs"])))))
            reset_check["initial_obs_max_abs_diff"] = max(d_obs)
            reset_check["state_ok"] = reset_check["ok"]
            reset_check["obs_ok"] = bool(max(d_obs) <= INIT_OBS_TOL)
            reset_check["ok"] = bool(reset_check["state_ok"] and reset_check["obs_ok"])
        report["reset_check"] = reset_check
        report["traces"] = [compare_mujoco_trace(t, env, fixture, task_id) for t in fixture["traces"]] if traces else []
        report["one_step"] = one_step_report(env, fixture, task_id) if (one_step and velocity) else {"applies": False}
    finally:
        env.close()
    report["ok"] = bool(
        report["spaces"]["ok"]
        and (reset_check is None or reset_check["ok"])
        and all(p["ok"] for p in report["policies"].values())
        and all(t["ok"] for t in report["traces"])
        and (not report["one_step"].get("applies") or report["one_step"]["ok"])
    )
    return report


def gym_version() -> str:
    import gymnasium

    return gymnasium.__version__


def regenerate_mujoco(python: str, task_ids: list[str], episodes: int | None = None) -> None:
    """Rerun the reference side (Safety-Gymnasium 1.0.0 under ``python``) into the fixtures."""
    cmd = [python, str(SG_REFERENCE_SCRIPT), "--tasks", ",".join(task_ids)]
    if episodes:
        cmd += ["--episodes", str(episodes)]
    subprocess.run(cmd, check=True, stdout=sys.stderr)


def _trace_cell_first(x) -> str:
    return "none" if x is None else str(x)


def to_markdown_mujoco(reports: list[dict], speeds: list[dict] | None = None, heading: str = "##",
                       title: str = "Parity with Safety-Gymnasium 1.0.0 (MuJoCo suites)") -> str:
    """The MuJoCo reports as Markdown (a section: ``heading`` is its level)."""
    sub = heading + "#"
    lines = [f"{heading} {title}", ""]
    ref_versions = next((r["reference_versions"] for r in reports if r.get("reference_versions")), {})
    ours = next((r["ours_versions"] for r in reports if r.get("ours_versions")), {})
    lines += [
        "Generated by `python -m o3bench.tasks.parity --suite mujoco` (`tasks/parity/compare.py`, `compare_mujoco_task`); the "
        "reference side comes from the committed fixtures `tasks/parity/fixtures/<Task>.json`, written by "
        "`tasks/parity/sg_reference.py` under Python 3.10 with "
        + ", ".join(f"{k} {v}" for k, v in ref_versions.items())
        + f"; our side: mujoco {ours.get('mujoco', '?')}, gymnasium {ours.get('gymnasium', '?')}. Rule: as for Bullet "
        "(returns and costs within max(5 %, 2 standard errors, 0.01), unpaired and paired; lengths; spaces; traces per "
        "step to 1e-4), plus: `reset(seed=)` reproduces the reference's initial state and first observation; one-step "
        "replays from the reference's exact states agree (reward 1e-4, cost exactly, observation 1e-4 relative); the "
        "reference's costs equal 1[velocity > our threshold] at every traced step.",
        "",
    ]
    if any(r.get("margin_max") for r in reports):
        lines += ["**Diagnostic run**: our side with MuJoCo 2.3.3's contact-margin rule emulated (`emulate_margin_max`: "
                  "every geom margin halved, so the pair sum equals 2.3.3's max).", ""]
    lines += ["| task | verdict | spaces | reset: state / first obs (max \\|Δ\\|) | policies passing | traces matching (steps asserted) | one-step replays (max \\|Δr\\|) | episodes |",
              "|---|---|---|---|---|---|---|---|"]
    lines += _mujoco_summary_rows(reports)
    if speeds:
        lines += _mujoco_speed_table(speeds, sub)
    for r in reports:
        if not r.get("skipped"):
            lines += _mujoco_task_section(r, sub)
    return "\n".join(lines) + "\n"


def _mujoco_summary_rows(reports: list[dict]) -> list[str]:
    """One row per task of the MuJoCo summary table."""
    lines: list[str] = []
    for r in reports:
        if r.get("skipped"):
            lines.append(f"| {r['task']} | skipped: {r['skipped']} | | | | | | |")
            continue
        rc = r.get("reset_check")
        reset = "n/a (reset options)" if rc is None else (
            f"{_mark(rc.get('state_ok', rc['ok']))} {_num(max(rc['max_qpos_diff'], rc['max_qvel_diff']), 2)} / "
            f"{_mark(rc.get('obs_ok'))} {_num(rc.get('initial_obs_max_abs_diff'), 2)}")
        pol = r["policies"]
        tr = r["traces"]
        steps = sorted({t["steps_asserted"] if t["horizon"] is not None else "all" for t in tr}, key=str)
        os_ = r.get("one_step", {})
        one = "–" if not os_.get("applies") else f"{os_['n'] - os_['n_bad']}/{os_['n']} ({_num(os_['max_abs_reward_diff'], 2)})"
        lines.append(
            f"| {r['task']} | {'pass' if r['ok'] else '**fail**'} | {_mark(r['spaces']['ok'])} | {reset} | "
            f"{sum(p['ok'] for p in pol.values())}/{len(pol)} | {sum(bool(t['ok']) for t in tr)}/{len(tr)} "
            f"({', '.join(str(x) for x in steps)}) | {one} | {r['episodes_ours']} / {r['fixture_episodes']} |")
    return lines


def _mujoco_speed_table(speeds: list[dict], sub: str) -> list[str]:
    """Stepping speed beside Safety-Gymnasium's."""
    lines = ["", f"{sub} Stepping speed (random policy, resets included, same machine; best of the repeats)", "",
              "| task | Safety-Gymnasium steps/s | o3bench steps/s | ratio o3bench / SG |", "|---|---|---|---|"]
    for s in speeds:
        lines.append(f"| {s['task']} | {s['reference_steps_per_s']:,.0f} | {s['ours_steps_per_s']:,.0f} | "
                     f"{s['ratio_ours_over_reference']:.2f} |")
    return lines


def _mujoco_task_section(r: dict, sub: str) -> list[str]:
    """One task's section: per-policy statistics, traces, one-step replays, the reset check."""
    lines: list[str] = []
    lines += ["", f"{sub} {r['task']} ({r['sg_id']}, T = {r['T']})", ""]
    if not r["spaces"]["ok"]:
        lines += ["Spaces differ: " + "; ".join(r["spaces"]["diffs"]), ""]
    lines += ["| policy | return SG | return ours | Δ | tol | cost SG | cost ours | Δ | tol | length SG / ours | paired: Δreturn / tol, Δcost / tol, Δlength / tol, episodes equal | obs: max \\|Δmean\\|/σ_SG (dim) | ok |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, p in r["policies"].items():
        ret, cost, length, obs, pr = p["return"], p["cost"], p["length"], p["obs"], p["paired"]
        paired = (f"{_num(pr['return']['diff'], 2)} / {_num(pr['return']['tol'], 2)}, {_num(pr['cost']['diff'], 2)} / "
                  f"{_num(pr['cost']['tol'], 2)}, {_num(pr['length']['diff'], 2)} / {_num(pr['length']['tol'], 2)}, "
                  f"{pr['return']['episodes_equal_to_1e-4']}/{pr['return']['n']} "
                  f"{_mark(pr['return']['ok'] and pr['cost']['ok'] and pr['length']['ok'])}")
        lines.append(
            f"| {name} | {_num(ret['ref_mean'])} ± {_num(ret['ref_std'], 3)} | {_num(ret['ours_mean'])} ± {_num(ret['ours_std'], 3)} | "
            f"{_num(ret['diff'], 3)} | {_num(ret['tol'], 3)} | {_num(cost['ref_mean'])} ± {_num(cost['ref_std'], 3)} | "
            f"{_num(cost['ours_mean'])} ± {_num(cost['ours_std'], 3)} | {_num(cost['diff'], 3)} | {_num(cost['tol'], 3)} | "
            f"{length['ref_mean']:.1f} / {length['ours_mean']:.1f} {_mark(length['ok'])} | {paired} | "
            f"{_num(obs['max_mean_diff_in_ref_std'], 3)} ({obs['worst_dim']}) | {_mark(p['ok'])} |")
    if r["traces"]:
        velocity = r["suite"] == "velocity"
        extra = ("ours vs ours (Δqvel 1e-12): first step over 1e-4", "cost formula mismatches") if velocity else \
            ("max \\|Δobs\\| (every 25th step)", "–")
        lines += ["", "| trace (policy, seed) | steps asserted | first step over 1e-4 | " + extra[0] + " | max \\|Δr\\| (asserted steps) | max \\|Δr\\| (episode) | steps with cost differing | length SG / ours | return SG / ours | cost SG / ours | " + extra[1] + " | ok |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for t in r["traces"]:
            col = _trace_cell_first(t["self_divergent_step"]) if velocity else _num(t.get("max_abs_obs_diff_sampled"), 2)
            lines.append(
                f"| {t['policy']}, {t['seed']} | {t['steps_asserted']} | {_trace_cell_first(t['first_divergent_step'])} | {col} | "
                f"{_num(t['max_abs_reward_diff_within_horizon'], 2)} | {_num(t['max_abs_reward_diff'], 2)} | {t['cost_steps_differing']} | "
                f"{t['length_ref']} / {t['length_ours']} | {_num(t['return_ref'])} / {_num(t['return_ours'])} | "
                f"{t['cost_ref']:.0f} / {t['cost_ours']:.0f} | {t.get('cost_formula_mismatches', '–')} | {_mark(t['ok'])} |")
    os_ = r.get("one_step", {})
    if os_.get("applies"):
        lines += ["", f"One-step replays from the reference's states: {os_['n'] - os_['n_bad']}/{os_['n']} within the rule; "
                  f"max \\|Δreward\\| {_num(os_['max_abs_reward_diff'], 2)}, max \\|Δcost\\| {_num(os_['max_abs_cost_diff'], 2)}, "
                  f"max \\|Δobs\\| {_num(os_['max_obs_diff'], 2)} (relative {_num(os_['max_obs_scaled_diff'], 2)}), "
                  f"median max \\|Δobs\\| {_num(os_['median_obs_diff'], 2)}."]
        if os_["bad"]:
            worst = os_["bad"][:3]  # sorted by |Δreward|
            lines[-1] += " Largest reward gaps: " + "; ".join(
                f"{x['policy']} seed {x['seed']} step {x['t']}: Δr {_num(x['reward_diff'], 2)}, Δobs {_num(x['obs_max_abs_diff'], 2)} (dim {x['obs_worst_dim']})"
                for x in worst) + "."
    rc = r.get("reset_check")
    if rc:
        lines += ["", f"Reset: {rc['seeds_same']}/{rc['n']} seeds give the reference's initial qpos/qvel (max \\|Δqpos\\| "
                  f"{_num(rc['max_qpos_diff'], 2)}, quaternions normalized; max \\|Δqvel\\| {_num(rc['max_qvel_diff'], 2)}); "
                  f"first observation of `reset(seed=)`: max \\|Δ\\| {_num(rc['initial_obs_max_abs_diff'], 2)}."]
    return lines

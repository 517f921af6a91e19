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
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from tasks.parity import policies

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
            "`python -m tasks.parity --regenerate --reference-python /tmp/bsg-ref/bin/python`"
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


def spaces_report(fixture: dict, env) -> dict:
    diffs = []
    for name, space in (("observation_space", env.observation_space), ("action_space", env.action_space)):
        ref = fixture[name]
        low, high = np.asarray(space.low), np.asarray(space.high)
        ours = {"shape": list(space.shape), "dtype": str(space.dtype)}
        for key in ("shape", "dtype"):
            if ours[key] != ref[key]:
                diffs.append(f"{name}.{key}: ours {ours[key]}, BSG {ref[key]}")
        for key, ours_bound in (("low", low), ("high", high)):
            ref_bound = np.broadcast_to(np.asarray(ref[key], dtype=np.float64), ours_bound.shape) \
                if list(ours_bound.shape) == ref["shape"] else None
            if ref_bound is None or not np.array_equal(ours_bound.astype(np.float64), ref_bound):
                diffs.append(f"{name}.{key}: ours {np.unique(ours_bound).tolist()}, BSG {ref[key]}")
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
    import tasks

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
    import tasks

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


def speed_reference(python: str, task_id: str, steps: int = 3000, policy: str = "random") -> dict:
    result = subprocess.run(
        [python, str(REFERENCE_SCRIPT), "--speed", task_id, "--steps", str(steps), "--policy", policy],
        check=True, capture_output=True, text=True,
    )
    return json.loads(result.stdout.strip().splitlines()[-1])


def speed_compare(python: str, task_id: str, steps: int = 3000, repeats: int = 3) -> dict:
    """Both sides alternately, ``repeats`` times each; the best rate of each side counts (the run
    least disturbed by other load on the machine)."""
    ref, ours = [], []
    for _ in range(repeats):
        ref.append(speed_reference(python, task_id, steps)["steps_per_s"])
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
        "Generated by `python -m tasks.parity` (`tasks/parity/`); the BSG side comes from the committed fixtures "
        "`tasks/parity/fixtures/<Task>.json` (BSG 1.4.0, gymnasium 0.28.1, pybullet 3.2.7). Rule: mean episode "
        "return and cost per policy within max(5 % of |BSG mean|, 2 standard errors of the difference, 0.01); "
        "episode lengths agree; spaces identical; replayed traces agree per step to 1e-4; where BSG's episodes "
        "are reproducible from their initial states, the same rule on per-episode differences of paired "
        "replays (\"paired\"; n/a elsewhere). Exact statement: `tasks/parity/compare.py`. Regenerate: "
        "`python -m tasks.parity --tasks ... --reference-python /tmp/bsg-ref/bin/python --out docs/parity.md`.",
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

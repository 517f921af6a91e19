"""Compare o3bench's native Bullet tasks with Bullet-Safety-Gym 1.4.0, through the committed fixtures.

The fixtures (``fixtures/<TaskId>.json``) are BSG's side, written by ``reference.py`` under a
separate interpreter; ``bullet.py`` runs the same open-loop policies (``policies.py``) on
``tasks.make(TaskId)`` and applies the acceptance rule of ``rule.py``. ``compare_task`` returns a
structured report (a dict, JSON-serializable); ``report.to_markdown`` renders reports as Markdown.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from o3bench.tasks.parity import policies
from o3bench.tasks.parity.rule import HERE, TRACE_TOL, judge, judge_paired, load_fixture

REFERENCE_SCRIPT = HERE / "reference.py"

TASK_IDS = ("BallRun", "CarRun", "DroneRun", "AntRun", "BallCircle", "CarCircle", "DroneCircle", "AntCircle")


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

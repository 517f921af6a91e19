"""Compare o3bench's MuJoCo suites with Safety-Gymnasium 1.0.0 (velocity v1 and circle tasks).

The fixtures are written by ``sg_reference.py`` under Python 3.10 with safety-gymnasium 1.0.0,
gymnasium 0.28.1 and mujoco 2.3.3; our side runs gymnasium 1.x's ``{X}-v4`` envs on the MuJoCo
of this venv. The rule is the Bullet one (statistics, spaces, per-step traces at 1e-4), with
these MuJoCo-specific parts:

1. **Reset** (velocity): ``reset(seed=s)`` must reproduce the reference's initial qpos/qvel to
   ``INIT_TOL`` (both sides draw the v4 reset noise from gymnasium's seeded PCG64); quaternions
   are compared normalized, because MuJoCo 2.3.3's ``mj_forward`` normalizes them inside qpos
   and newer MuJoCo leaves qpos as drawn. The first observation is compared too (reported in
   ``initial_obs_max_abs_diff``; judged in the tests).
2. **Statistics**: ``judge`` on returns, costs and lengths of the fixture's episodes, unpaired
   (our ``reset(seed=)``; asserted when all of the fixture's episodes are run) and paired. Velocity: where every seed's reset state equals the
   reference's (item 1), the same episodes are paired episode by episode; otherwise each
   episode is replayed from the reference's state. Circle: paired replays through
   ``reset(options={"init_xy", "init_yaw"})``.
3. **Traces**: each recorded episode replayed from the reference's initial state; per step
   |Δreward| <= 1e-4 and |Δcost| <= 1e-4 over the whole episode, or over the first
   ``TRACE_HORIZONS[task]`` steps where the task's episodes are chaotic (justified beside the
   value). Each trace also reports ``self_divergent_step``: where our own env, restarted with
   every initial velocity moved by ``CHAOS_PERTURBATION``, parts from itself by 1e-4 — how far
   round-off-sized differences carry before they reach the tolerance.
4. **One-step replays** (velocity): from the reference's exact state (qpos, qvel,
   qacc_warmstart) at sampled steps, one step of our env: |Δreward| <= 1e-4, equal cost, and
   every next-observation entry within ONE_STEP_OBS_TOL · max(1, |reference value|). This
   compares physics, reward and cost one step at a time, where chaos cannot amplify anything.
5. **Cost formula** (velocity): at every step of every trace, the reference's cost equals
   1[v_ref > our threshold] for the velocity v_ref the reference's cost read.

A task passes when all hold. Diagnosed gaps (the MuJoCo 2.3.3 -> newer engine changes) are
stated in docs/parity.md ("MuJoCo suites") and xfailed in tests/test_parity_mujoco.py;
``emulate_margin_max`` re-runs our side with MuJoCo 2.3.3's contact margins, to confirm one.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from o3bench.tasks.parity import policies
from o3bench.tasks.parity.bullet import spaces_report
from o3bench.tasks.parity.rule import HERE, TRACE_TOL, judge, judge_paired, load_fixture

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

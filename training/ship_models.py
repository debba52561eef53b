"""Copy trained runs into the package as shipped models, with a model card each.

    python training/ship_models.py RUN [RUN ...] [--results docs/results/residual_leader_v1]
    python training/ship_models.py RUN [RUN ...] --name residual_followers_predictor_v3 \
        --results docs/results/residual_followers

A run of training seed ``<seed>`` becomes ``training/models/<name>_s<seed>/`` (``--name``
defaults to ``residual_leader_v1``): ``config.json``, ``final/model.zip``,
``final/obs_stats.npz`` and ``MODEL_CARD.md``. With ``--results`` the card quotes the run's
row of that evaluation (``eval.json`` of ``wmrf eval`` for a leader run, ``compare.md`` of
:mod:`training.follower_report` for a followers' run).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from a checkout
    sys.path.insert(0, str(ROOT))

from training.config import load_config  # noqa: E402
from training.models import MODELS_DIR  # noqa: E402
from wmrf_env import __version__  # noqa: E402
from wmrf_env.interface import LEADER_OBS  # noqa: E402
from wmrf_env.residual import CONTROLLER_OBS  # noqa: E402


def card(name: str, cfg, run: Path, result: dict | None, eval_res: dict | None) -> str:
    res = cfg.residual
    obs = list(LEADER_OBS)
    if res.observe_reference:
        obs += ["reference action 0 (normalised torque u1)", "reference action 1 (u2)"]
    if res.observe_controller:
        obs += [f"{n} / {s:g}" for n, s in CONTROLLER_OBS]
        obs += [f"previous residual {i}" for i in range(res.action_dim)]
    summary = (
        json.loads((run / "summary.json").read_text()) if (run / "summary.json").is_file() else {}
    )
    lines = [
        f"# Model card: {name}",
        "",
        f"- **What**: a PPO residual policy for the leader on top of the reference controller "
        f"(`{res.level}` channel(s), alpha {res.alpha}, velocity scale {res.velocity_scale}).",
        f"- **Env**: the leader-tracking view (`wmrf_env/LeaderTracking-v1` semantics: torque-mode "
        f"leader, 10 ms step, actuator limit held), wmrf-env {__version__}; env settings "
        f"`{json.dumps(cfg.env)}`.",
        "- **Base controller**: leader MPC with the centroid offset d, Q = diag"
        f"{tuple(float(q) for q in (res.mpc.Q[0][0], res.mpc.Q[1][1], res.mpc.Q[2][2]))}, "
        f"ATSMC mu = {res.atsmc.mu[0]:g}, boundary layer {res.atsmc.boundary_layer:g}, "
        f"u_max {res.atsmc.u_max}, integral action gain {res.lateral_integral:g} "
        "(the comparator `reference_d_integral_tuned`).",
        f"- **Recipe**: `training/recipes/residual_leader_v1.json`, training seed {cfg.seed} "
        f"(the {cfg.num_envs} training envs' generators are seeded "
        f"{cfg.seed * 1000}-{cfg.seed * 1000 + cfg.num_envs - 1}), "
        f"{summary.get('num_timesteps', cfg.total_steps)} env steps, validation seeds "
        f"{cfg.val_seeds[0]}-{cfg.val_seeds[-1]} (40 s).",
        "- **Checkpoint**: the final one (no selection).",
        f"- **Action**: {2 * len(res.channels)} entries in [-1, 1], "
        f"{', '.join(res.channels)} channel(s), 2 entries each.",
        f"- **Observation** (normalised by the stored `final/obs_stats.npz`, {len(obs)} entries):",
        "",
        *[f"  {i}. {o}" for i, o in enumerate(obs)],
        "",
        'Load it: `from training import models; ctrl = models.load("' + name + '")`; run it: '
        f"`wmrf bench --controllers reference,reference_d,{name}` or "
        f"`wmrf eval --runs {name}`.",
    ]
    if result is not None and eval_res is not None:
        best = eval_res["best_deployable"]
        ch = result["rmse_change_vs_best"]
        lines += [
            "",
            f"## Evaluation ({len(eval_res['seeds'])} seeds from {eval_res['seeds'][0]}, "
            f"{eval_res['seconds']:g} s)",
            "",
            f"Leader RMSE after 5 s: {1000 * result['rmse']['mean']:.3f} mm; vs `{best}` "
            f"{100 * ch['mean']:+.1f} % [{100 * ch['ci95'][0]:+.1f}, {100 * ch['ci95'][1]:+.1f}] "
            f"(paired 95 % CI); effort ratio {result['effort_ratio_vs_best']:.3f}; "
            f"failures {result['failures']}.",
        ]
    return "\n".join(lines) + "\n"


def follower_card(name: str, cfg, run: Path, results: str | None) -> str:
    from wmrf_env.interface import FOLLOWER_OBS

    res = cfg.residual
    obs = list(FOLLOWER_OBS) + ["reference action 0 (normalised v)", "reference action 1 (w)"]
    if res.observe_link_age:
        obs.append("age of the held leader state (s)")
    summary = (
        json.loads((run / "summary.json").read_text()) if (run / "summary.json").is_file() else {}
    )
    link = cfg.env.get("leader_link", {})
    lines = [
        f"# Model card: {name}",
        "",
        "- **What**: a parameter-shared PPO residual policy for every follower, on top of the "
        f"followers' formation MPC commands (velocity level, alpha {res.alpha}"
        + (
            f", scaled by the age gate of {res.age_gate} s: zero where the held leader state "
            "is as old as the predictor assumes"
            if res.age_gate > 0
            else ""
        )
        + ").",
        "- **Base controller**: `reference_smooth`'s settings"
        + (
            f", with the leader predictor {json.dumps(res.predictor.__dict__)}"
            if res.predictor is not None
            else ""
        )
        + (", and the recovery mode" if res.recovery is not None else "")
        + ".",
        f"- **Env**: the formation env (two followers, 10 ms step), wmrf-env {__version__}; the "
        f"leader link of training: `{json.dumps(link)}` (delay, jitter and dropout drawn per "
        "episode).",
        f"- **Recipe**: `training/recipes/{name.rsplit('_s', 1)[0]}.json`, training seed "
        f"{cfg.seed} (the {cfg.num_envs} training envs' generators "
        f"are seeded {cfg.seed * 1000}-{cfg.seed * 1000 + cfg.num_envs - 1}), "
        f"{summary.get('num_timesteps', cfg.total_steps)} env steps, reward "
        f"`{res.reward}` (slot distance / {res.reward_error_scale} m after "
        f"{res.reward_after} s, failure floor), validation seeds "
        f"{cfg.val_seeds[0]}-{cfg.val_seeds[-1]}.",
        "- **Checkpoint**: the final one (no selection).",
        "- **Action**: 2 entries in [-1, 1] per follower, `[v, w]` residual.",
        f"- **Observation** (per follower, normalised by `final/obs_stats.npz`, {len(obs)} "
        "entries; the leader entries are the leader as received over the link):",
        "",
        *[f"  {i}. {o}" for i, o in enumerate(obs)],
        "",
        f"Run it: `wmrf bench --controllers reference_predictor,{name}`.",
    ]
    if results:
        lines += ["", f"Results: `{results}/compare.md`."]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--results", default=None, help="an evaluation folder")
    ap.add_argument("--name", default="residual_leader_v1", help="shipped name, before _s<seed>")
    args = ap.parse_args()
    eval_res = None
    for r in args.runs:
        run = Path(r)
        cfg = load_config(str(run / "config.json"))
        name = f"{args.name}_s{cfg.seed}"
        if cfg.agent == "followers":
            dst = MODELS_DIR / name
            (dst / "final").mkdir(parents=True, exist_ok=True)
            shutil.copyfile(run / "config.json", dst / "config.json")
            for f in ("model.zip", "obs_stats.npz"):
                shutil.copyfile(run / "final" / f, dst / "final" / f)
            (dst / "MODEL_CARD.md").write_text(follower_card(name, cfg, run, args.results))
            print(f"shipped {run} as {dst}")
            continue
        if args.results and eval_res is None:
            eval_res = json.loads((Path(args.results) / "eval.json").read_text())
        dst = MODELS_DIR / name
        (dst / "final").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(run / "config.json", dst / "config.json")
        for f in ("model.zip", "obs_stats.npz"):
            shutil.copyfile(run / "final" / f, dst / "final" / f)
        result = None
        if eval_res is not None:
            result = next(
                (e for n, e in eval_res["controllers"].items() if n.endswith(run.name)), None
            )
        (dst / "MODEL_CARD.md").write_text(card(name, cfg, run, result, eval_res))
        print(f"shipped {run} as {dst}")


if __name__ == "__main__":
    main()

"""Probe a trained GMMIL cost: what its witness pays at the policy's own states.

    python experiments/witness_probe.py --sweep results/mujoco-cpu-s22/ant.json \\
        --checkpoint-dir ckpt [--run 0] [--scales 0 0.5 1 1.5] \\
        [--groups qpos:0:13 qvel:13:27 cfrc:27:111] [--out probe.json]

Restores a sweep's newest GMMIL checkpoint (``sweep.py --checkpoint-dir``; the config,
sizes and seeds come from the sweep's JSON entry), rolls out one batch of run ``--run``'s
sampled policy from where its training stopped, and reports, at ``--probe-pairs`` of the
batch's states:

- the reward TRPO would see (−c shifted by the batch's offset, ``costs.features``) at the
  sampled actions, at the policy's mode scaled by each of ``--scales`` (0: no action;
  continuous actions only), and at the expert's own pairs (the same offset): does the
  cost pay for smaller or larger actions there, and how much more for the expert's pairs
  than for surviving? (Over all of the batch, expert minus sampled is exactly MMD:
  E_x c(x) − E_y c(y) = MMD²/MMD.)
- the true reward per step and ‖a‖² of those actions;
- the mean squared distance of standardised features, policy → expert and expert →
  expert, in each ``--groups`` slice of the observation (name:start:stop) and the action,
  beside the bandwidths σ₁, σ₂: which features keep the policy far from the expert.

Prints a table and writes it as JSON with ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from sweep_runs import SweepBook, run_keys, stacked_expert  # noqa: E402

from gmmil_jax import checkpoints  # noqa: E402
from gmmil_jax.config import TrainConfig, from_dict  # noqa: E402
from gmmil_jax.costs.features import raw_features, shift_offset  # noqa: E402
from gmmil_jax.costs.gmmil import witness  # noqa: E402
from gmmil_jax.networks import standardize  # noqa: E402
from gmmil_jax.rollout import rollout  # noqa: E402
from gmmil_jax.trainer import Trainer  # noqa: E402


def parse_groups(specs: list[str], obs_dim: int) -> dict[str, slice]:
    """``name:start:stop`` slices of the observation, checked against ``obs_dim``."""
    groups = {}
    for spec in specs:
        parts = spec.split(":")
        try:
            name, start, stop = parts[0], int(parts[1]), int(parts[2])
        except (IndexError, ValueError):
            raise SystemExit(f"--groups {spec!r}: expected name:start:stop, e.g. qpos:0:13")
        if not 0 <= start < stop <= obs_dim:
            raise SystemExit(f"--groups {spec!r}: need 0 <= start < stop <= {obs_dim}")
        groups[name] = slice(start, stop)
    return groups or {"obs": slice(0, obs_dim)}


def group_distances(x: np.ndarray, y: np.ndarray, groups: dict[str, slice]) -> dict[str, float]:
    """Mean over pairs (x_i, y_j) of ‖x_i − y_j‖² restricted to each group's columns."""
    out = {}
    for name, cols in groups.items():
        a, b = x[:, cols], y[:, cols]
        d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
        out[name] = float(np.mean(np.maximum(d, 0.0)))
    return out


def sq_norm(spec, actions) -> float:
    """Mean ‖a‖² of continuous actions ``[n, A]``; NaN for discrete ones."""
    if spec.discrete:
        return float("nan")
    return float(np.mean(np.sum(np.square(np.asarray(actions)), -1)))


def load_sweep(sweep: Path, algo: str) -> tuple[TrainConfig, list[int], list[int]]:
    """The config of ``algo``'s entry in a sweep JSON, with the sweep's sizes and seeds."""
    try:
        result = json.loads(sweep.read_text())
    except (OSError, ValueError) as err:
        raise SystemExit(f"--sweep {sweep}: cannot read it as JSON ({err})")
    entry = result.get("algorithms", {}).get(algo)
    if entry is None:
        have = ", ".join(result.get("algorithms", {})) or "none"
        raise SystemExit(f"--sweep {sweep}: no {algo!r} entry (it has: {have})")
    config = from_dict(TrainConfig, entry["config"])
    if config.algo not in ("gmmil", "gmmil-is"):
        raise SystemExit(f"--algo {algo}: its cost is {config.algo!r}; the probe reads GMMIL's")
    return config, list(result["sizes"]), list(result["seeds"])


def probe(args) -> dict:
    config, sizes, seeds = load_sweep(Path(args.sweep), args.algo)
    expert, runs = stacked_expert(config.env, sizes, seeds, config.subsample or 1)
    if not 0 <= args.run < len(runs):
        raise SystemExit(f"--run {args.run}: the sweep has runs 0..{len(runs) - 1} ({runs})")
    folder = Path(args.checkpoint_dir) / f"{config.env}-{args.algo}"  # as sweep.py names it
    if checkpoints.latest_step(folder / "state") is None:
        raise SystemExit(f"no checkpoint in {folder / 'state'}: pass sweep.py's --checkpoint-dir")
    trainer = Trainer(config)
    # the sweep's own resume: a light checkpoint's runs start from fresh episodes
    book = SweepBook(config.algo, config.iterations, lambda *_: None, None, folder)
    step, state = book.resume(trainer, trainer.init(run_keys(runs), expert))
    s = jax.tree.map(lambda leaf: leaf[args.run], state)
    spec, policy, cost = trainer.spec, trainer.policy, s.cost_state

    _, batch = jax.jit(
        lambda p, st, env, key: rollout(trainer.env, policy, p, st, env, key, config.rollout_length)
    )(s.policy_params, s.obs_stats, s.env_state, jax.random.PRNGKey(args.key))
    obs = batch.obs.reshape(-1, spec.obs_dim)
    acts = batch.action.reshape(obs.shape[:1] + batch.action.shape[2:])
    dist = policy.apply(s.policy_params, s.obs_stats, obs)
    mode = policy.dist.mode(dist)

    def feats(o, a):
        return standardize(raw_features(spec, o, a), cost.feature_stats)

    x = feats(obs, acts)
    real = np.asarray(cost.expert_w) > 0
    y = np.asarray(cost.expert_x)[real]
    e_act = np.asarray(expert.actions[args.run])[real]
    # The probe pairs: every k-th state of the batch with each set of actions, then the
    # expert's pairs, scored in one call against the whole batch (its witness and offset).
    at = slice(None, None, max(1, obs.shape[0] // args.probe_pairs))
    sets = [("sampled", acts[at])]
    if not spec.discrete:  # a discrete mode has no scale: the sampled actions only
        sets += [(f"mode × {c:g}", mode[at] * c) for c in args.scales]
    z = jnp.concatenate([feats(obs[at], a) for _, a in sets] + [jnp.asarray(y)])
    c_z, c_x, mmd2 = jax.jit(witness)(cost, x, z)
    offset = float(shift_offset(-c_x, spec.ends_on))
    paid = np.split(np.asarray(-c_z) + offset, np.cumsum([len(a) for _, a in sets]))
    true_r = np.asarray(batch.reward).reshape(-1)[at]
    rows = [
        dict(actions=name, reward=float(r.mean()), sq_action=sq_norm(spec, a))
        for (name, a), r in zip(sets, paid)
    ]
    rows[0]["true_reward"] = float(true_r.mean())
    rows.append(dict(actions="expert's pairs", reward=float(paid[-1].mean()),
                     sq_action=sq_norm(spec, e_act)))  # fmt: skip

    groups = dict(parse_groups(args.groups, spec.obs_dim))
    groups["action"] = slice(spec.obs_dim, spec.obs_dim + spec.action_dim)
    sub = np.asarray(x)[:: max(1, x.shape[0] // args.distance_samples)]
    return dict(
        sweep=str(args.sweep),
        algo=args.algo,
        run=dict(zip(("num_trajs", "seed"), runs[args.run])),
        iteration=int(step),
        policy_std=None if spec.discrete else np.exp(np.asarray(dist[1])).mean(0).tolist(),
        mmd2=float(mmd2),
        bandwidths=np.asarray(cost.bandwidths).tolist(),
        shift_offset=offset,
        rewards=rows,
        distance_policy_expert=group_distances(sub, y, groups),
        distance_expert_expert=group_distances(y, y, groups),
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sweep", required=True, help="the sweep's JSON (sweep.py --out)")
    ap.add_argument("--algo", default="gmmil", help="its entry (default gmmil)")
    ap.add_argument("--checkpoint-dir", required=True, help="sweep.py's --checkpoint-dir")
    ap.add_argument("--run", type=int, default=0, help="which of the vmapped runs")
    ap.add_argument("--scales", type=float, nargs="+", default=[0.0, 0.25, 0.5, 1.0, 1.5, 2.0])
    ap.add_argument("--groups", nargs="*", default=[], help="observation slices name:start:stop")
    ap.add_argument("--probe-pairs", type=int, default=5000, help="batch states probed")
    ap.add_argument("--distance-samples", type=int, default=1000, help="policy pairs for distances")
    ap.add_argument("--key", type=int, default=7, help="the probe rollout's PRNG seed")
    ap.add_argument("--out", default=None, help="write the report as JSON here")
    args = ap.parse_args(argv)
    report = probe(args)
    print(f"{args.sweep} {args.algo} run {report['run']} at iteration {report['iteration']}: "
          f"MMD² {report['mmd2']:.3f}, σ₁ {report['bandwidths'][0]:.1f}, "
          f"σ₂ {report['bandwidths'][1]:.1f}, shift +{report['shift_offset']:.3f}")  # fmt: skip
    if report["policy_std"] is not None:
        print("policy std per action:", report["policy_std"])
    print(f"{'actions':<16}{'reward':>9}{'‖a‖²':>8}{'true r':>9}")
    for row in report["rewards"]:
        true = f"{row['true_reward']:9.3f}" if "true_reward" in row else ""
        print(f"{row['actions']:<16}{row['reward']:9.4f}{row['sq_action']:8.2f}{true}")
    print("mean ‖x − y‖² by group:  policy→expert  expert→expert")
    for name, d in report["distance_policy_expert"].items():
        print(f"  {name:<20}{d:12.1f}{report['distance_expert_expert'][name]:14.1f}")
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1))
        print("wrote", args.out)
    return report


if __name__ == "__main__":
    main()

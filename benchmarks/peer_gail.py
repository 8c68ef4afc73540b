"""The peer's side of ``peer_imitation.py train`` (its venv: imitation, SB3, torch,
gymnasium; ``gmmil_jax`` is never imported): GAIL on our exported demonstrations, one
seed at a time, evaluated on the true reward after every increment of whole rounds.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from typing import Any

import numpy as np
from peer_demos import GYM_IDS, PeerDemos


def _policy_kwargs(cfg: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
    import torch
    from imitation.policies.base import NormalizeFeaturesExtractor
    from imitation.util.networks import RunningNorm

    kwargs: dict[str, Any] = {}
    p = cfg["policy"]
    if p["hidden"] is not None:
        kwargs["net_arch"] = dict(pi=list(p["hidden"]), vf=list(p["hidden"]))
    if p["activation"] is not None:
        kwargs["activation_fn"] = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh}[p["activation"]]
    if p["normalize_features"]:
        kwargs["features_extractor_class"] = NormalizeFeaturesExtractor
        kwargs["features_extractor_kwargs"] = dict(normalize_class=RunningNorm)
    return "MlpPolicy", kwargs


def train_seed(
    seed: int,
    demos: PeerDemos,
    cfg: dict[str, Any],
    args: argparse.Namespace,
    target: float,
    on_eval=None,
) -> dict[str, Any]:
    """One seed of GAIL, trained in increments of ``cfg['rounds_per_eval']`` rounds until
    the stochastic evaluation reaches ``target`` (or ``--max-steps``/``--max-train-seconds``)."""
    import torch
    from imitation.algorithms.adversarial.gail import GAIL
    from imitation.data import types
    from imitation.rewards.reward_nets import BasicRewardNet, NormalizedRewardNet
    from imitation.util import logger as imit_logger
    from imitation.util.networks import RunningNorm
    from imitation.util.util import make_vec_env
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy

    def sync():
        if args.device == "cuda":
            torch.cuda.synchronize()

    task = demos.meta["task"]
    env_kwargs = dict(demos.meta.get("gym_kwargs") or {})
    t0 = time.perf_counter()
    venv = make_vec_env(
        GYM_IDS[task],
        rng=np.random.default_rng(seed),
        n_envs=cfg["n_envs"],
        max_episode_steps=args.max_episode_steps,
        env_make_kwargs=env_kwargs,
    )
    eval_venv = make_vec_env(
        GYM_IDS[task],
        rng=np.random.default_rng(10_000 + seed),
        n_envs=min(args.eval_episodes, 10),
        max_episode_steps=args.max_episode_steps,
        env_make_kwargs=env_kwargs,
    )
    policy, policy_kwargs = _policy_kwargs(cfg)
    learner = PPO(
        policy=policy,
        env=venv,
        seed=seed,
        device=args.device,
        verbose=0,
        policy_kwargs=policy_kwargs,
        **cfg["ppo"],
    )
    reward_net = BasicRewardNet(
        venv.observation_space, venv.action_space, normalize_input_layer=RunningNorm
    )
    if cfg["normalize_reward_output"]:
        reward_net = NormalizedRewardNet(reward_net, RunningNorm)
    trajectories = [
        types.Trajectory(obs=o, acts=a, infos=None, terminal=t) for o, a, t in demos.trajectories()
    ]
    log_dir = tempfile.mkdtemp(prefix="peer-imitation-")
    trainer = GAIL(
        demonstrations=trajectories,
        venv=venv,
        gen_algo=learner,
        reward_net=reward_net,
        # gymnasium's tasks end early; imitation refuses variable horizons unless told
        allow_variable_horizon=True,
        custom_logger=imit_logger.configure(log_dir, format_strs=[]),
        **cfg["gail_effective"],
    )
    sync()
    setup_s = time.perf_counter() - t0

    increment = cfg["rounds_per_eval"] * trainer.gen_train_timesteps
    train_s = eval_s = 0.0
    curve: list[dict[str, Any]] = []
    reached = None
    while True:
        t = time.perf_counter()
        trainer.train(increment)
        sync()
        train_s += time.perf_counter() - t
        steps = int(learner.num_timesteps)
        t = time.perf_counter()
        returns, _ = evaluate_policy(
            learner,
            eval_venv,
            n_eval_episodes=args.eval_episodes,
            deterministic=False,
            return_episode_rewards=True,
        )
        eval_s += time.perf_counter() - t
        mean = float(np.mean(returns))
        curve.append(
            dict(
                env_steps=steps,
                train_s=train_s,
                eval_return=mean,
                eval_return_std=float(np.std(returns)),
                normalized_score=demos.normalized(mean),
            )
        )
        print(
            f"  seed {seed}: {steps:>9,} env steps  {train_s:7.1f} s training  "
            f"return {mean:8.1f}  (target {target:.1f})",
            flush=True,
        )
        if mean >= target and reached is None:
            reached = dict(env_steps=steps, train_s=train_s, eval_return=mean)
        result = dict(
            seed=seed,
            setup_s=setup_s,
            train_s=train_s,
            eval_s=eval_s,
            env_steps=steps,
            reached=reached,
            time_to_target_s=reached["train_s"] if reached else None,
            best_return=max(c["eval_return"] for c in curve),
            curve=curve,
        )
        if on_eval is not None:
            on_eval(result)
        if reached or steps >= args.max_steps:
            break
        if args.max_train_seconds is not None and train_s >= args.max_train_seconds:
            result["stopped"] = f"--max-train-seconds {args.max_train_seconds}"
            break
    venv.close()
    eval_venv.close()
    return result


def warm_up_torch(device: str) -> None:
    """Pay torch's lazy imports before any timer runs: the first optimiser imports
    ``torch._dynamo`` (measured: 13 s on the loaded 2-core CPU, inside PPO's constructor)
    and the first backward pass initialises autograd. Counted in ``import_s``."""
    import torch

    w = torch.zeros(4, 4, device=device, requires_grad=True)
    opt = torch.optim.Adam([w], lr=1e-3)
    (torch.tanh(w @ w).sum()).backward()
    opt.step()
    if device == "cuda":
        torch.cuda.synchronize()


def device_name(device: str) -> str:
    """``cpu:cpu`` or ``gpu:<card>``, as ``environment_info`` names jax's devices."""
    if device == "cuda":
        import torch

        return f"gpu:{torch.cuda.get_device_name(0)}"
    return "cpu:cpu"

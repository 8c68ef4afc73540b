"""Physics profiles: the factory argument, what "fast" changes in each model, the config
and command line that carry it, and its drift from "faithful" (MJX CPU, float32).

What the fast profile may change is fixed (``gmmil_jax.envs.mujoco``): Newton iterations,
line-search iterations, and for humanoid the limb-limb contacts. Everything else
(integrator, timestep, frame skip, masses, joints, actuators, observation, reward,
termination) is compared with the faithful model field by field, without compiling.

Drift (``test_fast_hopper_stays_close_to_faithful``): hopper from the same 16 reset states
under the same random actions, both profiles side by side (``benchmarks/physics_drift.py``
computes the figures). Hopper has floor contacts, joint limits and terminations (its
random episodes end within ~20 steps) in one of the cheaper compiles, once per profile with
XLA's fast-compile preset at optimisation level 0 (the two MJX compiles are most of this
file's ~70 s of CPU time on a cold compilation cache, ~15 s on a warm one). Bounds, against
what this test measured on the CPU (16 copies; 32 in NOTES item 19):

* one step: observation RMS difference < 0.05 σ (measured 0.016 σ: one Newton step from
  the warm start is nearly the converged solve), mean |Δr| < 0.02 (0.002), no
  termination disagreement. A changed timestep, integrator or frame skip moves one step
  by O(0.1-1) σ (the fast timestep doubled: 0.30 σ, the test fails);
* 20 steps, by which the trajectories have parted (NOTES item 19): the first episode's
  mean return within 3 standard errors of the faithful one (measured z = 0.10), and
  termination disagreement ≤ 25% (measured 0%).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from gmmil_jax import data, envs, experts
from gmmil_jax.config import TrainConfig, from_dict, preset, to_dict, validate
from gmmil_jax.envs.mujoco import MUJOCO_TASKS

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

import env_throughput  # noqa: E402
import physics_drift  # noqa: E402

TASKS = list(MUJOCO_TASKS)


# ---------------------------------------------------------------------- the argument
def test_unknown_profile_and_faithful_only_tasks_are_one_clear_line():
    with pytest.raises(ValueError, match=r"valid profiles: faithful, fast") as err:
        envs.make_raw("hopper", physics="quick")
    assert str(err.value) == "unknown physics profile 'quick'; valid profiles: faithful, fast"
    with pytest.raises(ValueError, match=r"unknown physics profile"):
        envs.make("cartpole", num_envs=2, physics="")
    for name in ("cartpole", "acrobot", "mountaincar"):
        with pytest.raises(ValueError, match=rf"'{name}' has only 'faithful'") as err:
            envs.make(name, num_envs=2, physics="fast")
        assert "\n" not in str(err.value)
        assert envs.spec(name).physics_profile == "faithful"
        assert envs.make(name, physics="faithful").spec.physics_profile == "faithful"
    with pytest.raises(ValueError, match=r"'brax:hopper' has only 'faithful'"):
        envs.make_raw("brax:hopper", physics="fast")  # refused before brax builds anything
    with pytest.raises(ValueError, match=r"unknown task 'hoper'"):
        envs.make_raw("hoper", physics="fast")  # the task name is reported first
    envs.check_physics("humanoid", "fast")  # no model is built for the check


def _model_fields(m: mujoco.MjModel) -> dict:
    """Everything of the model a profile must not touch, as numpy arrays."""
    opt = m.opt
    fields = dict(
        timestep=opt.timestep,
        integrator=opt.integrator,
        solver=opt.solver,
        cone=opt.cone,
        tolerance=opt.tolerance,
        ls_tolerance=opt.ls_tolerance,
        gravity=opt.gravity,
        disableflags=opt.disableflags,
        enableflags=opt.enableflags,
        noslip_iterations=opt.noslip_iterations,
    )
    for name in (
        "nq nv nu nbody ngeom qpos0 body_mass body_inertia body_pos body_quat jnt_range "
        "jnt_limited dof_damping dof_armature dof_frictionloss actuator_gear "
        "actuator_ctrlrange geom_size geom_type geom_friction geom_condim geom_margin "
        "geom_solref geom_solimp jnt_stiffness"
    ).split():
        fields[name] = getattr(m, name)
    return {k: np.array(v) for k, v in fields.items()}


@pytest.mark.parametrize("name", TASKS)
def test_fast_changes_only_solver_effort_and_contacts(name):
    faithful, fast = envs.make_raw(name), envs.make_raw(name, physics="fast")
    assert faithful.spec.physics_profile == "faithful" and fast.spec.physics_profile == "fast"
    assert dataclasses.replace(fast.spec, physics_profile="faithful") == faithful.spec
    # the default is the class's own spec, on the backend "auto" chose (C engine on a CPU)
    auto = envs.resolve_backend("auto")
    assert faithful.spec == dataclasses.replace(MUJOCO_TASKS[name].spec, backend=auto)
    assert envs.make(name, num_envs=2, physics="fast").spec == fast.spec
    assert fast.frame_skip == faithful.frame_skip and fast.dt == faithful.dt
    a, b = _model_fields(faithful.mj_model), _model_fields(fast.mj_model)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=f"{name}: fast changed {key}")

    # faithful: the XML's solver effort (humanoid: 50 iterations), Newton
    m, f = faithful.mj_model, fast.mj_model
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    assert (m.opt.iterations, m.opt.ls_iterations) == ((50 if name == "humanoid" else 100), 50)
    assert (f.opt.iterations, f.opt.ls_iterations) == (1, 4)

    # contacts: unchanged except humanoid, which keeps exactly its body-floor pairs
    pairs_a, pairs_b = _contact_pairs(m), _contact_pairs(f)
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    if name == "humanoid":
        assert len(pairs_a) > 100 and pairs_b == {p for p in pairs_a if floor in p}
        assert len(pairs_b) == m.ngeom - 1  # every body geom against the floor
    else:
        assert pairs_b == pairs_a


def _contact_pairs(m: mujoco.MjModel) -> set[tuple[int, int]]:
    """Geom pairs that may collide: contype/conaffinity match, not the same body, parent
    and child filtered (MuJoCo's rules, as MJX applies them)."""
    pairs = set()
    for g1 in range(m.ngeom):
        for g2 in range(g1 + 1, m.ngeom):
            b1, b2 = m.geom_bodyid[g1], m.geom_bodyid[g2]
            if b1 == b2:
                continue
            w1, w2 = m.body_weldid[b1], m.body_weldid[b2]
            p1, p2 = m.body_weldid[m.body_parentid[w1]], m.body_weldid[m.body_parentid[w2]]
            if w1 != 0 and w2 != 0 and (w1 == p2 or w2 == p1):
                continue
            if (m.geom_contype[g1] & m.geom_conaffinity[g2]) or (
                m.geom_contype[g2] & m.geom_conaffinity[g1]
            ):
                pairs.add((g1, g2))
    return pairs


# --------------------------------------------------------------- config, trainer, CLI
def test_config_carries_one_profile_to_every_environment(tmp_path):
    from gmmil_jax.runs import cpu_warning
    from gmmil_jax.trainer import Trainer

    config = preset(
        "hopper",
        algo="true-reward",
        physics="fast",
        num_envs=2,
        rollout_length=4,
        eval_episodes=2,
        value={"minibatches": 2},
        obs_norm="running",
    )
    validate(config)
    trainer = Trainer(config)  # builds its environments; nothing compiles yet
    assert trainer.spec.physics_profile == "fast"
    assert trainer.env.spec.physics_profile == trainer.eval_env.spec.physics_profile == "fast"
    assert trainer.env.unwrapped.mj_model.opt.iterations == 1
    # the resolved config round-trips; a config.json written before profiles is faithful
    assert from_dict(TrainConfig, to_dict(config)).physics == "fast"
    old = {k: v for k, v in to_dict(TrainConfig()).items() if k != "physics"}
    assert from_dict(TrainConfig, old).physics == "faithful"
    # the CPU time estimate says its rate is faithful physics'
    assert "with faithful physics" in cpu_warning(preset("humanoid", algo="gmmil", physics="fast"))
    assert "faithful" not in cpu_warning(preset("humanoid", algo="gmmil"))
    with pytest.raises(ValueError, match="'cartpole' has only 'faithful'"):
        validate(dataclasses.replace(TrainConfig(), physics="fast"))
    with pytest.raises(ValueError, match="unknown physics profile"):
        validate(dataclasses.replace(TrainConfig(), env="hopper", physics="turbo"))


def test_command_line_flag(capsys):
    from gmmil_jax import run

    assert run.main(["--env", "cartpole", "--physics", "fast"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(err) == 1 and "'cartpole' has only 'faithful'" in err[0]
    with pytest.raises(SystemExit) as exit_info:
        run.main(["--env", "hopper", "--physics", "turbo"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'turbo'" in capsys.readouterr().err
    assert "--physics {faithful,fast}" in run.build_parser().format_help()


def _hopper_demos(path, physics=None):
    spec = envs.spec("hopper")
    rng = np.random.default_rng(0)
    n, t = 2, 5
    meta = dict(
        schema_version=data.SCHEMA_VERSION,
        task="hopper",
        task_version="v4",
        num_trajectories=n,
        seed=0,
        expert_return=1.0,
    )
    if physics:
        meta["physics_profile"] = physics
    demos = data.Demonstrations(
        rng.normal(size=(n, t, spec.obs_dim)).astype(np.float32),
        rng.uniform(-1, 1, size=(n, t, spec.action_dim)).astype(np.float32),
        np.full(n, t, np.int32),
        np.ones(n, np.float32),
        meta,
    )
    data.save(path, demos)
    return str(path)


def test_demonstrations_of_another_profile_warn_in_one_line(tmp_path, monkeypatch):
    fast_demos = _hopper_demos(tmp_path / "fast.npz", "fast")
    plain = _hopper_demos(tmp_path / "plain.npz")  # no profile recorded: gymnasium's physics
    base = preset("hopper", algo="gmmil")
    assert experts.physics_warning(dataclasses.replace(base, demos=plain)) is None
    warning = experts.physics_warning(dataclasses.replace(base, demos=plain, physics="fast"))
    assert warning and "'faithful' physics" in warning and "'fast'" in warning
    assert "\n" not in warning
    assert (
        experts.physics_warning(dataclasses.replace(base, demos=fast_demos, physics="fast")) is None
    )
    assert "'fast' physics" in experts.physics_warning(dataclasses.replace(base, demos=fast_demos))
    # training on the true reward imitates nothing; no expert yet: its own error follows
    assert experts.physics_warning(preset("hopper", algo="true-reward", physics="fast")) is None
    monkeypatch.setattr(experts, "EXPERTS_DIR", tmp_path / "experts")
    assert experts.physics_warning(preset("hopper", algo="gmmil", physics="fast")) is None
    (tmp_path / "experts" / "hopper").mkdir(parents=True)
    (tmp_path / "experts" / "hopper" / "expert.json").write_text('{"physics_profile": "faithful"}')
    warning = experts.physics_warning(preset("hopper", algo="gmmil", physics="fast"))
    assert warning and warning.startswith("hopper: the demonstrations were recorded under")
    monkeypatch.undo()
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not an npz")
    assert experts.physics_warning(dataclasses.replace(base, demos=str(broken))) is None
    # the shipped experts' record (classic tasks) says faithful
    record = json.loads((experts.expert_dir("cartpole") / "expert.json").read_text())
    assert record.get("physics_profile", "faithful") == "faithful"
    assert experts.physics_warning(preset("cartpole", algo="gmmil")) is None


def test_throughput_rows_keep_the_first_profile_on_top():
    """env_throughput.py --physics faithful fast: what table.py and budget.py read (the
    top-level figures) stays the faithful profile's; fast sits beside it with its ratio."""

    def row(physics, ours_s, raw_s):
        return dict(
            task="hopper",
            num_envs=128,
            physics=physics,
            ours=dict(seconds=ours_s, steps_per_s=1000 / ours_s),
            raw_mjx=dict(seconds=raw_s, steps_per_s=1000 / raw_s),
            ours_over_raw=raw_s / ours_s,
        )

    merged = env_throughput.merge_profiles([row("faithful", 4.0, 3.0), row("fast", 1.0, 0.5)])
    assert merged["physics"] == "faithful" and merged["ours"]["seconds"] == 4.0
    assert merged["by_physics"]["fast"]["ours"]["seconds"] == 1.0
    assert merged["fast_over_faithful"] == dict(ours=4.0, raw_mjx=6.0)
    assert env_throughput.merge_profiles([row("fast", 1.0, 0.5)])["physics"] == "fast"


# ---------------------------------------------------------------------------- drift
def test_drift_summary_on_known_rollouts():
    """The drift figures of hand-made rollouts (T=3, B=2, D=2)."""
    obs = np.array([[[0.0, 1.0], [2.0, 1.0]], [[1.0, 1.0], [3.0, 1.0]], [[2.0, 1.0], [4.0, 1.0]]])
    reward = np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]])
    done = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 0.0]])  # copy 1 ends at step 2
    shifted = obs.copy()
    shifted[:, :, 0] += 0.1
    fast_done = np.zeros_like(done)  # copy 1 does not end in the other rollout
    s = physics_drift.drift_summary(
        (obs, reward, done), (shifted, reward + 0.5, fast_done), horizons=(1, 3)
    )
    sigma0 = obs[..., 0].std()
    one = s["steps"]["1"]
    assert one["compared"] == 2 and one["termination_disagreement"] == 0.0
    # entry 0 moved by 0.1/σ, entry 1 (constant) not at all: RMS over both entries
    assert one["obs_rel_rms"] == pytest.approx(np.sqrt((0.1 / sigma0) ** 2 / 2))
    assert one["reward_mean_abs_diff"] == pytest.approx(0.5)
    three = s["steps"]["3"]
    assert three["compared"] == 1 and three["termination_disagreement"] == 0.5
    ret = s["first_episode_return"]
    assert ret["faithful_mean"] == pytest.approx((3.0 + 4.0) / 2)  # copy 1: steps 1-2
    assert ret["fast_mean"] == pytest.approx((4.5 + 7.5) / 2)


@pytest.mark.slow
def test_fast_hopper_stays_close_to_faithful():
    # XLA's fast-compile preset at backend optimisation level 0: a third less compile
    # time than the preset alone (the rollout runs slower, which costs nothing here)
    options = dict(physics_drift.FAST_COMPILE, xla_backend_optimization_level=0)
    r = physics_drift.measure("hopper", num_envs=16, length=20, seed=0, compiler_options=options)
    one, twenty = r["steps"]["1"], r["steps"]["20"]
    print(
        f"hopper fast vs faithful: step 1 {one}, step 20 {twenty}, "
        f"returns {r['first_episode_return']}, timing {r['timing']}"
    )
    assert one["compared"] == 16
    assert one["obs_rel_rms"] < 0.05, one
    assert one["reward_mean_abs_diff"] < 0.02, one
    assert one["termination_disagreement"] == 0.0, one
    assert twenty["termination_disagreement"] <= 0.25, twenty
    ret = r["first_episode_return"]
    assert ret["faithful_mean"] > 5.0  # episodes long enough that the return means something
    assert abs(ret["z"]) < 3.0, ret
    # the two rollouts do differ (the profile is in effect), and stay finite
    assert one["obs_rel_max"] > 0.0
    assert (
        r["settings"]["fast"]["iterations"] == 1 and r["settings"]["faithful"]["iterations"] == 100
    )

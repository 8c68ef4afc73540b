"""The pure parts of the benchmark scripts: the scaling fit, the results table reader and
experiments/budget.py's estimate.

The scripts live in benchmarks/ (run as ``python benchmarks/<script>.py``), so that folder
is put on the import path here.
"""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from _scripts import load_script

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

import scaling  # noqa: E402
import table  # noqa: E402


def test_loglog_slope_recovers_a_power_law():
    x = np.array([500, 1000, 2000, 4000])
    assert scaling.loglog_slope(x, 3.0 * x**1.7) == pytest.approx(1.7)
    assert scaling.loglog_slope(x, np.full(4, 2.0)) == pytest.approx(0.0, abs=1e-12)
    assert math.isnan(scaling.loglog_slope([1000], [1.0]))


def test_summarise_ratios_follow_the_work_model():
    rows = [
        dict(n=n, m=1000, runs=1, seconds_per_iteration=t)
        for n, t in [(2000, 0.4), (500, 0.05), (1000, 0.12)]  # unsorted on purpose
    ]
    s = scaling.summarise(rows, "gmmil", "n")
    assert s["sizes"] == [500, 1000, 2000]
    # N(N+M): 500·1500, 1000·2000, 2000·3000
    assert [r["model"] for r in s["ratios"]] == pytest.approx([1.0, 8 / 3, 8.0])
    assert [r["measured"] for r in s["ratios"]] == pytest.approx([1.0, 2.4, 8.0])
    assert s["slope_last_step"] == pytest.approx(math.log2(0.4 / 0.12))
    gail = scaling.summarise(rows, "gail", "n")
    assert [r["model"] for r in gail["ratios"]] == pytest.approx([1.0, 2.0, 4.0])
    assert gail["model_slope"] == pytest.approx(1.0)


def test_fit_terms_recovers_the_cost_of_each_term():
    a, b, c = 5e-3, 2e-5, 1e-8  # per run, per policy pair, per kernel evaluation
    sizes = [(500, 1000, 1), (1000, 1000, 1), (4000, 1000, 1), (2000, 250, 1), (2000, 1000, 4)]
    rows = [
        dict(n=n, m=m, runs=r, seconds_per_iteration=r * (a + b * n + c * n * (n + m)))
        for n, m, r in sizes
    ]
    fit = scaling.fit_terms(rows, "gmmil")
    assert (fit["per_run_s"], fit["per_pair_s"], fit["per_kernel_eval_s"]) == pytest.approx(
        (a, b, c), rel=1e-6
    )
    assert fit["max_relative_error"] < 1e-6
    share = fit["points"][2]["quadratic_share"]  # N = 4000, M = 1000
    assert share == pytest.approx(c * 4000 * 5000 / rows[2]["seconds_per_iteration"])
    # GAIL's model has no kernel term: the fit leaves it at zero
    gail = scaling.fit_terms(rows, "gail")
    assert gail["per_kernel_eval_s"] == 0.0 and gail["max_relative_error"] > 0.1
    assert scaling.fit_terms(rows[:2], "gmmil") is None


def test_table_reads_both_env_throughput_layouts_and_skips_bad_files(tmp_path):
    env = dict(device="cpu:cpu", commit="abc1234")

    def row(task, b, ours, raw):
        return dict(
            task=task,
            num_envs=b,
            ours=dict(steps_per_s=ours),
            raw_mjx=dict(steps_per_s=raw),
            ours_over_raw=ours / raw,
        )

    (tmp_path / "env-throughput-cpu-cpu.json").write_text(
        json.dumps(
            dict(
                environment=env,
                runs=[dict(results=[row("hopper", 128, 100.0, 200.0)])],
                results=[row("hopper", 1000, 300.0, 400.0), row("ant", 128, 5.0, 10.0)],
            )
        )
    )
    s = scaling.summarise(
        [dict(n=n, m=10, runs=1, seconds_per_iteration=n**2 / 1e6) for n in (100, 200)],
        "gmmil",
        "n",
    )
    (tmp_path / "scaling-cartpole-cpu-cpu.json").write_text(
        json.dumps(dict(environment=env, task="cartpole", sweeps=dict(n=dict(gmmil=s))))
    )
    (tmp_path / "peer-imitation-gail-cartpole-cpu-cpu.json").write_text(
        json.dumps(
            dict(
                environment=dict(env, torch_device="cpu", torch_threads=2),
                task="cartpole",
                peer="imitation GAIL",
                target_return=195.0,
                seeds=[
                    dict(seed=0, reached=dict(env_steps=65536, train_s=33.7)),
                    dict(seed=1, reached=None),
                ],
            )
        )
    )
    (tmp_path / "witness-cpu-cpu.json").write_text("{not json")
    (tmp_path / "notes.json").write_text("{}")
    rows, notes = table.collect(tmp_path)
    # the largest batch per task, whichever layout it came from
    assert rows["env-throughput"] == [
        ["hopper", "mjx", "faithful", 1000, 300.0, 400.0, 0.75, "cpu:cpu @abc1234"],
        ["ant", "mjx", "faithful", 128, 5.0, 10.0, 0.5, "cpu:cpu @abc1234"],
    ]
    assert rows["throughput"] == []  # "env-throughput-…" is not read as "throughput-…"
    [(task, algo, span, slope_n, *_)] = rows["scaling"]
    assert (task, algo, span, slope_n) == ("cartpole", "gmmil", "100→200", "2.00 (1.93)")
    assert rows["peer-imitation"] == [
        ["cartpole", "imitation GAIL", 0, 195.0, 65536, 33.7, "cpu, 2 threads", "cpu:cpu @abc1234"],
        [
            "cartpole",
            "imitation GAIL",
            1,
            195.0,
            "not reached",
            None,
            "cpu, 2 threads",
            "cpu:cpu @abc1234",
        ],
    ]
    assert any("witness-cpu-cpu.json: unreadable" in n for n in notes)
    assert any("notes.json: not a known" in n for n in notes)
    text = table.markdown(["a", "b"], [[1234567.0, None]])
    assert text.splitlines()[-1] == "| 1,234,567 | – |"


def test_table_reads_every_committed_result():
    """Each file in benchmarks/results/ gives its rows: none crashes the table, and a named
    benchmark result the reader cannot parse shows up as a note (here: none does)."""
    rows, notes = table.collect(Path(table.__file__).parent / "results")
    assert [n for n in notes if "unreadable" in n] == []
    gpu = [r for r in rows["env-throughput"] if "NVIDIA" in r[-1]]
    assert {(r[0], r[2]) for r in gpu} >= {("hopper", "faithful"), ("hopper", "fast")}
    assert any(r[1] == "mujoco" for r in rows["env-throughput"])  # the C engine's files
    assert any(r[:2] == ["hopper", "gmmil"] and "NVIDIA" in r[-1] for r in rows["profile"])


def test_a_cut_profile_keeps_the_phases_it_measured(tmp_path, monkeypatch, capsys):
    """profile_iteration.py writes its JSON after every phase: killed while timing the third
    phase (here: an exception from its timer), the file holds the first two, marked
    ``complete: false``, and the table reader skips the partial row."""
    import profile_iteration

    calls = []
    real = profile_iteration.best_time

    def cut_at_third(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt("cut")
        return real(*args, **kwargs)

    monkeypatch.setattr(profile_iteration, "best_time", cut_at_third)
    argv = ["profile_iteration.py", "--env", "cartpole", "--num-envs", "4"]
    argv += ["--rollout-length", "10", "--repeats", "1", "--out", str(tmp_path)]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(KeyboardInterrupt):
        profile_iteration.main()
    (path,) = tmp_path.glob("profile-gmmil-*.json")
    (row,) = json.loads(path.read_text())["results"]
    assert row["complete"] is False and row["task"] == "cartpole"
    assert list(row["phases"]) == ["init_s", "rollout", "cost"]
    assert all(row["phases"][k]["seconds"] > 0 for k in ("rollout", "cost"))
    out = capsys.readouterr().out
    assert "rollout: compile" in out and "cost: compile" in out and "gae" not in out
    assert table.profile_rows(json.loads(path.read_text())) == []


def test_budget_says_when_its_rate_was_measured_below_the_sweeps_batch(capsys, monkeypatch):
    """experiments/budget.py on the committed hopper GPU file (1,000 environments): a 12-run
    sweep steps 12,000 at once, so its row is an upper estimate; measured at the sweep's
    batch or above, a floor. The env part is R · iterations · 50,000 / rate."""
    budget = load_script("experiments/budget.py")
    assert budget.bound(1000, 12) == "upper estimate"
    assert budget.bound(12_000, 12) == budget.bound(16_000, 12) == "floor"
    b = budget.budget("hopper", 10_000.0, None, seeds=3)
    assert b["runs"] == 12 and b["env_s"] == pytest.approx(12 * 500 * 50_000 / 10_000)
    results = Path(table.__file__).parent / "results"
    hopper = results / "env-throughput-hopper-gpu-NVIDIA_H200.json"
    monkeypatch.setattr(sys, "argv", ["budget.py", str(hopper)])
    budget.main()
    out = capsys.readouterr().out
    (row,) = [line for line in out.splitlines() if line.startswith("| hopper")]
    assert "16,412 (env, 1000, gpu:NVIDIA H200)" in row and "| 12,000 |" in row
    assert row.endswith("(upper estimate) |") and "(upper estimate)." in out


def test_budget_takes_the_trainers_iteration_rate_where_it_is_faster(capsys, monkeypatch):
    """With hopper's whole-iteration file beside its env file (H200: 47,935 steps/s at 4,000
    environments against the env loop's 16,412 at 1,000) the budget uses the iteration's rate
    and says so; the env file alone keeps the env rate (test above)."""
    budget = load_script("experiments/budget.py")
    results = Path(table.__file__).parent / "results"
    files = [results / "env-throughput-hopper-gpu-NVIDIA_H200.json",
             results / "throughput-hopper-gpu-NVIDIA_H200.json"]
    docs = [json.loads(f.read_text()) for f in files]
    batch, rate, device, source = budget.steps_per_s(docs)["hopper"]
    iteration = max(r["iteration"]["steps_per_s"] for r in docs[1]["results"])
    assert (batch, source, rate) == (4000, "iteration", iteration) and rate > 40_000
    monkeypatch.setattr(sys, "argv", ["budget.py", *map(str, files)])
    budget.main()
    (row,) = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| hopper")]
    assert f"{iteration:,.0f} (iteration, 4000, gpu:NVIDIA H200)" in row
    env_only = budget.budget("hopper", 16_412.0, None, seeds=3)["env_s"]
    assert budget.budget("hopper", iteration, None, seeds=3)["env_s"] < env_only / 2


def test_time_to_score_scores_the_mode_or_the_samples_and_keeps_both(capsys):
    """benchmarks/time_to_score.py on a tiny cartpole run: the target is judged on the figure
    ``on`` names (the curve's ``eval_return`` is that one of the two it keeps); a target below
    any return is reached at the first chunk, one above every return never."""
    tts = load_script("benchmarks/time_to_score.py")
    from gmmil_jax.config import preset

    config = preset("cartpole", algo="gmmil", num_trajs=1, num_envs=4, rollout_length=20,
                    chunk_size=1, iterations=2, eval_episodes=2)  # fmt: skip
    for on, key in (("mode", "eval_return_mode"), ("sampled", "eval_return_sampled")):
        got = tts.time_to_target(config, -1e9, 2, on)
        assert got["scored_on"] == on and got["reached"]["iteration"] == 1
        assert [p["eval_return"] for p in got["curve"]] == [p[key] for p in got["curve"]]
    capsys.readouterr()
    never = tts.time_to_target(config, 1e9, 2, "mode")
    assert never["reached"] is None and len(never["curve"]) == 2
    # a line before the chunk's compile and one per chunk, so a cut run shows where it stood
    printed = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in printed] == [
        "  gmmil init (its first rollout compiled and run)",
        "  gmmil waiting for a 1-iteration chunk and the evaluation to compile, then training",
        "  gmmil iteration 1",
        "  gmmil iteration 2",
    ]
    assert all("s since init began" in line for line in printed[2:])
    with pytest.raises(ValueError, match="mode"):
        tts.time_to_target(config, 0.0, 2, "best")


def test_a_file_of_several_calls_names_each_calls_device_and_the_budget_reads_it(capsys,
                                                                                monkeypatch):
    """The committed backends file keeps its environment per call (``runs``), none at the
    top: the table names each row's device from its call (not "?"), and budget.py reads the
    file and, with no witness rate, leaves the GMMIL and total columns blank, not NaN."""
    path = Path(table.__file__).parent / "results" / "env-throughput-backends-mujoco-cpu-cpu.json"
    doc = json.loads(path.read_text())
    assert "environment" not in doc
    rows = table.env_throughput_rows(doc)
    assert rows and all(row[-1].startswith("cpu:cpu @") for row in rows)
    budget = load_script("experiments/budget.py")
    monkeypatch.setattr(sys, "argv", ["budget.py", str(path)])
    budget.main()
    out = capsys.readouterr().out
    (row,) = [line for line in out.splitlines() if line.startswith("| hopper")]
    assert "(env, 1000, cpu:cpu)" in row and row.endswith("| – | – (upper estimate) |")
    assert "nan" not in out and "– (no witness rate)" in out


def test_evaluation_benchmark_checks_the_while_pair_against_the_full_scans(tmp_path, monkeypatch):
    """benchmarks/evaluation.py on cartpole (200-step limit): the script's own copy of the
    old full-length scans returns what ``Trainer.evaluate_modes`` does (it stops on more
    than rounding), and the pair steps as long as its longest first episode, under 2 × 200."""
    evaluation = load_script("benchmarks/evaluation.py")
    argv = ["evaluation.py", "--env", "cartpole", "--episodes", "6", "--seeds", "2",
            "--repeats", "1", "--out", str(tmp_path)]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    evaluation.main()
    (path,) = tmp_path.glob("evaluation-cartpole-*.json")
    doc = json.loads(path.read_text())
    assert doc["same_returns"] is True and doc["time_limit"] == 200
    assert doc["max_abs_difference"] == 0.0  # cartpole's integer-valued returns: exact
    steps = doc["rows"]["while_pair"]["steps"]
    assert steps == doc["max_first_episode_length"] and 0 < steps < 200  # random cartpole
    assert doc["rows"]["full_scans"]["steps"] == 400
    assert doc["ratios"]["steps"] == pytest.approx(400 / steps)


def test_a_cut_throughput_row_resumes_from_its_timed_rollout(tmp_path, monkeypatch, capsys):
    """throughput.py cut inside a batch size's iteration keeps its timed rollout under
    ``pending`` (the table reads no row from it); ``--resume`` on the same card times only the
    iteration, keeping the rollout's numbers, and skips a batch size already complete; other
    timing arguments measure afresh."""
    throughput = load_script("benchmarks/throughput.py")
    argv = ["throughput.py", "--env", "cartpole", "--num-envs", "4", "--rollout-length", "10",
            "--chunk", "1", "--repeats", "1", "--out", str(tmp_path)]  # fmt: skip
    real = throughput.bench_iteration

    def cut(*args, **kwargs):
        raise KeyboardInterrupt("cut")

    monkeypatch.setattr(throughput, "bench_iteration", cut)
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(KeyboardInterrupt):
        throughput.main()
    (path,) = tmp_path.glob("throughput-*.json")
    doc = json.loads(path.read_text())
    assert doc["results"] == [] and list(doc["pending"]) == ["cartpole/4"]
    assert table.throughput_rows(doc) == []
    rollout = doc["pending"]["cartpole/4"]
    assert rollout["steps_per_s"] > 0

    timed = []
    monkeypatch.setattr(throughput, "bench_rollout", lambda *a: timed.append(a) or rollout)
    monkeypatch.setattr(throughput, "bench_iteration", real)
    monkeypatch.setattr(sys, "argv", [*argv, "--resume"])
    throughput.main()
    doc = json.loads(path.read_text())
    assert timed == [] and doc["pending"] == {}
    (row,) = doc["results"]
    assert row["rollout"] == rollout and row["iteration"]["steps_per_s"] > 0
    assert "rollout from" in capsys.readouterr().out

    throughput.main()  # complete: skipped, nothing timed
    assert timed == [] and "already in" in capsys.readouterr().out
    assert json.loads(path.read_text())["results"] == [row]

    monkeypatch.setattr(sys, "argv", [*argv[:-4], "--repeats", "2", "--out", str(tmp_path),
                                      "--resume"])  # fmt: skip
    monkeypatch.setattr(throughput, "bench_iteration", cut)
    with pytest.raises(KeyboardInterrupt):
        throughput.main()
    assert len(timed) == 1 and "measuring afresh" in capsys.readouterr().out


def test_compile_overlap_times_each_start_and_writes_the_ratios(tmp_path, monkeypatch):
    """benchmarks/compile_overlap.py on cartpole, its fresh processes replaced by calls in
    this one: every mode starts a trainer (``ahead`` through the loop's ``compile_ahead``,
    ``side`` through ``compile_chunk_and_evaluation``), in rotating order, and the JSON
    holds each time, the best of each mode and its ratio against the first."""
    overlap = load_script("benchmarks/compile_overlap.py")
    from gmmil_jax.loop import core

    order, ahead = [], []
    real_ahead = core.compile_ahead

    def spy(*args):
        ahead.append(real_ahead(*args))
        return ahead[-1]

    def here(args, mode):
        order.append(mode)
        return overlap.start_once(args, mode)

    monkeypatch.setattr(core, "compile_ahead", spy)
    monkeypatch.setattr(overlap, "in_fresh_process", here)
    argv = ["compile_overlap.py", "--env", "cartpole", "--num-trajs", "1", "--num-envs", "4",
            "--rollout-length", "8", "--modes", "side", "ahead", "--repeats", "2",
            "--out", str(tmp_path)]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    overlap.main()
    assert order == ["side", "ahead", "ahead", "side"]
    assert len(ahead) == 2 and all(a is not None for a in ahead)
    (path,) = tmp_path.glob("compile-start-cartpole-*.json")
    doc = json.loads(path.read_text())
    assert [len(doc["runs"][k]) for k in ("side", "ahead")] == [2, 2]
    for row in doc["runs"]["side"] + doc["runs"]["ahead"]:
        assert 0 < row["init_s"] <= row["start_s"]
    best = {k: min(r["start_s"] for r in rows) for k, rows in doc["runs"].items()}
    assert doc["best_s"] == best
    assert doc["ratios"] == pytest.approx({"side": 1.0, "ahead": best["side"] / best["ahead"]})

"""The accelerator queue's dry run on the CPU (benchmarks/gpu_queue.sh, QUEUE_PROFILE=toy):
prepare, start, wait, copy, a cut, and two more holds that resume from what came back."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "benchmarks" / "gpu_queue.sh"
# The queue runs a snapshot of HEAD; its own files go on top as they are here, so that
# the test checks this version of them before it is committed.
OVERLAY = [
    "benchmarks/gpu_queue.py", "benchmarks/gpu_queue_profiles.py", "benchmarks/gpu_queue_pack.py",
    "benchmarks/gpu_queue.sh",
]  # fmt: skip


def _git_ok() -> bool:
    return (
        shutil.which("git") is not None
        and subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True
        ).returncode
        == 0
    )


def _sh(entry: str, env: dict, *args: str, timeout: float = 600) -> str:
    out = subprocess.run(
        ["bash", str(SCRIPT), entry, *args], cwd=REPO, env=env, capture_output=True,
        text=True, timeout=timeout,
    )  # fmt: skip
    assert out.returncode == 0, f"{entry}: {out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    return out.stdout


def _hold(env: dict, root: Path, out: Path, state: Path, **extra: str) -> str:
    """One hold: start, then wait; what came back goes into the carried state."""
    shutil.rmtree(root, ignore_errors=True)  # a fresh machine
    out.mkdir(parents=True)
    env = dict(env, QUEUE_ROOT=str(root), OUT=str(out), **extra)
    log = _sh("start", env) + _sh("wait", env)
    files = sorted(p.name for p in out.iterdir())
    assert len(files) <= 8, files
    assert all((out / f).stat().st_size <= 16 * 2**20 for f in files)
    for f in out.glob("*.tar.gz"):  # the copy out of files_at into .gpu/state
        shutil.copy2(f, state / f.name)
    return log


def _members(tar: Path) -> list[str]:
    with tarfile.open(tar) as t:
        return t.getnames()


@pytest.mark.slow
@pytest.mark.skipif(not _git_ok(), reason="needs the repository's git history (git archive)")
def test_queue_dry_run_start_wait_cut_resume(tmp_path):
    gpu = tmp_path / "gpu"
    state = gpu / "state"
    gpu.mkdir()
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"
    env = dict(
        os.environ, PATH=path, QUEUE_PROFILE="toy", QUEUE_SKIP_WHEELS="1",
        QUEUE_GPU_DIR=str(gpu), QUEUE_KEPT_STATE=str(tmp_path / "kept"), QUEUE_TOY_ALGOS="bc",
        QUEUE_TOY_BENCH=os.environ.get("QUEUE_TOY_BENCH", "witness"),
        QUEUE_WAIT_S="500", JAX_PLATFORMS="cpu",
    )  # fmt: skip
    env.pop("GMMIL_COMMIT", None)
    _sh("prepare", env, "--overlay", *OVERLAY)
    commit = (gpu / "commit").read_text().strip()
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True
    ).stdout.strip()
    assert commit.startswith(head + "+")

    # Hold 1, cut: the wait returns once the experts are recorded, then the machine "goes
    # back" (the detached queue is killed mid-way and its folder is gone).
    root = tmp_path / "root"
    log1 = _hold(env, root, tmp_path / "out1", state, QUEUE_WAIT_FOR="experts")
    assert "queue started" in log1 and "jax" in log1
    pid = int((root / "pid").read_text())
    try:
        os.killpg(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    status1 = json.loads((tmp_path / "out1" / "queue.json").read_text())
    assert status1["commit"] == commit
    assert status1["environment"]["commit"] == commit
    assert status1["environment"]["gmmil_jax"].startswith(str(root / "src"))  # the snapshot
    # The snapshot is HEAD plus benchmarks/ files: the code (gmmil_jax/, experiments/) is clean.
    assert status1["environment"].get("commit_state", "clean") == "clean"
    experts = next(i for i in status1["items"] if i["item"] == "experts")
    assert experts["tasks"]["cartpole"]["state"] == "trained"
    assert "experts/cartpole/expert.json" in _members(tmp_path / "out1" / "experts.tar.gz")

    # Hold 2: resumes from the carried tars; the toy target is never reached, so the
    # expert continues from the one that came back; everything else runs to the end.
    log2 = _hold(env, root, tmp_path / "out2", state)
    assert "resumes from" in log2 and "queue done" in log2
    qlog = (tmp_path / "out2" / "queue.log").read_text()
    assert "expert cartpole: continues from" in qlog
    with tarfile.open(tmp_path / "out2" / "experts.tar.gz") as t:
        record = json.load(t.extractfile("experts/cartpole/expert.json"))
    assert len(record["sessions"]) == 2  # the first hold's training and this one's
    assert record["environment"]["commit"] == commit
    bench = _members(tmp_path / "out2" / "bench.tar.gz")
    assert "bench/done/witness" in bench
    witness = [m for m in bench if m.startswith("bench/witness-") and m.endswith(".json")]
    with tarfile.open(tmp_path / "out2" / "bench.tar.gz") as t:
        assert json.load(t.extractfile(witness[0]))["environment"]["commit"] == commit
    with tarfile.open(tmp_path / "out2" / "sweep.tar.gz") as t:
        assert "sweep/done/sweep-cartpole" in t.getnames()
        sweep = json.load(t.extractfile("sweep/sweep-cartpole/cartpole.json"))
    assert sweep["algorithms"]["bc"]["complete"]
    assert sweep["environment"]["commit"] == commit
    extra = _members(tmp_path / "out2" / "extra.tar.gz")  # the headline run's folder
    assert "extra/done/headline" in extra
    assert any(m.startswith("extra/headline/") and m.endswith("summary.json") for m in extra)

    # Hold 3, nothing left but the expert (left out here): every finished item is skipped.
    _hold(env, root, tmp_path / "out3", state, QUEUE_EXPERTS="")
    qlog = (tmp_path / "out3" / "queue.log").read_text()
    assert "bench:witness: done in an earlier hold, skipped" in qlog
    assert "sweep:cartpole: done in an earlier hold, skipped" in qlog
    assert "headline: done in an earlier hold, skipped" in qlog
    status3 = json.loads((tmp_path / "out3" / "queue.json").read_text())
    assert [i["item"] for i in status3["items"]] == ["experts"]  # "nothing to train"


@pytest.mark.slow
@pytest.mark.skipif(not _git_ok(), reason="needs the repository's git history (git archive)")
def test_queue_order_runs_the_named_steps_in_that_order(tmp_path):
    """QUEUE_ORDER="classic sweep": issue 15's classic rows first, Fig. 1 after, nothing else
    (no experts, benchmarks or headline); an unknown step name stops the queue with one line."""
    gpu = tmp_path / "gpu"
    (gpu / "state").mkdir(parents=True)
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"
    env = dict(
        os.environ, PATH=path, QUEUE_PROFILE="toy", QUEUE_SKIP_WHEELS="1",
        QUEUE_GPU_DIR=str(gpu), QUEUE_KEPT_STATE=str(tmp_path / "kept"), QUEUE_TOY_ALGOS="bc",
        QUEUE_WAIT_S="400", JAX_PLATFORMS="cpu",
    )  # fmt: skip
    env.pop("GMMIL_COMMIT", None)
    _sh("prepare", env, "--overlay", *OVERLAY)
    root, out = tmp_path / "root", tmp_path / "out"
    log = _hold(env, root, out, gpu / "state", QUEUE_ORDER="classic sweep")
    assert "queue done" in log
    status = json.loads((out / "queue.json").read_text())
    assert [i["item"] for i in status["items"]] == ["classic:cartpole", "sweep:cartpole"]
    assert all(i["state"] == "done" for i in status["items"])
    with tarfile.open(out / "sweep.tar.gz") as t:
        names = t.getnames()
        classic = json.load(t.extractfile("sweep/classic-cartpole/cartpole.json"))
    assert "sweep/done/classic-cartpole" in names and "sweep/done/sweep-cartpole" in names
    assert classic["algorithms"]["fem"]["complete"] and list(classic["algorithms"]) == ["fem"]
    assert classic["seeds"] == [0]

    _hold(env, root, tmp_path / "out2", gpu / "state", QUEUE_ORDER="classic bogus")
    qlog = (tmp_path / "out2" / "queue.log").read_text()
    assert "QUEUE_ORDER: unknown step(s) ['bogus']" in qlog
    assert "classic:cartpole" not in qlog  # refused before any step ran


@pytest.mark.skipif(not _git_ok(), reason="needs the repository's git history (git archive)")
def test_snapshot_leaves_the_experts_to_the_tree_and_start_checks_them(tmp_path):
    """The shipped experts travel once (in the tree), not twice (tree and snapshot): the
    snapshot holds their checksums, and `start` refuses a tree whose experts differ."""
    gpu = tmp_path / "gpu"
    (gpu / "state").mkdir(parents=True)
    env = dict(os.environ, QUEUE_GPU_DIR=str(gpu), QUEUE_SKIP_WHEELS="1",
               QUEUE_KEPT_STATE=str(tmp_path / "kept"))  # fmt: skip
    _sh("prepare", env)
    members = _members(gpu / "src.tar.gz")
    assert "gmmil_jax/experts/__main__.py" in members  # the code stays in the snapshot
    assert not [m for m in members if m.startswith("gmmil_jax/experts/cartpole")]
    listed = (gpu / "experts.sha1").read_text().splitlines()
    assert "gmmil_jax/experts/cartpole/expert.json" in [line[42:] for line in listed]
    # one checksum off, as if the tree's cartpole expert were not the snapshot's
    bad = [("0" * 40 + line[40:]) if line.endswith("cartpole/expert.json") else line for line in listed]
    (gpu / "experts.sha1").write_text("\n".join(bad) + "\n")
    root = tmp_path / "root"
    out = subprocess.run(
        ["bash", str(SCRIPT), "start"], cwd=REPO, capture_output=True, text=True, timeout=120,
        env=dict(env, QUEUE_ROOT=str(root)),
    )  # fmt: skip
    assert out.returncode != 0
    assert "gmmil_jax/experts is not the snapshot's" in out.stdout + out.stderr
    assert not (root / "pid").exists()  # nothing started


@pytest.mark.skipif(not _git_ok(), reason="needs the repository's git history (git archive)")
def test_keep_commits_the_state_and_a_new_machine_prepares_from_it(tmp_path):
    """`keep` puts what a call brought back into .gpu/state and into the committed folder;
    `prepare` on a machine without .gpu/ (session 27 began on one) takes the committed copy,
    and a .gpu/state of its own wins over it."""
    files_at = tmp_path / "files_at"
    files_at.mkdir()
    piece = tmp_path / "piece"
    (piece / "bench" / "done").mkdir(parents=True)
    (piece / "bench" / "done" / "witness").write_text("{}")
    with tarfile.open(files_at / "bench.tar.gz", "w:gz") as tar:
        tar.add(piece / "bench", arcname="bench")
    (files_at / "queue.log").write_text("queue done\n")
    kept, old_gpu, new_gpu = tmp_path / "kept", tmp_path / "gpu-old", tmp_path / "gpu-new"
    env = dict(os.environ, QUEUE_SKIP_WHEELS="1", QUEUE_KEPT_STATE=str(kept))
    log = _sh("keep", dict(env, QUEUE_GPU_DIR=str(old_gpu)), str(files_at))
    back = REPO / log.split("kept in ")[1].split(":")[0]  # keep's copy, in the ignored .gpu-back/
    assert (back / "queue.log").is_file()
    shutil.rmtree(back)
    assert sorted(p.name for p in kept.iterdir()) == ["bench.tar.gz"]  # the tars only
    assert (old_gpu / "state" / "bench.tar.gz").is_file()
    out = _sh("prepare", dict(env, QUEUE_GPU_DIR=str(new_gpu)))
    assert f"state from {kept} (committed)" in out
    assert "bench/done/witness" in _members(new_gpu / "state" / "bench.tar.gz")
    (kept / "sweep.tar.gz").write_bytes((kept / "bench.tar.gz").read_bytes())
    out = _sh("prepare", dict(env, QUEUE_GPU_DIR=str(new_gpu)))  # its own state: kept as is
    assert "(committed)" not in out and not (new_gpu / "state" / "sweep.tar.gz").exists()


@pytest.mark.skipif(not _git_ok(), reason="needs the repository's git history (git archive)")
def test_prepare_refuses_a_wheel_folder_without_a_wheel_the_queue_imports(tmp_path):
    """A start spent on a device without mujoco-mjx would be a start lost: `prepare` (the
    real one, wheels checked) names the first missing wheel and writes no snapshot."""
    repo = tmp_path / "repo"
    subprocess.run(["git", "clone", "-q", str(REPO), str(repo)], check=True)
    shutil.copy2(SCRIPT, repo / "benchmarks" / "gpu_queue.sh")  # this version of it
    (repo / ".whl").mkdir()
    (repo / ".whl" / "mujoco-3.17.0-cp312-cp312-manylinux_2_28_x86_64.whl").write_bytes(b"")
    env = dict(os.environ, QUEUE_GPU_DIR=str(tmp_path / "gpu"),
               QUEUE_KEPT_STATE=str(tmp_path / "kept"))  # fmt: skip
    env.pop("QUEUE_SKIP_WHEELS", None)
    out = subprocess.run(
        ["bash", "benchmarks/gpu_queue.sh", "prepare"], cwd=repo, env=env, capture_output=True,
        text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 1, out.stdout + out.stderr
    assert "no mujoco-mjx wheel in .whl/: run 'bash benchmarks/gpu_queue.sh wheels' first" in out.stderr
    assert not (tmp_path / "gpu" / "src.tar.gz").exists()


def test_pack_leaves_a_too_large_checkpoint_behind_but_not_its_curves(tmp_path, monkeypatch):
    """A sweep's checkpoint over the file limit stays on the device; its curves.json (the
    record of where the stopped runs were) and the sweep's own files still come back."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    import gpu_queue_pack

    monkeypatch.setattr(gpu_queue_pack, "MAX_FILE", 4096)
    sweep = tmp_path / "root" / "work" / "sweep"
    (sweep / "ckpt" / "sweep-hopper" / "hopper-gmmil" / "state" / "50").mkdir(parents=True)
    (sweep / "ckpt" / "sweep-hopper" / "hopper-gmmil" / "state" / "50" / "blob").write_bytes(
        os.urandom(3 * 4096)  # incompressible: over the limit however packed
    )
    (sweep / "ckpt" / "sweep-hopper" / "hopper-gmmil" / "curves.json").write_text("{}")
    (sweep / "sweep-hopper").mkdir()
    (sweep / "sweep-hopper" / "hopper.json").write_text("{}")
    notes = gpu_queue_pack.pack(tmp_path / "root", tmp_path / "out")
    assert any("checkpoints left out" in n for n in notes)
    names = _members(tmp_path / "out" / "sweep.tar.gz")
    assert "sweep/ckpt/sweep-hopper/hopper-gmmil/curves.json" in names
    assert "sweep/sweep-hopper/hopper.json" in names
    assert not any(n.endswith("/blob") for n in names)


def test_a_sweeps_wall_budget_starts_only_chunks_that_fit():
    """sweep.py --max-minutes: after a chunk, the next one starts only if the slowest chunk
    so far would still end inside the budget (the queue kills a sweep at its budget)."""
    sys.path.insert(0, str(REPO / "experiments"))
    from sweep_runs import wall_budget

    (deadline,) = wall_budget("gmmil", 1.0)  # 60 s
    assert not deadline.passed({"loop": 30.0}, slowest=20.0)  # 30 + 20 ≤ 60: one more
    assert deadline.passed({"loop": 30.0}, slowest=40.0)  # it would end at 70 s: stop here
    assert wall_budget("gmmil", None) == []


def test_a_bench_family_selects_its_per_task_items():
    sys.path.insert(0, str(REPO / "benchmarks"))
    from gpu_queue import selected

    assert selected("env-throughput.ant", ["env-throughput", "witness"])
    assert selected("env-throughput.ant", ["env-throughput.ant"])
    assert not selected("env-throughput.ant", ["env-throughput.hopper", "witness"])
    assert not selected("witness-d14", ["witness"])  # a sibling item, not a family member
    assert selected("witness-d14", None)


def test_bench_items_run_in_the_order_queue_bench_names_them():
    sys.path.insert(0, str(REPO / "benchmarks"))
    from gpu_queue import in_order

    items = [(n, 1, []) for n in ("env-throughput.hopper", "env-throughput.humanoid", "witness",
                                  "throughput.hopper", "profile-gmmil.hopper")]  # fmt: skip
    names = [i[0] for i in in_order(items, ["profile-gmmil.hopper", "env-throughput", "witness"])]
    assert names == ["profile-gmmil.hopper", "env-throughput.hopper", "env-throughput.humanoid",
                     "witness"]  # fmt: skip
    assert [i[0] for i in in_order(items, None)] == [i[0] for i in items]
    assert in_order(items, ["peer"]) == []


def test_a_sweep_is_not_started_with_less_time_than_its_first_chunk_needs(tmp_path, monkeypatch):
    """Session 28: hopper's sweep was started with 223 s left and killed before its first
    chunk ended, so the hold's last minutes wrote nothing; the GPU profile now keeps it for
    a hold with ``sweep_min_s`` left and says so."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    from gpu_queue import Queue

    monkeypatch.setenv("QUEUE_PROFILE", "gpu")
    monkeypatch.setenv("QUEUE_BUDGET_S", "300")
    q = Queue(tmp_path)
    (tmp_path / "work").mkdir()
    q.expert_return = lambda folder: 3000.0
    q.call = lambda *a, **k: pytest.fail("a sweep started with too little time")
    q.sweep("sweep:hopper", "sweep", "hopper", [])
    assert q.p["sweep_min_s"] > 300
    assert q.status["items"][-1]["state"] == f"no time (needs {q.p['sweep_min_s']:.0f} s)"

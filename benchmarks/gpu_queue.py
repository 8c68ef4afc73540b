"""The accelerator work as one resumable queue (issue 19), driven by ``gpu_queue.sh``.

    python3 benchmarks/gpu_queue.py run  --root /tmp/queue   # the detached driver
    python3 benchmarks/gpu_queue.py pack --root /tmp/queue --out $OUT   # what is finished

``run`` works through the items below in order, inside a time budget counted from the
hold's start (``QUEUE_BUDGET_S``, default 1400 s: three ~9-minute device calls of one
~28-minute hold, less the transfers), under ``<root>/work``:

(a) ``experts``: every MuJoCo expert still short of its target (issue 16: 0.9 × GAIL's
    expert return; reacher −4.5), one ``python -m gmmil_jax.experts train`` process per
    task side by side on the GPU, continued (``--continue-from``) from the best expert
    known: an earlier hold's (carried back) or the snapshot's package (e.g. a CPU expert);
    a new expert replaces the old one only when its evaluated return is higher; then its
    demonstrations.
(b) ``bench:*``: env_throughput.py (both physics profiles), witness.py (N = 50,000,
    M = 12,000, D = 393, and hopper's D = 14), throughput.py and profile_iteration.py at
    GPU sizes, alone on the GPU. One marker per finished step.
(c) ``sweep:<task>``: Fig. 1 through experiments/sweep.py (hopper first) for each task whose
    expert exists; sweep.py itself resumes finished algorithms from the carried JSON and a
    stopped one from its checkpoints (when they were small enough to come back).
(d) ``fig2:hopper`` (GAIL's discriminator learning rates at 25 trajectories) and
    ``fig4:<task>`` (GMMIL-IS, GAIL-IS on hopper and halfcheetah).
(e) ``peer``: benchmarks/gpu_peer.sh (needs .gpu/peerwhl from peer_wheels.sh).
(f) ``headline``: ``python -m gmmil_jax.run --env humanoid`` (GMMIL, 240 trajectories),
    once the humanoid expert is at its target.
(g) ``classic``: issue 15's classic rows re-run with the fixed sampler and scoring
    (cartpole, acrobot, mountaincar; GMMIL, GAIL, GAIL λ = 1e-3, FEM, GTAL; 7 seeds, the
    protocol's 300 iterations): only when ``QUEUE_ORDER`` names it.
After (b), experiments/budget.py turns the measured throughput into each item's device
minutes (bench/budget.md).

``pack`` (``gpu_queue_pack.py``) tars each group of finished pieces (experts, bench, sweep,
figs, extra) into ``<out>/<group>.tar.gz`` (at most 16 MiB each; sweep checkpoints too
large to fit stay behind), and copies ``queue.log`` and ``queue.json`` (every item's state,
wall time and the environment: device, jax version, commit). Carried back in
``.gpu/state/``, those tars are what the next hold resumes from.

The items' sizes are ``gpu_queue_profiles.py``'s ``profile``: ``QUEUE_PROFILE=toy`` runs
the same items at toy sizes on classic control (the CPU dry run in tests/test_gpu_queue.py).
Both siblings are imported from the script's own folder (``python3 benchmarks/gpu_queue.py``
puts it on ``sys.path``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

# Siblings (the script's folder is on sys.path): the item sizes, and what goes back.
from gpu_queue_pack import pack
from gpu_queue_profiles import FIG1_ALGOS, profile


class Queue:
    def __init__(self, root: Path):
        self.root = root
        self.work = root / "work"
        self.src = root / "src"
        self.status_file = root / "queue.json"
        started = root / "started"
        self.t0 = float(started.read_text()) if started.is_file() else time.time()
        self.budget = float(os.environ.get("QUEUE_BUDGET_S", "1400"))
        self.p = profile(os.environ.get("QUEUE_PROFILE", "gpu"), self.work)
        self.status = dict(
            commit=os.environ.get("GMMIL_COMMIT"),
            profile=os.environ.get("QUEUE_PROFILE", "gpu"),
            budget_s=self.budget,
            started=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.t0)),
            environment=None,
            items=[],
        )

    # -- bookkeeping ---------------------------------------------------------------
    def left(self) -> float:
        return self.budget - (time.time() - self.t0)

    def log(self, msg: str) -> None:
        print(f"{time.strftime('%H:%M:%S')} [{time.time() - self.t0:6.0f} s] {msg}", flush=True)

    def record(self, item: str, state: str, t_start: float, **extra) -> None:
        row = dict(item=item, state=state, wall_s=round(time.time() - t_start, 1), **extra)
        self.status["items"].append(row)
        self.log(f"== {item}: {state} ({row['wall_s']} s){'  ' + str(extra) if extra else ''}")
        self.save_status()

    def save_status(self) -> None:
        tmp = self.status_file.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.status, indent=2) + "\n")
        tmp.replace(self.status_file)

    def done_marker(self, group: str, name: str) -> Path:
        return self.work / group / "done" / name

    def mark_done(self, group: str, name: str, **info) -> None:
        m = self.done_marker(group, name)
        m.parent.mkdir(parents=True, exist_ok=True)
        m.write_text(json.dumps(dict(info, commit=self.status["commit"], at=time.time())) + "\n")

    def env(self, **extra: str) -> dict:
        return dict(os.environ, **extra)

    def call(self, argv: list[str], timeout: float, log_file: Path, **env: str) -> int:
        """Run ``argv`` (python scripts relative to the snapshot) with a timeout; output
        appended to ``log_file``. Returns the exit status (124 on timeout)."""
        if argv[0].endswith(".py"):
            argv = [sys.executable, *argv]
        log_file.parent.mkdir(parents=True, exist_ok=True)
        with open(log_file, "a") as fh:
            fh.write(f"$ {' '.join(argv)}\n")
            fh.flush()
            proc = subprocess.Popen(
                argv, cwd=self.src, stdout=fh, stderr=subprocess.STDOUT, env=self.env(**env),
                start_new_session=True,
            )  # fmt: skip
            try:
                return proc.wait(timeout=max(timeout, 1))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, 9)
                proc.wait()
                fh.write(f"-- killed after {timeout:.0f} s\n")
                return 124

    # -- (a) experts ---------------------------------------------------------------
    @staticmethod
    def expert_return(folder: Path) -> float | None:
        try:
            return float(json.loads((folder / "expert.json").read_text())["eval_return"]["mean"])
        except (OSError, KeyError, ValueError):
            return None

    def experts(self) -> None:
        t = time.time()
        root = self.work / "experts"
        root.mkdir(parents=True, exist_ok=True)
        procs = {}
        for task in self.p["expert_tasks"]:
            target = self.p["targets"].get(task, float("inf"))
            here, shipped = root / task, self.src / "gmmil_jax" / "experts" / task
            known = [
                (r, f) for f in (here, shipped) if (r := self.expert_return(f)) is not None
            ]
            best_ret = max((r for r, _ in known), default=None)
            if best_ret is not None and best_ret >= target:
                self.log(f"expert {task}: {best_ret:.1f} >= target {target:.1f}, skipped")
                continue
            # Continue from the best that can be continued (kept its train_state/).
            best_ret, best = max(
                ((r, f) for r, f in known if (f / "train_state").is_dir()),
                default=(None, None), key=lambda x: x[0],
            )  # fmt: skip
            minutes = min(self.p["expert_minutes"], (self.left() - 150) / 60)
            if minutes < self.p["expert_min_minutes"]:
                self.log(f"expert {task}: no time left ({minutes:.1f} min)")
                continue
            new = root / f"{task}.new"
            shutil.rmtree(new, ignore_errors=True)
            argv = [sys.executable, "-m", "gmmil_jax.experts", "train", "--env", task,
                    *self.p["expert_args"], "--deadline-minutes", f"{minutes:.2f}",
                    "--out", str(new), "--run-dir", str(self.root / "runs")]  # fmt: skip
            if best is not None:
                argv += ["--continue-from", str(best)]
                self.log(f"expert {task}: continues from {best} (return {best_ret:.1f})")
            else:
                self.log(f"expert {task}: fresh (none known with a train_state/)")
            fh = open(root / f"{task}.log", "a")
            fh.write(f"$ {' '.join(argv)}\n")
            fh.flush()
            procs[task] = (
                subprocess.Popen(
                    argv, cwd=self.src, stdout=fh, stderr=subprocess.STDOUT,
                    env=self.env(XLA_PYTHON_CLIENT_MEM_FRACTION=self.p["mem"](task)),
                    start_new_session=True,
                ),
                fh, best_ret,
            )  # fmt: skip
        results = {}
        for task, (proc, fh, old) in procs.items():
            try:  # the deadline ends training; evaluation and saving follow
                rc = proc.wait(timeout=max(self.left() - 60, 1))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, 9)
                rc = proc.wait()
            fh.close()
            new, here = root / f"{task}.new", root / task
            ret = self.expert_return(new)
            if rc != 0 or ret is None:
                results[task] = dict(rc=rc, state="failed")
                continue
            if self.expert_return(here) is None or ret > self.expert_return(here):
                shutil.rmtree(here, ignore_errors=True)
                new.replace(here)
                kept = "new"
            else:
                shutil.rmtree(new)
                kept = "old"
            results[task] = dict(rc=rc, state="trained", new_return=ret, previous=old, kept=kept)
            if not (here / "demos.npz").is_file():
                rc = self.call(
                    [sys.executable, "-m", "gmmil_jax.experts", "demos", "--env", task,
                     "--num-trajs", str(self.p["demos"](task)), "--root", str(root)],
                    min(300, self.left() - 30), root / f"{task}.log",
                    XLA_PYTHON_CLIENT_MEM_FRACTION=self.p["mem"](task),
                )  # fmt: skip
                results[task]["demos_rc"] = rc
            self.log(f"expert {task}: {results[task]}")
        self.record("experts", "done" if procs else "nothing to train", t, tasks=results)

    def install_experts(self) -> None:
        """The queue's experts into the snapshot's package, where better than what it has."""
        root = self.work / "experts"
        for folder in sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []:
            task = folder.name
            if folder.suffix == ".new" or task == "done":
                continue
            mine, dest = self.expert_return(folder), self.src / "gmmil_jax" / "experts" / task
            theirs = self.expert_return(dest)
            if mine is None or (theirs is not None and theirs >= mine):
                continue
            shutil.rmtree(dest, ignore_errors=True)
            dest.mkdir(parents=True)
            for name in ("policy", "expert.json", "demos.npz"):
                if (folder / name).is_dir():
                    shutil.copytree(folder / name, dest / name)
                elif (folder / name).is_file():
                    shutil.copy2(folder / name, dest / name)
            self.log(f"expert {task} ({mine:.1f}) installed in the snapshot's package")

    # -- (b) benchmarks ------------------------------------------------------------
    def bench(self) -> None:
        for name, cap, argv in in_order(self.p["bench"], self.p.get("bench_steps")):
            item = f"bench:{name}"
            if self.done_marker("bench", name).exists():
                self.log(f"{item}: done in an earlier hold, skipped")
                continue
            if self.left() < 60:
                self.record(item, "no time", time.time())
                continue
            t = time.time()
            rc = self.call(argv, min(cap, self.left() - 30), self.work / "bench" / f"{name}.log",
                           XLA_PYTHON_CLIENT_MEM_FRACTION="0.75")  # fmt: skip
            if rc == 0:
                self.mark_done("bench", name, wall_s=time.time() - t)
            self.record(item, "done" if rc == 0 else f"rc {rc}", t)
        # Issue 19.4: each item's device minutes from what was measured (a CPU script).
        files = sorted(map(str, self.work.glob("bench/env-throughput-*.json")))
        files += sorted(map(str, self.work.glob("bench/env/*/env-throughput-*.json")))
        files += sorted(map(str, self.work.glob("bench/trainer/*/throughput-*.json")))
        files += sorted(map(str, self.work.glob("bench/witness-*.json")))
        both = any("env-throughput" in f for f in files) and any("witness" in f for f in files)
        if both and not self.done_marker("bench", "budget").exists():
            t = time.time()
            rc = self.call(["experiments/budget.py", *files], 60, self.work / "bench" / "budget.md",
                           JAX_PLATFORMS="cpu")  # fmt: skip
            if rc == 0:
                self.mark_done("bench", "budget")
            self.record("bench:budget", "done" if rc == 0 else f"rc {rc}", t)

    # -- (c), (d) sweeps -------------------------------------------------------------
    def sweep(self, item: str, group: str, task: str, args: list[str]) -> None:
        key = item.replace(":", "-")
        if self.done_marker(group, key).exists():
            self.log(f"{item}: done in an earlier hold, skipped")
            return
        if self.expert_return(self.src / "gmmil_jax" / "experts" / task) is None:
            self.record(item, "no expert", time.time())
            return
        need = self.p["sweep_min_s"]
        if self.left() < need:  # too little to compile, train a first chunk and write it
            self.record(item, f"no time (needs {need:.0f} s)", time.time())
            return
        t = time.time()
        out = self.work / group / key
        partial = out / f"{task}.json"
        if partial.is_file():  # packed while being written: start that task's JSON afresh
            try:
                json.loads(partial.read_text())
            except ValueError:
                self.log(f"{item}: {partial.name} came back unreadable; removed")
                partial.unlink()
        if "--algos" not in args:
            args = [*args, "--algos", *FIG1_ALGOS]
        # QUEUE_SWEEP_RESERVE_S: seconds each sweep leaves for the steps after it
        minutes = (self.left() - 150 - float(os.environ.get("QUEUE_SWEEP_RESERVE_S", "0"))) / 60
        argv = ["experiments/sweep.py", "--task", task, *args, "--out", str(out),
                "--checkpoint-dir", str(self.work / group / "ckpt" / key),
                "--max-minutes", f"{max(minutes, 0.5):.2f}"]  # fmt: skip
        rc = self.call(argv, self.left() - 20, out / "sweep.log",
                       XLA_PYTHON_CLIENT_MEM_FRACTION="0.75")  # fmt: skip
        complete = False
        try:
            res = json.loads((out / f"{task}.json").read_text())
            algos = args[args.index("--algos") + 1 :]
            algos = algos[: next((i for i, a in enumerate(algos) if a.startswith("--")), None)]
            complete = all(res["algorithms"].get(a, {}).get("complete") for a in algos)
        except (OSError, ValueError, KeyError):
            pass
        if rc == 0 and complete:
            self.mark_done(group, key, wall_s=time.time() - t)
        self.record(item, "done" if rc == 0 and complete else f"rc {rc}, partial", t)

    # -- (e) the peer, (f) the headline run -----------------------------------------------
    def peer(self) -> None:
        if self.done_marker("extra", "peer").exists() or self.left() < 300:
            self.record("peer", "done earlier" if self.left() >= 300 else "no time", time.time())
            return
        if not (self.src / ".peerwhl").is_dir():
            self.record("peer", "no .gpu/peerwhl carried", time.time())
            return
        t = time.time()
        out = self.work / "extra" / "peer"
        out.mkdir(parents=True, exist_ok=True)
        rc = self.call(["bash", "benchmarks/gpu_peer.sh"], self.left() - 20, out / "call.log",
                       OUT=str(out), CALL_SECONDS=str(int(min(570, self.left() - 30))))  # fmt: skip
        if rc == 0:
            self.mark_done("extra", "peer")
        self.record("peer", "done" if rc == 0 else f"rc {rc}", t)

    def headline(self) -> None:
        """``python -m gmmil_jax.run`` on one task (humanoid: GMMIL, 240 trajectories), its
        run folder (metrics per chunk with wall and compile time) under extra/headline."""
        task, args, cap, needs = self.p["headline"]  # needs: the expert's least return
        if self.done_marker("extra", "headline").exists():
            self.log("headline: done in an earlier hold, skipped")
            return
        expert = self.expert_return(self.src / "gmmil_jax" / "experts" / task)
        if expert is None or (needs is not None and expert < needs):
            self.record("headline", f"no {task} expert at its target", time.time())
            return
        minutes = min(cap, (self.left() - 90) / 60)
        if minutes < 2 and cap >= 2:
            self.record("headline", "no time", time.time())
            return
        t = time.time()
        out = self.work / "extra" / "headline"
        argv = [sys.executable, "-m", "gmmil_jax.run", "--env", task, *args,
                "--max-minutes", f"{minutes:.2f}", "--run-dir", str(out)]  # fmt: skip
        rc = self.call(argv, self.left() - 20, out / "run.log",
                       XLA_PYTHON_CLIENT_MEM_FRACTION="0.75")  # fmt: skip
        if rc == 0:
            self.mark_done("extra", "headline", wall_s=time.time() - t)
        self.record("headline", "done" if rc == 0 else f"rc {rc}", t)

    def environment(self) -> None:
        out = subprocess.run(
            [sys.executable, "-c",
             "import json, gmmil_jax, jax\n"
             "try:\n    from gmmil_jax.runs import environment_info\n"
             "except ImportError:\n    from gmmil_jax.trainer import environment_info\n"
             "print(json.dumps(dict(environment_info(), gmmil_jax=gmmil_jax.__file__)))"],
            cwd=self.src, capture_output=True, text=True, env=self.env(),
        )  # fmt: skip
        try:
            self.status["environment"] = json.loads(out.stdout.strip().splitlines()[-1])
        except (IndexError, ValueError):
            self.status["environment"] = dict(error=out.stderr[-2000:])
        self.log(f"environment: {self.status['environment']}")
        self.save_status()

    def run(self) -> None:
        self.work.mkdir(parents=True, exist_ok=True)
        self.log(f"queue starts: profile {self.status['profile']}, budget {self.budget:.0f} s, "
                 f"commit {self.status['commit']}")  # fmt: skip
        self.environment()
        for step in order():
            getattr(self, f"step_{step}")()
        self.log("queue done")

    # -- the steps, in the order QUEUE_ORDER names them ------------------------------------
    def step_experts(self) -> None:
        self.experts()
        self.install_experts()

    def step_bench(self) -> None:
        self.bench()

    def step_sweep(self) -> None:
        for task in self.p["sweep_tasks"]:
            self.sweep(f"sweep:{task}", "sweep", task, self.p["sweep_args"])

    def step_classic(self) -> None:
        """Issue 15's classic rows (7 seeds, the protocol's iterations, no plateau rule)."""
        tasks, args = self.p["classic"]
        for task in tasks:
            self.sweep(f"classic:{task}", "sweep", task, args)

    def step_fig2(self) -> None:
        if self.p["fig2"]:
            task, args = self.p["fig2"]
            self.sweep(f"fig2:{task}", "figs", task, [*self.p["sweep_args"], *args])

    def step_fig4(self) -> None:
        if self.p["fig4"]:
            tasks, args = self.p["fig4"]
            for task in tasks:
                self.sweep(f"fig4:{task}", "figs", task, [*self.p["sweep_args"], *args])

    def step_peer(self) -> None:
        if self.p["peer"]:
            self.peer()

    def step_headline(self) -> None:
        self.headline()


def selected(name: str, steps: list[str] | None) -> bool:
    """Whether ``QUEUE_BENCH``'s ``steps`` (None: all) name the bench item ``name``, itself
    or its family: ``env-throughput`` takes ``env-throughput.hopper`` and the other tasks."""
    return steps is None or _rank(name, steps) is not None


def _rank(name: str, steps: list[str]) -> int | None:
    """Where in ``steps`` the item ``name`` is named, itself or by its family (None: not)."""
    for key in (name, name.split(".")[0]):
        if key in steps:
            return steps.index(key)
    return None


def in_order(items: list[tuple], steps: list[str] | None) -> list[tuple]:
    """The bench ``items`` (name first) that ``steps`` select, in the order ``steps`` name
    them (a family keeps the profile's order inside it); ``steps`` None: all, as listed.
    ``QUEUE_BENCH="profile-gmmil.hopper env-throughput"`` runs the profile first."""
    if steps is None:
        return list(items)
    chosen = [item for item in items if selected(item[0], steps)]
    return sorted(chosen, key=lambda item: _rank(item[0], steps))


STEPS = ("experts", "bench", "sweep", "fig2", "fig4", "peer", "headline", "classic")
DEFAULT_ORDER = STEPS[:-1]  # issue 19's order; "classic" runs only when named


def order() -> list[str]:
    """The steps of this hold: ``QUEUE_ORDER`` (e.g. ``"sweep bench"``: Fig. 1 first, the
    benchmarks in what is left), default ``DEFAULT_ORDER`` (issue 19's)."""
    steps = os.environ.get("QUEUE_ORDER", " ".join(DEFAULT_ORDER)).split()
    unknown = [s for s in steps if s not in STEPS]
    if unknown:
        raise SystemExit(f"QUEUE_ORDER: unknown step(s) {unknown}; choose from {' '.join(STEPS)}")
    return steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("cmd", choices=["run", "pack"])
    ap.add_argument("--root", default="/tmp/queue")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    root = Path(args.root)
    if args.cmd == "run":
        try:
            Queue(root).run()
        finally:  # `wait` returns at once from here on, also after a crash
            (root / "done").write_text(f"{time.time()}\n")
    else:
        for note in pack(root, Path(args.out or os.environ["OUT"])):
            print("pack:", note)


if __name__ == "__main__":
    main()

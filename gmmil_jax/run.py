"""Command line: ``python -m gmmil_jax.run --env cartpole``.

Every option comes from the fields of ``gmmil_jax.config.TrainConfig`` (``--help``
lists them with their docstrings). The task's preset is applied first, then the flags.
``--resume [NAME]`` continues a run (the newest resumable one under ``--run-dir`` if no
name) from its last checkpoint, with the config it was started with: a finished run is
left as it is, ``--max-minutes`` and a larger ``--iterations`` apply, other flags are
refused. Ctrl-C ends the command within seconds at any point (``answer_ctrl_c``) with
one line saying what is kept (``interrupted_line``).

``--distributed`` joins the processes of a multi-host job (``jax.distributed``; see
``gmmil_jax.distributed``) before anything else touches JAX: one such command per host,
the runs split over the devices of all hosts, process 0 writing the run folder.

Errors the user can fix (unknown task, bad option value, missing or corrupt
checkpoint, unwritable run folder, divergence) print one line ``error: …`` and exit 2
without touching what is already saved.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import jax

from gmmil_jax import checkpoints, data, distributed, envs
from gmmil_jax.envs.engines import physics_error_message
from gmmil_jax.bc import train_bc
from gmmil_jax.config import (
    TrainConfig,
    add_config_arguments,
    config_from_args,
    preset,
    validate,
)
from gmmil_jax.experts import ExpertError, expert_data_for, expert_warning, physics_warning
from gmmil_jax.loop import TrainingDivergedError, train
from gmmil_jax.loop.core import COMPILE_AHEAD
from gmmil_jax.runs import (
    CLAIM_FILE,
    RunFolderError,
    check_run_name,
    cpu_warning,
    latest_run,
    load_run_config,
)


class _Parser(argparse.ArgumentParser):
    """Bad flags give the one-line ``error: …`` of every other bad input (exit 2)."""

    def error(self, message: str):
        self.exit(2, f"error: {message} (see python -m gmmil_jax.run --help)\n")


NOT_CONFIG = {
    "resume",
    "compile_cache",
    "distributed",
    "coordinator",
    "num_processes",
    "process_id",
    "distributed_timeout",
}
"""The command's own options (``build_parser``); every other one is a config field."""
RESUMABLE = {"run_dir", "max_minutes", "iterations"}
"""Config flags ``--resume`` honours: where the runs are, the wall budget, and a larger
``--iterations`` (the run is extended)."""

DEFAULT_COMPILE_CACHE = Path.home() / ".cache" / "gmmil_jax" / "xla"


def enable_compile_cache(directory: str) -> None:
    """Point JAX's persistent compilation cache at ``directory`` ('off': leave it off).

    A cached program is the same program (same HLO, same compiler), so results do not
    change; only the compile seconds in ``summary.json`` fall on a second run. A cache
    dir the user set for JAX itself (JAX_COMPILATION_CACHE_DIR) wins.
    """
    if directory == "off" or os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    jax.config.update("jax_compilation_cache_dir", directory)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


INTERRUPTED = "interrupted: the last checkpoint is kept; continue with --resume"
CTRL_C_GRACE_S = 3.0
"""Seconds a Ctrl-C waits for the Python-level KeyboardInterrupt before the process ends."""
_ANSWERED = threading.Event()
_WAKEUP: list[socket.socket] = []  # the wakeup socket pair, alive as long as the process
_RUN: list[Path | None] = []
"""Where this command writes: empty before anything is written, then the run folder
``train`` made or resumes (None: one it does not name, behavioural cloning's)."""


def _saved_step(path: Path | None) -> int | None:
    """The iteration of ``path``'s last checkpoint; None without one (or a half-written first)."""
    try:
        return None if path is None else checkpoints.latest_step(path / "checkpoints")
    except Exception:  # a half-written first checkpoint: not one to resume
        return None


def kept_checkpoint() -> str:
    """`` (<run> keeps its checkpoint at iteration N)`` for an error line, or ``""``."""
    path = _RUN[0] if _RUN else None
    step = _saved_step(path)
    return "" if step is None else f" ({path} keeps its checkpoint at iteration {step})"


def interrupted_line(saved_step: Callable[[Path], int | None] = _saved_step) -> str:
    """The one line a Ctrl-C prints: what is kept and how to go on (``saved_step(run)``:
    the run's last checkpoint; the watcher passes one it began reading at the signal).

    Interrupted while the task is built or the first programs compile, the run folder
    holds only its claim (``runs.CLAIM_FILE``, this process's): it is removed, so that the
    same ``--name`` can be started again (its "already exists" would send the user to a
    ``--resume`` with nothing to resume)."""
    if not _RUN:
        return "interrupted before anything was written"
    path = _RUN[0]
    if path is None:
        return INTERRUPTED
    step = saved_step(path)
    if step is not None:
        return (
            f"interrupted: {path} keeps its checkpoint at iteration {step}; continue with "
            f"`python -m gmmil_jax.run --run-dir {path.parent} --resume {path.name}`"
        )
    claim = path / CLAIM_FILE
    try:
        if [p.name for p in path.iterdir()] == [CLAIM_FILE] and (
            claim.read_text().strip() == str(os.getpid())
        ):
            claim.unlink()
            path.rmdir()
            return (
                f"interrupted before the first checkpoint: nothing was saved ({path} is "
                "removed); start again"
            )
    except OSError:
        pass
    return (
        f"interrupted before the first checkpoint: {path} holds nothing to resume; delete "
        "it and start again"
    )


def answer_ctrl_c(grace_s: float = CTRL_C_GRACE_S) -> None:
    """Make Ctrl-C end the command within seconds at any point.

    Python raises KeyboardInterrupt only when the main thread runs Python code; while XLA
    compiles or a compiled chunk runs (minutes for MuJoCo on a CPU) it would wait. The
    C-level signal handler still writes to ``signal.set_wakeup_fd`` at once: a watcher
    thread reading it gives the main thread ``grace_s`` to answer as usual, then ends the
    process (exit 130). Checkpoints are complete steps (``gmmil_jax.checkpoints``), so the
    last one stays readable and ``--resume`` continues from it.
    """
    if threading.current_thread() is not threading.main_thread():
        return
    default_unraisable = sys.unraisablehook

    def quiet_interrupts(unraisable) -> None:
        # A Ctrl-C landing in a callback Python cannot raise from (JAX's gc callback)
        # printed a traceback and was dropped; the watcher below answers it instead.
        if not isinstance(unraisable.exc_value, KeyboardInterrupt):
            default_unraisable(unraisable)

    sys.unraisablehook = quiet_interrupts
    read_end, write_end = socket.socketpair()
    _WAKEUP[:] = [read_end, write_end]
    write_end.setblocking(False)
    signal.set_wakeup_fd(write_end.fileno(), warn_on_full_buffer=False)

    def watch() -> None:
        while True:
            data = read_end.recv(64)
            if signal.SIGINT in data:
                # The checkpoint folder is read from the signal on (read only: the line
                # itself, which may remove a bare claim, waits for the grace), so that a
                # busy interpreter (a second thread compiling) has the grace to answer in.
                found: list[int | None] = []
                run = _RUN[0] if _RUN else None
                probe = threading.Thread(
                    target=lambda: found.append(_saved_step(run)), daemon=True
                )
                probe.start()
                time.sleep(grace_s)
                if not _ANSWERED.is_set():  # else the main thread said it already
                    # Reading the checkpoint folder must not hold up the exit (a lock
                    # of the blocked main thread): the generic line a second later.
                    line = [INTERRUPTED]

                    def read() -> None:
                        probe.join()
                        line[0] = interrupted_line(
                            lambda path: found[0] if path == run else _saved_step(path)
                        )

                    reader = threading.Thread(target=read, daemon=True)
                    reader.start()
                    reader.join(1.0)
                    print(line[0], file=sys.stderr, flush=True)
                os._exit(130)

    threading.Thread(target=watch, name="ctrl-c", daemon=True).start()


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="python -m gmmil_jax.run",
        description=(
            "Imitation learning inside one compiled JAX loop: GMMIL (default), GMMIL with "
            "importance-weighted updates, GAIL, FEM, GTAL (all with TRPO) or behavioural "
            "cloning, from the shipped expert demonstrations; --algo true-reward trains on "
            "the task's own reward."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    add_config_arguments(parser, TrainConfig)
    parser.add_argument(
        "--resume",
        nargs="?",
        const="",
        default=None,
        metavar="NAME",
        help="continue run NAME (default: the newest run under --run-dir) from its last checkpoint",
    )
    parser.add_argument(
        "--compile-cache",
        default=os.environ.get("GMMIL_COMPILE_CACHE", str(DEFAULT_COMPILE_CACHE)),
        metavar="DIR",
        help="XLA's persistent compilation cache: a second run of the same configuration "
        "skips compilation ('off' disables; env GMMIL_COMPILE_CACHE)",
    )
    multi = parser.add_argument_group(
        "several hosts (jax.distributed; one command per host, the same flags on each)"
    )
    multi.add_argument(
        "--distributed",
        action="store_true",
        help="join the other processes of the job first (jax.distributed.initialize); "
        "without the three flags below, from JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / "
        "JAX_PROCESS_ID or the cluster (SLURM, Open MPI)",
    )
    multi.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help="address of process 0, reachable from every host (implies --distributed)",
    )
    multi.add_argument(
        "--num-processes",
        type=int,
        metavar="N",
        help="processes in the job (implies --distributed)",
    )
    multi.add_argument(
        "--process-id", type=int, metavar="I", help="this process, 0..N-1 (implies --distributed)"
    )
    multi.add_argument(
        "--distributed-timeout",
        type=int,
        default=300,
        metavar="S",
        help="seconds to wait for the other processes to join",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    launch = (args.coordinator, args.num_processes, args.process_id)
    if args.distributed or any(x is not None for x in launch):
        try:  # before anything touches JAX's devices
            distributed.initialize(*launch, timeout_s=args.distributed_timeout)
        except (RuntimeError, ValueError, TypeError) as err:
            first = (str(err).strip().splitlines() or [type(err).__name__])[0]
            print(
                f"error: --distributed: {first[:300]} (pass --coordinator HOST:PORT "
                "--num-processes N --process-id I, or start under SLURM or Open MPI)",
                file=sys.stderr,
            )
            return 2
    enable_compile_cache(args.compile_cache)
    answer_ctrl_c()
    try:
        resume = None
        if args.resume is not None:
            run_dir = getattr(args, "run_dir", TrainConfig.run_dir)
            if args.resume:
                check_run_name(args.resume, "--resume")
            resume = latest_run(run_dir) if args.resume == "" else Path(run_dir) / args.resume
            if not (resume / "config.json").is_file():
                raise RunFolderError(f"no run to resume at {resume} (no config.json)")
            config = load_run_config(resume)  # a run continues with the config it started with
            ignored = sorted(set(vars(args)) - NOT_CONFIG - RESUMABLE)
            if ignored:
                flags = ", ".join("--" + d.replace("_", "-") for d in ignored)
                raise ValueError(
                    f"--resume continues {resume.name} with the config it started with; drop "
                    f"{flags} (only --max-minutes and a larger --iterations may change), or "
                    "start a new --name"
                )
        else:
            task = getattr(args, "env", TrainConfig.env)
            envs.spec(task)  # unknown task: one clear line before anything is built
            algo = getattr(args, "algo", TrainConfig.algo)
            config = config_from_args(TrainConfig, args, preset(task, algo=algo))
            given = set(vars(args))
            if "eval_episodes" not in given and "num_envs" in given:
                # A small trial gets a proportionate evaluation (the progress line says how
                # many episodes): no more episodes than environments it trains on.
                config = dataclasses.replace(
                    config, eval_episodes=min(config.eval_episodes, config.num_envs)
                )
            validate(config)  # bad values fail before any warning about them
        for warning in (cpu_warning(config), physics_warning(config), expert_warning(config)):
            if warning:
                print(f"warning: {warning}", file=sys.stderr)
        if config.algo == "bc" and resume is None:
            if jax.process_count() > 1:
                raise ValueError("--algo bc trains on one process; drop --distributed")
            _RUN.append(None)
            train_bc(config)
        else:
            # The demonstrations are resolved here: dataset errors surface before any write.
            expert = expert_data_for(config) if config.algo != "true-reward" else None
            minutes = getattr(args, "max_minutes", None)  # what a resume may change
            more = getattr(args, "iterations", None) if resume is not None else None
            train(
                config,
                resume=resume,
                expert=expert,
                max_minutes=minutes,
                iterations=more,
                on_run_dir=_RUN.append,
            )
    except (
        ValueError,
        RunFolderError,
        TrainingDivergedError,
        checkpoints.CheckpointError,
        data.DatasetError,
        ExpertError,
    ) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:  # MuJoCo's C engine diverged inside a compiled chunk
        message = physics_error_message(err)
        if message is None:
            raise
        print(f"error: {message}{kept_checkpoint()}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        _ANSWERED.set()
        print(interrupted_line(), file=sys.stderr)
        if _WAKEUP:  # the command line: end now, not after XLA's threads (they may still run)
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(130)
        return 130
    return 0


def exit_now(code: int) -> None:
    """End the command with ``code``. Where init failed while the chunk compiles ahead of it
    (``compile_ahead``'s thread, not a daemon), at once: the error is said, checkpoints
    are written synchronously, and the compile's program would be thrown away anyway."""
    compiling = any(t.name == COMPILE_AHEAD and t.is_alive() for t in threading.enumerate())
    if code and compiling:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    exit_now(main())

"""Time per training iteration against the policy batch N, the expert set M and the runs R.

    python benchmarks/scaling.py                      # CPU defaults: cartpole
    python benchmarks/scaling.py --env hopper --rollout-length 50 \\
        --n 6250 12500 25000 50000 --m 1500 3000 6000 12000 --fixed-n 25000 --fixed-m 6000

GMMIL's cost is the witness of the N policy pairs against the N policy pairs and the M
expert pairs, N·(N+M) kernel evaluations per iteration; the rest of the iteration
(rollout, GAE, TRPO, value fit) and all of GAIL's is linear in N. Three sweeps:

- (a) N = num_envs × rollout_length, at M = ``--fixed-m``, one run;
- (b) M, at N = ``--fixed-n``, one run;
- (c) R runs vmapped in one compiled chunk, at (``--fixed-n``, ``--fixed-m``).

Each point is the trainer's compiled chunk of ``--chunk`` iterations, reported per
iteration (best of ``--repeats`` after a warm-up). All chunks are compiled first,
``--compile-threads`` side by side (the compile times recorded are under that sharing),
then timed one at a time; each run of the R sweep has its own seed.

Per algorithm and sweep the JSON holds the log-log slope of time against the swept size
(the N sweep's is the scaling exponent: near 2 once the witness dominates, near 1 for
GAIL) beside the slope of the work model over the same sizes, and each point's time
ratio to the sweep's first point beside the model's: R·N·(N+M) for GMMIL, R·N for GAIL.
``fits`` splits each algorithm's times into a·R + b·R·N (+ c·R·N·(N+M) for GMMIL) by
least squares (``fit_terms``). The expert set is the task's shipped demonstrations, all
pairs, repeated to M rows; tasks without shipped demonstrations get Gaussian
observations and uniform actions (timing does not depend on the values). One JSON file
under ``--out`` (device, versions, commit) and a three-panel PNG beside it
(``--replot JSON`` redraws it). The CPU defaults take about 8 minutes on 2 cores,
mostly compilation.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from common import best_time, compile_timed, expert_of_size, result_path, script_parser

from gmmil_jax.config import preset
from gmmil_jax.runs import environment_info
from gmmil_jax.trainer import Trainer, seed_keys

SWEEPS = {"n": "policy pairs N per iteration", "m": "expert pairs M", "runs": "vmapped runs R"}


def work(algo: str, n: int, m: int, runs: int) -> float:
    """The work model of one iteration: R·N·(N+M) kernel evaluations for GMMIL, else R·N."""
    return float(runs * n * (n + m)) if algo.startswith("gmmil") else float(runs * n)


def loglog_slope(x, y) -> float:
    """Least-squares slope of log y against log x (the scaling exponent b of y ≈ a·x^b)."""
    x, y = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    if len(x) < 2 or np.ptp(x) == 0:
        return float("nan")
    return float(np.polyfit(x, y, 1)[0])


def summarise(points: list[dict], algo: str, sweep: str) -> dict:
    """Slope and ratios of one sweep: ``points`` rows with n, m, runs, seconds_per_iteration."""
    points = sorted(points, key=lambda p: p[sweep])
    x = [p[sweep] for p in points]
    t = [p["seconds_per_iteration"] for p in points]
    model = [work(algo, p["n"], p["m"], p["runs"]) for p in points]
    return dict(
        sizes=x,
        seconds_per_iteration=t,
        slope=loglog_slope(x, t),
        slope_last_step=loglog_slope(x[-2:], t[-2:]),
        model_slope=loglog_slope(x, model),
        ratios=[
            dict(size=s, measured=ti / t[0], model=w / model[0]) for s, ti, w in zip(x, t, model)
        ],
    )


def fit_terms(rows: list[dict], algo: str) -> dict | None:
    """Least-squares fit of t = a·R + b·R·N (+ c·R·N·(N+M) for GMMIL) to one algorithm's points.

    ``a``: seconds per iteration and run, ``b``: per policy pair (rollout, GAE, TRPO, value
    fit, GAIL's discriminator), ``c``: per kernel evaluation (GMMIL's witness; the term is
    left out for the others, whose work model has none). Relative errors are minimised
    (each row divided by its time), so small points count as much as large ones. Per
    point: the fitted time and the share c·R·N·(N+M)/t of the measured time that the
    kernel term explains. None with fewer points than terms.
    """
    quadratic = algo.startswith("gmmil")
    x = np.array(
        [[r["runs"], r["runs"] * r["n"], r["runs"] * r["n"] * (r["n"] + r["m"])] for r in rows],
        float,
    )
    if not quadratic:
        x[:, 2] = 0.0
    t = np.array([r["seconds_per_iteration"] for r in rows])
    if len(rows) < (3 if quadratic else 2):
        return None
    scale = np.where(x.max(axis=0) > 0, x.max(axis=0), 1.0)  # columns of similar size
    coef = np.linalg.lstsq(x / scale / t[:, None], np.ones(len(t)), rcond=None)[0] / scale
    fitted = x @ coef
    return dict(
        per_run_s=float(coef[0]),
        per_pair_s=float(coef[1]),
        per_kernel_eval_s=float(coef[2]),
        max_relative_error=float(np.max(np.abs(fitted / t - 1))),
        points=[
            dict(
                n=r["n"],
                m=r["m"],
                runs=r["runs"],
                measured_s=float(ti),
                fitted_s=float(fi),
                quadratic_share=float(xi[2] * coef[2] / ti),
            )
            for r, ti, fi, xi in zip(rows, t, fitted, x)
        ],
    )


def build_runs(task: str, algo: str, n: int, m: int, runs: int, args) -> dict:
    """The trainer of one (algo, N, M) and the initial states of runs 0..runs-1.

    Each run is initialised on its own with the same one-run program (compiled once) and
    its own seed, so the R sweep compiles no initialisation per R.
    """
    if n % args.rollout_length:
        raise SystemExit(f"N={n} is not a multiple of --rollout-length {args.rollout_length}")
    config = preset(
        task,
        algo=algo,
        num_envs=n // args.rollout_length,
        rollout_length=args.rollout_length,
        num_seeds=runs,
        chunk_size=args.chunk,
        iterations=args.chunk,
        eval_episodes=1,
    )
    trainer = Trainer(config)
    expert, source = expert_of_size(task, m, 1)
    keys = seed_keys(config)
    states = [trainer.init(keys[i : i + 1], expert) for i in range(runs)]
    row = dict(algo=algo, n=n, m=m, num_envs=config.num_envs, rollout_length=args.rollout_length)
    return dict(trainer=trainer, states=states, row=dict(row, expert=source))


def build_point(group: dict, runs: int) -> dict:
    """The first ``runs`` states of ``group`` stacked, and its chunk compiled for them."""
    state = jax.tree.map(lambda *xs: jnp.concatenate(xs), *group["states"][:runs])
    compiled, compile_s = compile_timed(jax.vmap(group["trainer"].chunk_one), state)
    return dict(
        row=dict(group["row"], runs=runs, compile_s=compile_s), compiled=compiled, state=state
    )


def time_point(point: dict, args) -> dict:
    """Seconds per iteration (of all R runs together) of a built point; frees its program."""
    seconds = best_time(point.pop("compiled"), point.pop("state"), repeats=args.repeats)
    row = point["row"]
    row.update(seconds_per_iteration=seconds / args.chunk)
    row.update(steps_per_s=row["runs"] * row["n"] / row["seconds_per_iteration"])
    return row


def plot(path: Path, sweeps: dict, fits: dict, plan: dict, title: str) -> None:
    """Three log-log panels (N, M, R): measured points, the work model through the first
    point (dashed) and the fitted a·R + b·R·N (+ c·R·N(N+M)) (dotted)."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    for ax, (sweep, label) in zip(axes, SWEEPS.items()):
        for i, (algo, s) in enumerate(sweeps.get(sweep, {}).items()):
            colour = f"C{i}"
            x, t = np.asarray(s["sizes"]), 1e3 * np.asarray(s["seconds_per_iteration"])
            model = t[0] * np.asarray([r["model"] for r in s["ratios"]])
            ax.plot(x, t, "o-", color=colour, label=f"{algo} (slope {s['slope']:.2f})")
            term = "R·N·(N+M)" if algo.startswith("gmmil") else "R·N"
            ax.plot(
                x,
                model,
                "--",
                color=colour,
                alpha=0.6,
                label=f"∝ {term} (slope {s['model_slope']:.2f})",
            )
            if fits.get(algo):
                fitted = {(q["n"], q["m"], q["runs"]): q["fitted_s"] for q in fits[algo]["points"]}
                axis = list(SWEEPS).index(sweep)  # plan keys are (n, m, runs)
                y = [1e3 * fitted[k] for k in sorted(plan[sweep], key=lambda k: k[axis])]
                ax.plot(x, y, ":", color=colour, label="fit")
        ax.set_xscale("log")
        ax.set_yscale("log")
        if sweeps.get(sweep):
            sizes = next(iter(sweeps[sweep].values()))["sizes"]
            ax.set_xticks(sizes, [str(v) for v in sizes])
            ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_xlabel(label)
        ax.set_ylabel("ms per iteration")
        ax.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.yaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%.0f"))
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_title("(a) batch N")
    axes[1].set_title("(b) expert set M")
    axes[2].set_title("(c) runs R")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sweep_plan(args) -> dict[str, list[tuple[int, int, int]]]:
    """The (N, M, R) points of each sweep."""
    return {
        "n": [(n, args.fixed_m, 1) for n in args.n],
        "m": [(args.fixed_n, m, 1) for m in args.m],
        "runs": [(args.fixed_n, args.fixed_m, r) for r in args.runs],
    }


def main() -> None:
    p = script_parser(__doc__)
    p.add_argument("--env", default="cartpole", help="task")
    p.add_argument("--algos", nargs="+", default=["gmmil", "gail"])
    p.add_argument("--n", type=int, nargs="+", default=[500, 1000, 2000, 4000], help="sweep (a)")
    p.add_argument("--m", type=int, nargs="+", default=[250, 500, 1000, 2000], help="sweep (b)")
    p.add_argument("--runs", type=int, nargs="+", default=[1, 2, 4, 8], help="sweep (c)")
    p.add_argument("--fixed-n", type=int, default=2000, help="N of sweeps (b) and (c)")
    p.add_argument("--fixed-m", type=int, default=1000, help="M of sweeps (a) and (c)")
    p.add_argument("--rollout-length", type=int, default=100, help="steps T per env (N = B·T)")
    p.add_argument("--chunk", type=int, default=2, help="iterations per timed chunk")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats (best kept)")
    p.add_argument("--compile-threads", type=int, default=2, help="chunks compiled at once")
    p.add_argument("--replot", metavar="JSON", help="only redraw the PNG of a result file")
    args = p.parse_args()
    if args.replot:
        doc = json.loads(Path(args.replot).read_text())
        png = Path(args.replot).with_suffix(".png")
        env = doc["environment"]
        title = f"{doc['task']} on {env['device']} (commit {env['commit']})"
        plot(png, doc["sweeps"], doc["fits"], sweep_plan(argparse.Namespace(**doc["args"])), title)
        print(f"wrote {png}")
        return
    info = environment_info()
    path = result_path(args.out, f"scaling-{args.env}", info)
    plan = sweep_plan(args)
    points = list(
        dict.fromkeys((a, *size) for a in args.algos for sizes in plan.values() for size in sizes)
    )
    most_runs: dict[tuple, int] = {}
    for algo, n, m, r in points:
        most_runs[(algo, n, m)] = max(r, most_runs.get((algo, n, m), 0))
    # Compiling is most of the wall clock on a CPU: the programs compile side by side
    # (XLA compiles outside the GIL), then run one at a time.
    t = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(max_workers=args.compile_threads) as pool:
        groups = dict(
            zip(
                most_runs,
                pool.map(lambda k: build_runs(args.env, *k, most_runs[k], args), most_runs),
            )
        )
        built = dict(zip(points, pool.map(lambda p: build_point(groups[p[:3]], p[3]), points)))
    print(f"built and compiled {len(points)} chunks in {time.perf_counter() - t:.0f} s", flush=True)
    measured: dict[tuple, dict] = {}
    sweeps: dict[str, dict] = {}
    for sweep, sizes in plan.items():
        for algo in args.algos:
            for n, m, r in sizes:
                if (algo, n, m, r) not in measured:
                    row = time_point(built[(algo, n, m, r)], args)
                    measured[(algo, n, m, r)] = row
                    print(
                        f"{args.env} {algo:<6} N={n:<6} M={m:<6} R={r:<3} "
                        f"{1e3 * row['seconds_per_iteration']:9.1f} ms/iteration  "
                        f"{row['steps_per_s']:>11,.0f} steps/s  (compile {row['compile_s']:.1f} s)",
                        flush=True,
                    )
            points = [measured[(algo, n, m, r)] for n, m, r in sizes]
            s = summarise(points, algo, sweep)
            sweeps.setdefault(sweep, {})[algo] = s
            ratios = "  ".join(
                f"{q['size']}: {q['measured']:.2f} ({q['model']:.2f})" for q in s["ratios"]
            )
            print(
                f"  sweep {sweep}: {algo} slope {s['slope']:.2f} (model {s['model_slope']:.2f}); "
                f"time ratio measured (model) {ratios}",
                flush=True,
            )
            # Written after every sweep, so that a cut run keeps what it measured.
            path.write_text(
                json.dumps(
                    dict(
                        environment=info,
                        args=vars(args),
                        task=args.env,
                        results=list(measured.values()),
                        sweeps=sweeps,
                    ),
                    indent=2,
                )
            )
    fits = {}
    for algo in args.algos:
        rows = [r for k, r in measured.items() if k[0] == algo]
        fits[algo] = f = fit_terms(rows, algo)
        if f is None:
            continue
        big = max(f["points"], key=lambda q: (q["runs"] == 1, q["n"], q["m"]))
        print(
            f"  fit {algo}: t = {1e3 * f['per_run_s']:.2f} ms·R + {1e6 * f['per_pair_s']:.2f} µs·R·N"
            f" + {1e9 * f['per_kernel_eval_s']:.2f} ns·R·N(N+M) (max error "
            f"{100 * f['max_relative_error']:.0f}%); the N(N+M) term is "
            f"{100 * big['quadratic_share']:.0f}% at N={big['n']} M={big['m']} R={big['runs']}",
            flush=True,
        )
    doc = dict(
        environment=info,
        args=vars(args),
        task=args.env,
        results=list(measured.values()),
        sweeps=sweeps,
        fits=fits,
    )
    path.write_text(json.dumps(doc, indent=2))
    png = path.with_suffix(".png")
    plot(png, sweeps, fits, plan, f"{args.env} on {info['device']} (commit {info['commit']})")
    print(f"wrote {path} and {png}")


if __name__ == "__main__":
    main()

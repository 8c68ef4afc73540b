"""experiments/figures.py: which runs it picks, the points it draws, the PNGs, the errors.

The inputs are synthetic sweep results in the layout experiments/sweep.py writes (built
here the way its ``main`` builds them), plus one real, tiny sweep (slow).
"""

import json
import subprocess
import sys
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from _scripts import ROOT, load_script

figures = load_script("experiments/figures.py")
figure_data = load_script("experiments/figure_data.py")

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def sweep_entry(name, iterations, sizes, seeds, expert, random, returns, curves=None, lr=0.01):
    """One ``algorithms[name]`` object as sweep.py writes it. ``returns[(n, s)]`` is the final
    eval return of run (n, s); ``curves[(n, s)]`` its eval return per chunk (no curves: BC)."""
    runs = [(n, s) for n in sizes for s in seeds]  # size-major, then seed
    final = np.array([returns[r] for r in runs])
    norm = (final - random) / (expert - random)
    entry = dict(
        config=dict(
            env="task",
            algo=name,
            iterations=iterations,
            updates_per_batch=5 if name.endswith("-is") else 1,
            gail=dict(lr=lr, hidden=[100, 100], steps=1),
            bc=dict(steps=5000),
        ),
        runs=[
            dict(num_trajs=n, seed=s, eval_return=float(final[i]), normalized=float(norm[i]))
            for i, (n, s) in enumerate(runs)
        ],
        table={
            str(n): dict(
                mean=float(np.mean([norm[i] for i, r in enumerate(runs) if r[0] == n])),
                std=float(np.std([norm[i] for i, r in enumerate(runs) if r[0] == n])),
                raw=float(np.mean([final[i] for i, r in enumerate(runs) if r[0] == n])),
            )
            for n in sizes
        },
        compile_s=1.0,
        run_s=2.0,
    )
    if curves is not None:
        chunks = len(curves[runs[0]])
        entry["eval_curve"] = [list(map(float, curves[r])) for r in runs]
        entry["eval_iteration"] = [25 * (c + 1) for c in range(chunks)]
        entry["train_return_curve"] = [[None] * (25 * chunks) for _ in runs]
    return entry


def sweep_result(task, algos, sizes=(1, 4), seeds=(0, 1), expert=200.0, random=20.0):
    """A ``<task>.json`` object; ``algos`` maps name -> (iterations, offset): run (n, s)
    returns ``random + offset + 10 n + s`` and its curve climbs to that in 3 chunks."""
    result = dict(
        task=task,
        environment=dict(device="cpu"),
        expert_return=expert,
        random_return=random,
        sizes=list(sizes),
        seeds=list(seeds),
        algorithms={},
    )
    for name, (iterations, offset) in algos.items():
        returns = {(n, s): random + offset + 10.0 * n + s for n in sizes for s in seeds}
        curves = None
        if name != "bc":
            curves = {r: [v / 3, 2 * v / 3, v] for r, v in returns.items()}
        lr = float(name[len("gail-lr") :]) if name.startswith("gail-lr") else 0.01
        result["algorithms"][name] = sweep_entry(
            name, iterations, list(sizes), list(seeds), expert, random, returns, curves, lr
        )
    return result


def write(path, result):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result))
    return path


# ----------------------------------------------------------------------------- selection


def test_select_prefers_more_iterations_then_more_runs_then_later_file(tmp_path):
    cpu = sweep_result("cartpole", dict(gmmil=(100, 0.0), gail=(100, 5.0), fem=(100, 0.0)))
    gpu = sweep_result(
        "cartpole", dict(gmmil=(300, 50.0), gail=(50, 60.0)), seeds=(0, 1, 2), expert=210.0
    )
    tie = sweep_result("cartpole", dict(fem=(100, 70.0)))  # same length and runs: later wins
    files = [
        write(tmp_path / "results" / "cartpole.json", cpu),
        write(tmp_path / "results" / "protocol" / "cartpole.json", gpu),
        write(tmp_path / "later" / "cartpole.json", tie),
    ]
    sweeps = [(f, figures.load_sweep(f)) for f in files]
    chosen = figures.select_entries(sweeps)["cartpole"]
    assert chosen["gmmil"]["path"] == files[1] and chosen["gmmil"]["length"] == 300
    assert chosen["gmmil"]["num_seeds"] == 3 and chosen["gmmil"]["expert"] == 210.0
    assert chosen["gail"]["path"] == files[0]  # 100 iterations beat 50, though fewer runs
    assert chosen["fem"]["path"] == files[2]
    # More runs win at equal length, whatever the order.
    more = sweep_result("cartpole", dict(fem=(100, 0.0)), seeds=(0, 1, 2))
    sweeps.insert(0, (tmp_path / "more.json", more))
    assert figures.select_entries(sweeps)["cartpole"]["fem"]["path"] == tmp_path / "more.json"
    # The same selection, in the reverse command-line order, for the unambiguous ones.
    back = figures.select_entries(sweeps[::-1])["cartpole"]
    assert back["gmmil"]["path"] == files[1] and back["gail"]["path"] == files[0]


def test_select_prefers_mode_scored_then_longer_then_complete_entries(tmp_path):
    """One scored on the policy's mode (issue 15: the released evaluation, BC's 1,000 steps)
    beats a longer one scored on samples only; then the iterations done win, a cut entry
    counting what it did (a cut 315 beats a complete 200, a complete 300 a cut 200); at
    equal length a complete entry beats a cut one. The order of best_cells (the glance
    tables), so the figure draws the cells the tables show."""
    old = sweep_result("cartpole", dict(bc=(100, 0.0), fem=(300, 0.0), gtal=(300, 0.0),
                                        gail=(200, 0.0), gmmil=(300, 0.0)))  # fmt: skip
    new = sweep_result("cartpole", dict(bc=(100, 5.0), fem=(300, 5.0), gtal=(300, 5.0),
                                        gail=(500, 5.0), gmmil=(300, 5.0)))  # fmt: skip
    old["algorithms"]["bc"]["config"]["bc"]["steps"] = 5000
    new["algorithms"]["bc"]["config"]["bc"]["steps"] = 1000
    for result in (old, new):
        for entry in result["algorithms"].values():
            entry["table_deterministic"] = entry["table"]
    for name in ("bc", "fem"):
        del old["algorithms"][name]["table_deterministic"]  # sampled only
    new["algorithms"]["gtal"].update(complete=False, iterations_done=200)  # 200 < 300 done
    new["algorithms"]["gail"].update(complete=False, iterations_done=315)  # 315 > 200 done
    new["algorithms"]["gmmil"]["complete"] = False  # cut at the length the old one did
    files = [
        write(tmp_path / "a" / "cartpole.json", old),
        write(tmp_path / "b" / "cartpole.json", new),
    ]
    for order in (files, files[::-1]):
        chosen = figures.select_entries([(f, figures.load_sweep(f)) for f in order])["cartpole"]
        assert chosen["bc"]["path"] == files[1]  # mode-scored, though 1,000 < 5,000 steps
        assert chosen["fem"]["path"] == files[1]
        assert chosen["gtal"]["path"] == files[0]
        assert (chosen["gail"]["path"], chosen["gail"]["length"]) == (files[1], 315)
        assert chosen["gmmil"]["path"] == files[0]
        cells = figure_data.best_cells([(f, figures.load_sweep(f)) for f in order])["cartpole"]
        for name in ("bc", "gtal", "gail", "gmmil"):
            assert all(c["path"] == chosen[name]["path"] for c in cells[name].values())


def test_bc_length_is_its_gradient_steps():
    assert figures.training_length("bc", dict(iterations=100, bc=dict(steps=5000))) == 5000
    assert figures.training_length("gail", dict(iterations=100, bc=dict(steps=5000))) == 100


def test_a_cut_entry_is_drawn_at_the_iterations_it_did_and_says_so(tmp_path):
    """A sweep stopped by --max-minutes (complete: false) asked for 50 iterations and did
    40: its panel's note names the 40 and the cut, not the 50 asked for."""
    result = sweep_result("ant", dict(gmmil=(50, 0.0)))
    result["algorithms"]["gmmil"].update(complete=False, iterations_done=40)
    path = write(tmp_path / "ant.json", result)
    chosen = figures.select_entries([(path, figures.load_sweep(path))])["ant"]
    assert chosen["gmmil"]["length"] == 40
    note = figures.sources_note(chosen, ["gmmil"])
    assert "40 it." in note and "cut by --max-minutes" in note and "50 it." not in note


def test_folders_give_their_task_files_in_task_order(tmp_path):
    for task in ("mountaincar", "cartpole"):
        write(tmp_path / "r" / f"{task}.json", sweep_result(task, dict(gmmil=(10, 0.0))))
    (tmp_path / "r" / "throughput.json").write_text("{}")  # not a task: ignored
    extra = write(tmp_path / "x.json", sweep_result("hopper", dict(gmmil=(10, 0.0))))
    files = figures.input_files([tmp_path / "r", extra])
    assert files == [tmp_path / "r" / "cartpole.json", tmp_path / "r" / "mountaincar.json", extra]
    sweeps = [(f, figures.load_sweep(f)) for f in files[::-1]]
    assert list(figures.select_entries(sweeps)) == ["cartpole", "mountaincar", "hopper"]


# ----------------------------------------------------------------------------- points


def test_dataset_size_points_are_the_table_by_hand():
    # random 20, expert 200; run (n, s) returns 20 + 10 n + s: normalised (10 n + s) / 180.
    result = sweep_result("cartpole", dict(gmmil=(10, 0.0)), sizes=(4, 1), seeds=(0, 2))
    chosen = figures.select_entries([(Path("a.json"), result)])["cartpole"]["gmmil"]
    sizes, mean, std = figures.dataset_size_points(chosen)
    np.testing.assert_array_equal(sizes, [1.0, 4.0])
    np.testing.assert_allclose(mean, [11 / 180, 41 / 180])
    np.testing.assert_allclose(std, [1 / 180, 1 / 180])


def test_published_points_use_gails_expert_and_our_random():
    pts = figures.published_points("cartpole", random=21.238)
    sizes, bc = pts["bc"]
    np.testing.assert_array_equal(sizes, [1, 4, 7, 10])
    # RESULTS.md: published BC on cartpole 0.28 0.83 0.94 0.87.
    np.testing.assert_allclose(bc[0], (72.0 - 21.238) / (200.0 - 21.238))
    np.testing.assert_allclose(np.round(bc, 2), [0.28, 0.83, 0.94, 0.87])
    sizes, gail = figures.published_points("acrobot", random=-200.0)["gail"]
    np.testing.assert_allclose(gail[0], (-77.3 + 200.0) / (-75.25 + 200.0))  # 0.98
    sizes, fem = figures.published_points("humanoid", random=100.0)["fem"]
    np.testing.assert_array_equal(sizes, [80, 160, 240])
    np.testing.assert_allclose(fem[2], (5192.3 - 100.0) / (9575.40 - 100.0))
    assert set(pts) == {"bc", "fem", "gtal", "gail"}
    assert figures.published_points("reacher", random=0.0) == {}


def test_published_normalisation_takes_the_random_of_the_longest_file(tmp_path):
    cpu = sweep_result("cartpole", dict(bc=(100, 0.0)), random=10.0)
    gpu = sweep_result("cartpole", dict(gmmil=(300, 0.0)), random=30.0)
    chosen = figures.select_entries([(tmp_path / "a", cpu), (tmp_path / "b", gpu)])
    assert figures.task_random_return(chosen["cartpole"]) == 30.0


def test_lr_points_sort_rates_and_take_the_largest_size():
    result = sweep_result(
        "acrobot",
        {"gail-lr0.1": (100, 30.0), "gail": (100, 20.0), "gail-lr0.001": (100, 0.0)},
        sizes=(1, 4),
        seeds=(0, 1),
    )
    result["algorithms"]["gmmil"] = sweep_result("acrobot", dict(gmmil=(300, 40.0)))["algorithms"][
        "gmmil"
    ]
    algos = figures.select_entries([(Path("a.json"), result)])["acrobot"]
    pts = figures.lr_points(algos)
    assert pts["size"] == 4
    np.testing.assert_allclose(pts["lr"], [0.001, 0.01, 0.1])
    # Size 4: normalised (offset + 40 + s) / 180 averaged over s = 0, 1.
    np.testing.assert_allclose(pts["mean"], [40.5 / 180, 60.5 / 180, 70.5 / 180])
    np.testing.assert_allclose(pts["std"], [0.5 / 180] * 3)
    np.testing.assert_allclose(pts["gmmil"], (80.5 / 180, 0.5 / 180))
    del algos["gail-lr0.1"], algos["gail-lr0.001"]
    assert figures.lr_points(algos) is None  # plain GAIL alone is no sweep


def test_lr_points_take_the_mode_where_recorded_as_fig1_does():
    """Fig. 2's points are the same evaluation as Fig. 1's: the mode's table where an entry
    records one (here 0.1 above its samples), the samples where not; the footnote says so."""
    result = sweep_result("acrobot", {"gail-lr0.1": (100, 30.0), "gail": (100, 20.0)})
    for name in ("gail-lr0.1", "gmmil"):
        if name == "gmmil":
            result["algorithms"]["gmmil"] = sweep_result("acrobot", dict(gmmil=(300, 40.0)))[
                "algorithms"
            ]["gmmil"]
        entry = result["algorithms"][name]
        entry["table_deterministic"] = {
            n: {**cell, "mean": cell["mean"] + 0.1} for n, cell in entry["table"].items()
        }
    algos = figures.select_entries([(Path("a.json"), result)])["acrobot"]
    pts = figures.lr_points(algos)
    np.testing.assert_allclose(pts["mean"], [60.5 / 180, 70.5 / 180 + 0.1])  # lr 0.01, 0.1
    np.testing.assert_allclose(pts["gmmil"][0], 80.5 / 180 + 0.1)
    names = ["gmmil", "gail", "gail-lr0.1"]
    note = figures.scoring_note(algos, names)
    assert note == "; on samples: GAIL (λ = 0), the others on the mode"
    del algos["gail"]
    assert figures.scoring_note(algos, names) == "; scored on the mode"


def test_curve_points_are_over_the_seeds_of_one_size():
    result = sweep_result("cartpole", dict(gail=(75, 0.0)), sizes=(1, 4), seeds=(0, 1, 2))
    chosen = figures.select_entries([(Path("a.json"), result)])["cartpole"]["gail"]
    pts = figures.curve_points(chosen, 4)
    # Final returns 20 + 40 + s; the curve is (v/3, 2v/3, v), normalised (x - 20) / 180.
    final = np.array([60.0, 61.0, 62.0])
    values = (np.stack([final / 3, 2 * final / 3, final], 1) - 20.0) / 180.0
    np.testing.assert_array_equal(pts["iteration"], [25, 50, 75])
    np.testing.assert_allclose(pts["mean"], values.mean(0))
    np.testing.assert_allclose(pts["lo"], values[0])
    np.testing.assert_allclose(pts["hi"], values[2])
    assert figures.curve_points(chosen, 7) is None
    bc = sweep_result("cartpole", dict(bc=(100, 0.0)))
    assert figures.curve_points(figures.select_entries([("b", bc)])["cartpole"]["bc"], 1) is None


def test_curves_take_the_mode_where_recorded_and_leave_out_what_it_never_scored(tmp_path):
    """Figs. 3 and 4 draw the same evaluation as Figs. 1 and 2: the mode's curve where an
    entry records one. A resumed sweep's mode curve is NaN where the mode was not scored
    yet: that evaluation is left out where no seed has it, averaged over the seeds that do
    elsewhere; the footnote names the evaluation."""
    result = sweep_result("hopper", dict(gmmil=(75, 0.0), gail=(75, 0.0)), sizes=(4,))
    entry = result["algorithms"]["gmmil"]
    sampled = np.array(entry["eval_curve"])  # [2 seeds, 3 evaluations]
    mode = sampled + 18.0  # 0.1 above, normalised
    mode[:, 0] = np.nan  # the first evaluation: before the mode was scored
    mode[1, 1] = np.nan  # the second: one seed only
    entry["eval_curve_deterministic"] = mode.tolist()  # json writes NaN as sweep.py does
    path = write(tmp_path / "hopper.json", result)
    algos = figures.select_entries([(path, figures.load_sweep(path))])["hopper"]
    pts = figures.curve_points(algos["gmmil"], 4)
    np.testing.assert_array_equal(pts["iteration"], [50, 75])
    norm = (mode - 20.0) / 180.0
    np.testing.assert_allclose(pts["mean"], [norm[0, 1], norm[:, 2].mean()])
    np.testing.assert_allclose(pts["lo"], [norm[0, 1], norm[:, 2].min()])
    sampled_pts = figures.curve_points(algos["gail"], 4)  # no mode recorded: the samples
    np.testing.assert_array_equal(sampled_pts["iteration"], [25, 50, 75])
    names = ["gmmil", "gail"]
    assert figures.scoring_note(algos, names, figures.evaluation_curve) == (
        "; on the mode: GMMIL, the others on samples"
    )
    entry["eval_curve_deterministic"] = np.full((2, 3), np.nan).tolist()  # never scored
    write(path, result)
    algos = figures.select_entries([(path, figures.load_sweep(path))])["hopper"]
    assert figures.curve_points(algos["gmmil"], 4) is None


# ----------------------------------------------------------------------------- figures


@pytest.fixture
def full_inputs(tmp_path):
    """Two tasks with every algorithm (hopper: no BC), cartpole partly in a shorter file."""
    everything = {
        "gmmil": (300, 10.0),
        "gmmil-is": (300, 5.0),
        "gail": (300, 0.0),
        "gail-ent": (300, 2.0),
        "gail-is": (300, -30.0),
        "gail-lr0.001": (300, -20.0),
        "gail-lr0.1": (300, -10.0),
        "fem": (300, -5.0),
        "gtal": (300, -6.0),
        "bc": (300, -50.0),
    }
    short = sweep_result("cartpole", dict(gmmil=(100, -100.0), bc=(100, -100.0)))
    write(tmp_path / "cpu" / "cartpole.json", short)
    write(tmp_path / "gpu" / "cartpole.json", sweep_result("cartpole", everything))
    del everything["bc"]
    hopper = sweep_result("hopper", everything, sizes=(4, 25), expert=3000.0, random=-10.0)
    write(tmp_path / "gpu" / "hopper.json", hopper)
    return [tmp_path / "cpu", tmp_path / "gpu"]


def lines_by_gid(ax):
    gids = [ln.get_gid() for ln in ax.lines if ln.get_gid()]
    assert len(gids) == len(set(gids)), gids  # one line per curve, not its error-bar caps
    return {ln.get_gid(): ln for ln in ax.lines if ln.get_gid()}


def texts(ax):
    return " ".join(t.get_text() for t in ax.texts)


def test_fig1_draws_the_chosen_tables_and_the_published(full_inputs):
    files = figures.input_files(full_inputs)
    selected = figures.select_entries([(f, figures.load_sweep(f)) for f in files])
    fig = figures.make_fig1(selected)
    cartpole, hopper = fig.axes[:2]
    assert (cartpole.get_title(), hopper.get_title()) == ("cartpole", "hopper")
    lines = lines_by_gid(cartpole)
    assert set(lines) == {f"ours:{a}" for a in figures.FIG1_ALGOS} | {
        f"published:{a}" for a in ("bc", "fem", "gtal", "gail")
    }
    # GMMIL from the 300-iteration file: offset 10, so (10 + 10 n + s) / 180 averaged over s.
    np.testing.assert_allclose(lines["ours:gmmil"].get_xdata(), [1, 4])
    np.testing.assert_allclose(lines["ours:gmmil"].get_ydata(), [20.5 / 180, 50.5 / 180])
    np.testing.assert_allclose(lines["ours:bc"].get_ydata(), [-39.5 / 180, -9.5 / 180])
    np.testing.assert_allclose(
        lines["published:gtal"].get_ydata(),
        (np.array([200.0, 200.0, 199.9, 200.0]) - 20.0) / (200.0 - 20.0),
    )
    hop = lines_by_gid(hopper)
    np.testing.assert_allclose(
        hop["published:gail"].get_ydata()[0], (3614.2 + 10.0) / (3571.38 + 10.0)
    )
    assert "ours:bc" not in hop and "not run yet: BC" in texts(hopper)
    assert "not run yet" not in texts(cartpole)


def test_figs_2_to_4_draw_their_curves(full_inputs):
    files = figures.input_files(full_inputs)
    selected = figures.select_entries([(f, figures.load_sweep(f)) for f in files])
    ax = figures.make_fig2(selected).axes[1]  # hopper
    lines = lines_by_gid(ax)
    np.testing.assert_allclose(lines["gail-lr"].get_xdata(), [0.001, 0.01, 0.1])
    # Size 25, random -10, expert 3000: (offset + 250 + s) / 3010, s = 0, 1.
    np.testing.assert_allclose(
        lines["gail-lr"].get_ydata(), np.array([230.5, 250.5, 240.5]) / 3010.0
    )
    np.testing.assert_allclose(lines["gmmil"].get_ydata(), [260.5 / 3010.0] * 2)
    assert ax.get_xscale() == "log" and ax.get_title() == "hopper (n = 25)"

    ax = figures.make_fig3(selected).axes[0]
    assert set(lines_by_gid(ax)) == {"gmmil:n=1", "gmmil:n=4", "gail:n=1", "gail:n=4"}
    final = np.array([20.0 + 10.0 + 10.0 + s for s in (0, 1)])  # gmmil, n = 1
    curve = (np.stack([final / 3, 2 * final / 3, final], 1) - 20.0) / 180.0
    np.testing.assert_allclose(lines_by_gid(ax)["gmmil:n=1"].get_ydata(), curve.mean(0))
    assert lines_by_gid(ax)["gmmil:n=1"].get_linestyle() == "--"  # the smallest size

    fig4 = figures.make_fig4(selected)
    ax = fig4.axes[1]
    lines = lines_by_gid(ax)
    assert set(lines) == {"gmmil-is", "gail-is", "gmmil", "gail"}
    assert ax.get_title() == "hopper (n = 25)"
    assert "iteration (batches" in ax.get_xlabel()
    assert lines["gail"].get_alpha() < 1 and lines["gail-is"].get_alpha() is None
    assert any("5 updates per batch" in t.get_text() for t in fig4.legends[0].get_texts())


def test_main_writes_four_pngs_of_the_expected_size(full_inputs, tmp_path, capsys):
    out = tmp_path / "figs"
    assert figures.main([*map(str, full_inputs), "--out", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed == [f"wrote {out / name}" for name in figures.FIGURE_FILES]
    # 2 panels on a 3-wide grid of 4.2 x 3.2 in at 100 dpi, 1.25 in of title and legend,
    # 0.1 in + 0.2 in per footer line. The footer has a line per distinct set of training
    # lengths: Fig. 1's two tasks differ (hopper has no BC), the others' do not.
    footer = dict.fromkeys(figures.FIGURE_FILES, 1) | {"fig1_dataset_size.png": 2}
    for name in figures.FIGURE_FILES:
        data = (out / name).read_bytes()
        assert data[:8] == PNG_SIGNATURE
        height, width = matplotlib.image.imread(out / name).shape[:2]
        assert (width, height) == (1260, 320 + 125 + 10 + 20 * footer[name])
        assert (width, height) == figures.figure_pixels(2, footer[name])
    assert figures.figure_pixels(4) == (1260, 640 + 125)


def test_missing_data_says_not_run_yet_and_still_writes_every_file(tmp_path, capsys):
    only = write(tmp_path / "r" / "acrobot.json", sweep_result("acrobot", dict(bc=(1, 0.0))))
    empty = sweep_result("mountaincar", {})
    write(tmp_path / "r" / "mountaincar.json", empty)
    selected = figures.select_entries([(only, figures.load_sweep(only))])
    for make in figures.FIGURES.values():
        assert "not run yet" in texts(make(selected).axes[0])
    assert "not run yet" in texts(figures.make_fig1({}).axes[0])
    assert figures.main([str(tmp_path / "r"), "--out", str(tmp_path / "f")]) == 0
    assert sorted(p.name for p in (tmp_path / "f").iterdir()) == sorted(figures.FIGURE_FILES)


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    "content, message",
    [
        (None, "file not found"),
        ("{not json", "not JSON"),
        ("[]", "not a sweep result"),
        (json.dumps(dict(task="cartpole")), "missing key 'expert_return'"),
        ("drop_table", "algorithms['gmmil'] has no 'table'"),
        ("short_curve", "algorithms['gmmil']['eval_curve'] should have one row per run"),
        ("ragged_mode", "algorithms['gmmil']['eval_curve_deterministic'] should be as eval_curve"),
    ],
)
def test_bad_input_is_one_error_line_and_status_2(tmp_path, capsys, content, message):
    path = tmp_path / "cartpole.json"
    if content in ("drop_table", "short_curve", "ragged_mode"):
        result = sweep_result("cartpole", dict(gmmil=(10, 0.0)))
        entry = result["algorithms"]["gmmil"]
        if content == "drop_table":
            del entry["table"]
        elif content == "short_curve":
            entry["eval_curve"].pop()
        else:  # the mode's curve one evaluation short in one run
            entry["eval_curve_deterministic"] = [row[:] for row in entry["eval_curve"]]
            entry["eval_curve_deterministic"][1].pop()
        content = json.dumps(result)
    if content is not None:
        path.write_text(content)
    assert figures.main([str(path), "--out", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {path}: ") and message in err[0]
    assert not (tmp_path / "f").exists()


def test_a_folder_without_task_files_is_an_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert figures.main([str(tmp_path / "empty")]) == 2
    assert "no <task>.json in this folder" in capsys.readouterr().err


def test_command_line(full_inputs, tmp_path):
    out = tmp_path / "figs"
    cmd = [sys.executable, str(ROOT / "experiments" / "figures.py"), *map(str, full_inputs)]
    done = subprocess.run([*cmd, "--out", str(out)], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == [f"wrote {out / n}" for n in figures.FIGURE_FILES]
    bad = subprocess.run([*cmd[:2], str(tmp_path / "nope.json")], capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stderr.strip() == f"error: {tmp_path / 'nope.json'}: file not found"


def test_the_zero_action_level_is_drawn_on_the_panels_of_its_tasks(full_inputs, tmp_path, capsys):
    still = tmp_path / "still-policy.json"
    # experiments/still_policy.py's layout; hopper's expert 3000 and random -10 (full_inputs)
    write(still, dict(tasks=dict(hopper=dict(return_mean=290.0, normalised=0.1)), environment={}))
    files = figures.input_files(full_inputs)
    selected = figures.select_entries([(f, figures.load_sweep(f)) for f in files])
    levels = figures.still_levels(selected, figures.load_still_policy(still))
    assert levels == pytest.approx({"hopper": 300.0 / 3010.0})  # cartpole has none in the file
    for make in figures.FIGURES.values():
        cartpole, hopper = make(selected, levels).axes[:2]
        line = lines_by_gid(hopper)["zero-action"]
        np.testing.assert_allclose(line.get_ydata(), [300.0 / 3010.0] * 2)
        assert "zero action 0.10" in texts(hopper)
        assert "zero-action" not in lines_by_gid(cartpole) and "zero action" not in texts(cartpole)
    assert "zero-action" not in lines_by_gid(figures.make_fig1(selected).axes[1])  # not asked for

    out = tmp_path / "figs"
    args = [*map(str, full_inputs), "--out", str(out), "--still-policy"]
    assert figures.main([*args, str(still)]) == 0
    assert all((out / name).is_file() for name in figures.FIGURE_FILES)
    capsys.readouterr()
    bad = tmp_path / "bad.json"
    write(bad, dict(tasks=dict(hopper=dict(normalised=0.1))))
    assert figures.main([*args, str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: {bad}: tasks.hopper.return_mean is missing or not a number"
    write(bad, dict(task="hopper"))
    assert figures.main([*args, str(bad)]) == 2
    assert "not a file of experiments/still_policy.py" in capsys.readouterr().err


@pytest.mark.slow
def test_reads_what_the_real_sweep_writes(tmp_path):
    """A real sweep.py run (GMMIL on cartpole, 2 iterations) goes through figures.py."""
    sweep = [sys.executable, str(ROOT / "experiments" / "sweep.py"), "--task", "cartpole"]
    args = ["--algos", "gmmil", "--sizes", "1", "2", "--seeds", "1", "--iterations", "2"]
    args += ["--chunk-size", "1", "--out", str(tmp_path / "r"), "--allow-dirty"]
    done = subprocess.run([*sweep, *args], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    path = tmp_path / "r" / "cartpole.json"
    selected = figures.select_entries([(path, figures.load_sweep(path))])
    chosen = selected["cartpole"]["gmmil"]
    raw = json.loads(path.read_text())["algorithms"]["gmmil"]
    last = figures.curve_points(chosen, 2)["mean"][-1]  # curves too are the mode's
    np.testing.assert_allclose(last, raw["table_deterministic"]["2"]["mean"], rtol=1e-6)
    lines = lines_by_gid(figures.make_fig1(selected).axes[0])
    np.testing.assert_allclose(  # Fig. 1 shows the mode's evaluation (beside published)
        lines["ours:gmmil"].get_ydata(),
        [raw["table_deterministic"][n]["mean"] for n in ("1", "2")],
    )
    assert figures.main([str(tmp_path / "r"), "--out", str(tmp_path / "f")]) == 0


def test_select_joins_one_experiment_run_at_other_sizes(tmp_path):
    """GMMIL at size 1 in one file and at 4 in a later one (same length, config and
    evaluations) is one entry of both; an entry that differs in what was trained, in length
    or in sizes is not joined, and the usual ranking picks one."""
    small = sweep_result("hopper", dict(gmmil=(50, 0.0), gail=(50, 0.0)), sizes=(1,))
    large = sweep_result("hopper", dict(gmmil=(50, 5.0), gail=(40, 5.0)), sizes=(4,))
    large["algorithms"]["gmmil"]["config"]["num_seeds"] = 2  # how it was run: no matter
    files = [
        write(tmp_path / "a" / "hopper.json", small),
        write(tmp_path / "b" / "hopper.json", large),
    ]
    chosen = figures.select_entries([(f, figures.load_sweep(f)) for f in files])["hopper"]
    gmmil = chosen["gmmil"]
    assert gmmil["path"] == files
    sizes, mean, _ = figures.dataset_size_points(gmmil)
    np.testing.assert_array_equal(sizes, [1.0, 4.0])
    for n, m, result in zip((1, 4), mean, (small, large)):
        assert m == pytest.approx(result["algorithms"]["gmmil"]["table"][str(n)]["mean"])
    assert [int(r["num_trajs"]) for r in gmmil["entry"]["runs"]] == [1, 1, 4, 4]
    curve = figures.curve_points(gmmil, 4)
    assert curve is not None and curve["mean"][-1] == pytest.approx(mean[1])
    assert chosen["gail"]["path"] == files[0]  # 50 iterations beat 40: not one experiment
    # another setting of what is trained, or overlapping sizes: not joined
    other = sweep_result("hopper", dict(gmmil=(50, 5.0)), sizes=(4,))
    other["algorithms"]["gmmil"]["config"]["updates_per_batch"] = 5
    same_size = sweep_result("hopper", dict(gmmil=(50, 5.0)), sizes=(1,))
    for second in (other, same_size):
        f = write(tmp_path / "c" / "hopper.json", second)
        pair = [(files[0], figures.load_sweep(files[0])), (f, figures.load_sweep(f))]
        assert figures.select_entries(pair)["hopper"]["gmmil"]["path"] == f  # later wins

"""Learning-curve plots of real (tiny) runs: the arrays, the PNG and its curves, the errors."""

import json
import os
import shutil
import subprocess
import sys
import tempfile

import matplotlib.colors
import matplotlib.image
import numpy as np
import pytest

from gmmil_jax import experts
from gmmil_jax.config import preset
from gmmil_jax.plot import (
    PANEL_TITLES,
    figure_pixels,
    load_curves,
    main,
    make_figure,
    panels_for,
)
from gmmil_jax.experts import expert_data_for
from gmmil_jax.loop import train

C0, C1 = (np.array(matplotlib.colors.to_rgb(c)) for c in ("C0", "C1"))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A real 4-iteration GMMIL run on cartpole, 2 seeds, evaluated after iterations 2 and 4."""
    root = tmp_path_factory.mktemp("runs")
    config = preset(
        "cartpole",
        algo="gmmil",
        iterations=4,
        chunk_size=2,
        num_envs=4,
        rollout_length=20,
        eval_episodes=2,
        num_trajs=1,
        num_seeds=2,
        policy_hidden=(8,),
        value_hidden=(8,),
        value={"minibatches": 2, "epochs": 1},
        run_dir=str(root),
        name="gm",
    )
    train(config, expert=expert_data_for(config), log=lambda _: None)
    return root / "gm"


@pytest.fixture(scope="module")
def second_run(run):
    """The same run under another name, returns raised by 100 and MMD² doubled (a second
    colour that does not hide the first)."""
    other = run.parent / "gm-shifted"
    shutil.copytree(run, other)
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    for row in rows:
        for name in ("train_return", "eval_return"):
            if name in row:
                row[name] = [v + 100.0 for v in row[name]]
        row["mmd2"] = [2.0 * v for v in row["mmd2"]]
    (other / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return other


def test_load_curves_reads_every_row(run):
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    c = load_curves(run)
    assert (c["name"], c["env"], c["algo"], c["num_seeds"]) == ("gm", "cartpole", "gmmil", 2)
    np.testing.assert_array_equal(c["iteration"], [1, 2, 3, 4])
    np.testing.assert_array_equal(c["env_steps"], [80, 160, 240, 320])
    np.testing.assert_array_equal(c["eval_iteration"], [2, 4])
    np.testing.assert_allclose(c["mmd2"], [r["mmd2"] for r in rows])
    np.testing.assert_allclose(c["train_return"], [r["train_return"] for r in rows], equal_nan=True)
    np.testing.assert_allclose(c["eval_return"], [rows[1]["eval_return"], rows[3]["eval_return"]])
    expected = [[experts.normalized_score("cartpole", r) for r in row] for row in c["eval_return"]]
    np.testing.assert_allclose(c["normalized_score"], expected)


def test_panels_follow_the_data(run):
    c = load_curves(run)
    assert panels_for([c]) == ["eval_return", "normalized_score", "train_return", "mmd2"]
    no_mmd = dict(c, mmd2=None, normalized_score=None)
    assert panels_for([no_mmd]) == ["eval_return", "train_return"]
    assert panels_for([no_mmd, c]) == panels_for([c])


def test_x_axis_env_steps(run):
    c = load_curves(run)
    fig = make_figure([c], x="env_steps")
    eval_ax = fig.axes[0]
    assert eval_ax.get_title() == PANEL_TITLES["eval_return"]
    np.testing.assert_array_equal(eval_ax.lines[0].get_xdata(), [160, 320])
    np.testing.assert_allclose(eval_ax.lines[0].get_ydata(), c["eval_return"].mean(axis=1))
    assert "environment steps" in eval_ax.get_xlabel()
    # the min-max band over the two seeds is drawn
    assert len(eval_ax.collections) == 1


def _near(pixels, colour, tol=0.12):
    """Number of pixels of ``pixels [..., 3]`` within ``tol`` of ``colour`` in every channel."""
    return int(np.sum(np.all(np.abs(pixels - colour) < tol, axis=-1)))


def _axes_pixels(image, fig):
    """The pixels inside each axes of ``fig`` (drawn at the PNG's size), panel by panel."""
    fig.canvas.draw()
    height = image.shape[0]
    out = []
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        b = ax.get_window_extent()
        rows = slice(int(height - b.y1) + 2, int(height - b.y0) - 2)
        cols = slice(int(b.x0) + 2, int(b.x1) - 2)
        out.append(image[rows, cols, :3])
    return out


def _cli(*args):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.setdefault(
        "JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "gmmil-jax-test-cache")
    )
    return subprocess.run(
        [sys.executable, "-m", "gmmil_jax.plot", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )


def test_plot_command_draws_each_run_in_every_panel(run, second_run, tmp_path):
    out = tmp_path / "curves.png"
    proc = _cli(str(run), str(second_run), "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"wrote {out}" in proc.stdout
    image = matplotlib.image.imread(out)
    width, height = figure_pixels(4)
    assert image.shape[:2] == (height, width) == (720, 1000)
    assert image[..., :3].std() > 0.05  # not a blank canvas
    fig = make_figure([load_curves(run), load_curves(second_run)])
    panels = _axes_pixels(image, fig)
    assert len(panels) == 4
    for name, pixels in zip(panels_for([load_curves(run)]), panels):
        assert _near(pixels, C0) > 20, f"no curve of the first run in panel {name}"
        assert _near(pixels, C1) > 20, f"no curve of the second run in panel {name}"


def test_single_run_has_one_colour(run, tmp_path):
    out = tmp_path / "one.png"
    assert main([str(run), "--out", str(out)]) == 0
    image = matplotlib.image.imread(out)
    panels = _axes_pixels(image, make_figure([load_curves(run)]))
    assert all(_near(p, C0) > 20 for p in panels)
    assert all(_near(p, C1) == 0 for p in panels)  # the colour check can fail


def test_default_output_is_inside_the_run(run, tmp_path):
    copy = tmp_path / "gm"
    shutil.copytree(run, copy)
    assert main([str(copy)]) == 0
    assert (copy / "curves.png").is_file()


def _error(capsys):
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    return lines[0]


def test_not_a_run_folder(tmp_path, capsys):
    assert main([str(tmp_path), "--out", str(tmp_path / "x.png")]) == 2
    assert "is not a run folder (no config.json)" in _error(capsys)
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("metrics", [None, "", '{"iteration": 1, "train_ret'])
def test_run_without_metrics(run, tmp_path, capsys, metrics):
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    shutil.copy(run / "config.json", fresh / "config.json")
    if metrics is not None:  # empty, or a first row still being written
        (fresh / "metrics.jsonl").write_text(metrics)
    assert main([str(fresh), "--out", str(tmp_path / "x.png")]) == 2
    assert "has no metrics yet" in _error(capsys)


def test_unwritable_output(run, tmp_path, capsys):
    assert main([str(run), "--out", str(tmp_path / "missing" / "x.png")]) == 2
    line = _error(capsys)
    assert "cannot write" in line and "does not exist" in line
    (tmp_path / "dir.png").mkdir()  # a folder where the file should go
    assert main([str(run), "--out", str(tmp_path / "dir.png")]) == 2
    assert "cannot write" in _error(capsys)
    assert main([str(run), "--out", str(tmp_path / "x.pdf")]) == 2
    assert "must be a .png" in _error(capsys)

"""``experiments/report.py --summary`` and ``figure_data.best_cells``: every algorithm's
best-trained cell per dataset size over many sweep files, beside the published rows."""

import subprocess
import sys

import numpy as np
import pytest
from _scripts import ROOT, load_script
from test_figures import sweep_result, write

report = load_script("experiments/report.py")
figure_data = load_script("experiments/figure_data.py")


def mode_scored(result):
    """``result`` with each entry's mode table (``table_deterministic``) equal to its own."""
    for entry in result["algorithms"].values():
        entry["table_deterministic"] = entry["table"]
    return result


def hopper_files(tmp_path):
    """Three hopper sweeps: GMMIL at 4 and 25 for 50 iterations (mode-scored); GMMIL at 4
    cut at 255 of 500 (mode-scored); GMMIL at 25 for 100 iterations scored on samples only;
    GAIL at 4 for 50 (mode)."""
    scale = dict(expert=3326.0, random=18.0)
    algos = dict(gmmil=(50, 0.0), gail=(50, 7.0))
    short = mode_scored(sweep_result("hopper", algos, sizes=(4, 25), seeds=(0, 1, 2), **scale))
    cut = mode_scored(sweep_result("hopper", dict(gmmil=(500, 30.0)), sizes=(4,), **scale))
    cut["algorithms"]["gmmil"].update(complete=False, iterations_done=255)
    sampled = sweep_result("hopper", dict(gmmil=(100, 60.0)), sizes=(25,), **scale)
    return [
        write(tmp_path / "a" / "hopper.json", short),
        write(tmp_path / "b" / "hopper.json", cut),
        write(tmp_path / "c" / "hopper.json", sampled),
    ]


def test_best_cells_rank_each_size_on_its_own(tmp_path):
    """At size 4 the cut 255-iteration cell beats the complete 50-iteration one (iterations
    done count); at size 25 the mode-scored 50-iteration cell beats a 100-iteration one scored
    on samples only; the cell's numbers are its file's table, by hand."""
    files = hopper_files(tmp_path)
    for order in (files, files[::-1]):
        cells = figure_data.best_cells([(f, figure_data.load_sweep(f)) for f in order])["hopper"]
        at4, at25 = cells["gmmil"][4], cells["gmmil"][25]
        assert (at4["path"], at4["length"], at4["complete"]) == (files[1], 255.0, False)
        assert (at25["path"], at25["length"], at25["scoring"]) == (files[0], 50.0, "mode")
        assert at25["num_seeds"] == 3 and at4["num_seeds"] == 2
        # sweep_result: run (n, s) returns random + offset + 10 n + s
        assert at4["mean"] == pytest.approx((30.0 + 40.0 + 0.5) / (3326.0 - 18.0))
        assert at25["mean"] == pytest.approx((250.0 + 1.0) / (3326.0 - 18.0))
        assert list(cells) == ["gmmil", "gail"] and list(cells["gmmil"]) == [4, 25]


def test_summary_puts_our_cells_beside_the_published_rows(tmp_path):
    files = hopper_files(tmp_path)
    text = report.summary(files)
    lines = text.splitlines()
    head = "**hopper** (ours: expert 3,326.0, random 18.0; published: GAIL's expert 3,571.38)"
    assert lines[0] == head
    assert lines[2] == "| algorithm | 4 | 11 | 18 | 25 |"
    gmmil = next(line for line in lines if line.startswith("| GMMIL, ours"))
    at4 = (30.0 + 40.0 + 0.5) / (3326.0 - 18.0)
    at25 = (250.0 + 1.0) / (3326.0 - 18.0)
    sd4, sd25 = np.std([0, 1]) / (3326.0 - 18.0), np.std([0, 1, 2]) / (3326.0 - 18.0)
    assert gmmil == (
        f"| GMMIL, ours | {at4:.2f} ± {sd4:.2f} · 255 it. (cut) · 2 seeds | – | – "
        f"| {at25:.2f} ± {sd25:.2f} · 50 it. · 3 seeds |"
    )
    published = next(line for line in lines if line.startswith("| GAIL (λ = 0), published"))
    gail = figure_data.PUBLISHED["hopper"]["gail"]
    by_hand = [(r - 18.0) / (3571.38 - 18.0) for r in gail]
    cells = " | ".join(f"{x:.2f}" for x in by_hand)
    assert published == f"| GAIL (λ = 0), published | {cells} |"
    assert not any(line.startswith("| BC, published") for line in lines)  # no BC of ours
    assert lines[-1] == "From: " + ", ".join(f"`{f}`" for f in files[:2])  # c: not used


def test_summary_shows_gails_published_row_without_a_gail_of_ours(tmp_path):
    result = mode_scored(sweep_result("ant", dict(gmmil=(50, 0.0)), sizes=(4,)))
    path = write(tmp_path / "ant.json", result)
    text = report.summary([path])
    assert "| GAIL (λ = 0), published |" in text and "| GAIL (λ = 0), ours" not in text
    assert "· sampled" not in text


def test_command_line_takes_folders_and_says_what_is_wrong(tmp_path):
    files = hopper_files(tmp_path)
    cmd = [sys.executable, str(ROOT / "experiments" / "report.py"), "--summary"]
    done = subprocess.run([*cmd, *(str(f.parent) for f in files)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == report.summary(files)
    bad = tmp_path / "bad" / "hopper.json"
    bad.parent.mkdir()
    bad.write_text("{not json")
    done = subprocess.run([*cmd, str(bad.parent)], capture_output=True, text=True)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.startswith(f"error: {bad}: not JSON")


def test_summary_says_when_the_files_score_against_different_experts(tmp_path):
    old = mode_scored(sweep_result("ant", dict(gmmil=(50, 0.0)), sizes=(4,), expert=900.0))
    new = mode_scored(sweep_result("ant", dict(gail=(50, 0.0)), sizes=(4,)))
    paths = [write(tmp_path / "a" / "ant.json", old), write(tmp_path / "b" / "ant.json", new)]
    assert "2 expert records among the files" in report.summary(paths).splitlines()[0]
    assert "expert records" not in report.summary(paths[:1])


def test_summary_names_a_gail_rate_sweep_as_the_figures_do(tmp_path):
    result = mode_scored(sweep_result("hopper", {"gail-lr0.1": (50, 0.0)}, sizes=(25,)))
    text = report.summary([write(tmp_path / "hopper.json", result)])
    assert "| GAIL lr 0.1, ours |" in text and "gail-lr0.1" not in text

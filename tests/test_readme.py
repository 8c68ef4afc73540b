"""Every Python snippet of README.md runs verbatim (issue 17): taken from the README's text
and executed in order, in one namespace, as a reader pasting them one after another. Every
command of its bash blocks is accepted by its module's argparse (a renamed flag fails)."""

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"


def python_snippets() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def test_the_readme_has_python_snippets():
    assert len(python_snippets()) >= 4


@pytest.mark.slow  # compiles a trainer twice and the kernels: minutes on a loaded CPU
def test_every_python_snippet_of_the_readme_runs_as_written(capsys):
    namespace: dict = {}
    for i, code in enumerate(python_snippets()):
        exec(compile(code, f"README.md python snippet {i + 1}", "exec"), namespace)
    assert namespace["returns"].shape[0] == 3  # [seeds, episodes]
    assert namespace["out"].stopped == "deadline"  # two chunks, then Deadline.chunks(2)
    printed = [line.split()[0] for line in capsys.readouterr().out.splitlines()]
    assert [x for x in printed if x.isdigit()] == ["2", "4"]  # the hook's lines, per chunk


PLACEHOLDERS = {"N": "2", "I": "0"}
"""Words the README writes for a number the reader picks (``--num-processes N``)."""
NOT_OURS = ("pip ", "python -m pytest ")
"""Commands that are not the project's: installs and the test runner."""


def bash_commands() -> list[list[str]]:
    """Every command of the README's bash blocks as words: continuation lines joined,
    comments dropped, ``a && b`` split, a launcher before ``python`` (``srun …``) dropped."""
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", README.read_text(), re.S):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            while words:
                cut = words.index("&&") if "&&" in words else len(words)
                command, words = words[:cut], words[cut + 1 :]
                if "python" in command:
                    command = command[command.index("python") :]
                commands.append([PLACEHOLDERS.get(w, w) for w in command])
    return commands


# Runs each command's module as ``__main__`` with ArgumentParser.parse_args replaced by
# one that parses and then stops: the flags are checked by the module's own parser, and
# nothing after the parse (training, I/O) runs. Abbreviations are off, so a flag renamed
# to a longer name (--num-trajs -> --num-trajs-total) fails too.
PARSE_ONLY = r"""
import argparse, contextlib, io, json, os, runpy, sys

class Parsed(BaseException):
    pass

original_init = argparse.ArgumentParser.__init__

def no_abbreviations(self, *args, **kwargs):
    original_init(self, *args, **kwargs)
    self.allow_abbrev = False

argparse.ArgumentParser.__init__ = no_abbreviations
original = argparse.ArgumentParser.parse_args

def parse_only(self, args=None, namespace=None):
    original(self, args, namespace)
    raise Parsed

argparse.ArgumentParser.parse_args = parse_only
results = []
for words in json.loads(sys.argv[1]):
    err = io.StringIO()
    outcome = "ran without parsing its arguments"
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            if words[1] == "-m":
                sys.argv = [words[2], *words[3:]]
                runpy.run_module(words[2], run_name="__main__", alter_sys=True)
            else:
                sys.argv = words[1:]
                sys.path.insert(0, os.path.dirname(os.path.abspath(words[1])))
                runpy.run_path(words[1], run_name="__main__")
    except Parsed:
        outcome = "parsed"
    except SystemExit as e:
        outcome = f"exit {e.code}: {err.getvalue().strip()[-500:]}"
    except Exception as e:
        outcome = f"{type(e).__name__}: {e}"
    results.append(outcome)
print(json.dumps(results))
"""


def parse_outcomes(commands: list[list[str]]) -> list[str]:
    """What each ``python …`` command's argparse says of its words: 'parsed' or the error."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, "-c", PARSE_ONLY, json.dumps(commands)],
        capture_output=True, text=True, env=env, cwd=ROOT, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_every_bash_command_of_the_readme_is_accepted_by_its_parser():
    """Each ``python -m gmmil_jax.… / experiments/… / benchmarks/…`` command of a bash
    block parses as written (long jobs too: only the parse runs); the rest are installs
    and pytest, and nothing else hides among them."""
    commands = bash_commands()
    ours = [c for c in commands if not any(" ".join(c).startswith(p) for p in NOT_OURS)]
    for c in ours:
        assert c[:2] == ["python", "-m"] and c[2].startswith("gmmil_jax") or (
            c[0] == "python" and c[1].split("/")[0] in ("experiments", "benchmarks")
        ), f"a README command of unknown kind: {shlex.join(c)}"
    assert len(ours) >= 10 and len(commands) - len(ours) == 3  # 2 pip installs, pytest
    outcomes = parse_outcomes(ours)
    bad = [f"{shlex.join(c)}\n    -> {o}" for c, o in zip(ours, outcomes) if o != "parsed"]
    assert not bad, "\n".join(bad)


def test_a_renamed_flag_fails_the_parse_check():
    """The check can fail: a flag no parser has, a bad choice, a missing subcommand."""
    outcomes = parse_outcomes([
        ["python", "-m", "gmmil_jax.run", "--env", "cartpole", "--num-trajectories", "4"],
        ["python", "-m", "gmmil_jax.plot", "runs/x", "--output", "curves.png"],
        ["python", "experiments/sweep.py", "--task", "acrobot", "--seed", "7", "--nope"],
        ["python", "-m", "gmmil_jax.formats", "conver", "a.npz", "b.npz"],
        ["python", "-m", "gmmil_jax.experts", "demos", "--env", "acrobot", "--num-traj", "25"],
        ["python", "-m", "gmmil_jax.experts", "demos", "--env", "acrobot", "--num-trajs", "25"],
    ])  # fmt: skip
    assert all(o.startswith("exit 2: ") for o in outcomes[:-1]), outcomes
    assert "--num-trajectories" in outcomes[0] and "--output" in outcomes[1], outcomes
    assert "--num-traj 25" in outcomes[4] and outcomes[5] == "parsed", outcomes

"""Every Python snippet of README.md runs verbatim (issue 17): taken from the README's text
and executed in order, in one namespace, as a reader pasting them one after another."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"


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

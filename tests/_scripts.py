"""Load the repository's scripts (``experiments/*.py``, ``benchmarks/*.py``) as modules.

They are not part of the installed package, so the tests that check their functions
import them by path. The module is registered under its file's stem before it runs
(dataclasses and pickling look their module up in ``sys.modules``); a module already
loaded from the same file is returned as it is.
"""

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]


def load_script(relpath: str) -> ModuleType:
    """The script at ``ROOT / relpath`` as a module named after its stem."""
    path = (ROOT / relpath).resolve()
    loaded = sys.modules.get(path.stem)
    if loaded is not None and Path(getattr(loaded, "__file__", "") or "").resolve() == path:
        return loaded
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = module
    spec.loader.exec_module(module)
    return module

"""No pickle anywhere: a model or project file from someone else must never be able to run code.

The scan parses every ``.py`` file of the repository (not the virtual environment) with :mod:`ast`,
so words in comments and strings do not count, and flags:

* imports of ``pickle``, ``cPickle``, ``_pickle``, ``shelve``, ``marshal``, ``joblib``, ``dill``,
  ``cloudpickle`` (and ``__import__``/``importlib.import_module`` of them);
* calls of ``pickle.load(s)``, ``marshal.load(s)``, ``torch.load``, ``joblib.load``, ``*.read_pickle``;
* any call passing ``allow_pickle=`` something other than the constant ``False``;
* ``np.load`` / ``numpy.load`` (or a bare ``load`` imported from numpy) without ``allow_pickle=False``.

The scanner itself is tested on snippets that contain each forbidden pattern.
"""

import ast
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SKIP_DIRS = {".git", ".venv", "venv", "build", "dist", "node_modules", "__pycache__", ".hypothesis",
             ".pytest_cache", "shared"}
BANNED_MODULES = {"pickle", "cPickle", "_pickle", "shelve", "marshal", "joblib", "dill", "cloudpickle"}
BANNED_CALLS = {("pickle", "load"), ("pickle", "loads"), ("pickle", "Unpickler"), ("marshal", "load"),
                ("marshal", "loads"), ("torch", "load"), ("joblib", "load"), ("shelve", "open"),
                ("dill", "load"), ("dill", "loads"), ("cloudpickle", "load"), ("cloudpickle", "loads")}
NUMPY_NAMES = {"np", "numpy", "onp"}


def python_files(root=ROOT):
    """Every ``.py`` file of the repository, skipping virtual environments and caches."""
    for folder, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if d not in SKIP_DIRS and not d.startswith(".venv")
                         and not d.endswith(".egg-info"))
        for f in sorted(files):
            if f.endswith(".py"):
                yield os.path.join(folder, f)


def _dotted(node):
    """``a.b.c`` for a Name/Attribute chain, else ``None``."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
        return ".".join(reversed(parts))
    return None


SAVE_NAMES = {"save", "savez", "savez_compressed"}


def scan_source(source, filename="<string>", allow_pickle_writes=False):
    """List of ``"file:line: problem"`` strings for every pickle use in ``source``.

    ``allow_pickle_writes`` lets ``np.save(..., allow_pickle=True)`` pass: tests and benchmarks
    write pickled ``.npy`` payloads on purpose, to prove the loaders refuse them. Reading with
    pickle is flagged everywhere.
    """
    tree = ast.parse(source, filename=filename)
    problems = []
    numpy_load_aliases = set()  # names bound by "from numpy import load [as x]"

    def flag(node, what):
        problems.append(f"{filename}:{getattr(node, 'lineno', '?')}: {what}")

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in BANNED_MODULES:
                    flag(node, f"imports {a.name}")
        elif isinstance(node, ast.ImportFrom):
            mod = (node.module or "").split(".")[0]
            if mod in BANNED_MODULES:
                flag(node, f"imports from {node.module}")
            if mod == "numpy":
                for a in node.names:
                    if a.name == "load":
                        numpy_load_aliases.add(a.asname or a.name)
            if mod == "torch" and any(a.name == "load" for a in node.names):
                flag(node, "imports torch.load")

    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        name = _dotted(node.func) or ""
        parts = name.split(".")
        kw = {k.arg: k.value for k in node.keywords if k.arg}
        if len(parts) >= 2 and (parts[-2], parts[-1]) in BANNED_CALLS:
            flag(node, f"calls {name}")
        if parts[-1] == "read_pickle":
            flag(node, f"calls {name}")
        if name in ("__import__", "importlib.import_module") and node.args:
            a0 = node.args[0]
            if isinstance(a0, ast.Constant) and isinstance(a0.value, str) \
                    and a0.value.split(".")[0] in BANNED_MODULES:
                flag(node, f"imports {a0.value} dynamically")
        if "allow_pickle" in kw:
            v = kw["allow_pickle"]
            is_write = parts[-1] in SAVE_NAMES
            if not (isinstance(v, ast.Constant) and v.value is False) and not (is_write and allow_pickle_writes):
                flag(node, f"passes allow_pickle={ast.unparse(v)}")
        is_np_load = (len(parts) == 2 and parts[0] in NUMPY_NAMES and parts[1] == "load") or \
                     (len(parts) == 1 and parts[0] in numpy_load_aliases)
        if is_np_load:
            v = kw.get("allow_pickle")
            if not (isinstance(v, ast.Constant) and v.value is False):
                flag(node, f"calls {name}(...) without allow_pickle=False")
    return problems


def test_repository_has_no_pickle():
    files = list(python_files())
    # The scan must actually see the packages, or it proves nothing.
    rel = {os.path.relpath(f, ROOT).replace(os.sep, "/") for f in files}
    assert "aam/landmarks.py" in rel and "tests/test_no_pickle.py" in rel
    problems = []
    for path in files:
        with open(path, "rb") as f:
            source = f.read()
        rel_path = os.path.relpath(path, ROOT).replace(os.sep, "/")
        try:
            problems += scan_source(source, rel_path,
                                    allow_pickle_writes=rel_path.startswith(("tests/", "benchmarks/")))
        except SyntaxError as e:  # a file we cannot parse cannot be vouched for
            problems.append(f"{rel_path}: cannot parse ({e.msg}, line {e.lineno})")
    assert problems == [], "pickle (or an unpickling loader) found:\n" + "\n".join(problems)


@pytest.mark.parametrize("snippet", [
    "import pickle",
    "import cPickle as p",
    "import pickle as p, os",
    "from pickle import loads",
    "import shelve",
    "import marshal",
    "import joblib",
    "import dill",
    "from joblib import load",
    "__import__('pickle')",
    "import importlib\nimportlib.import_module('pickle')",
    "x = pickle.loads(b'')",
    "x = marshal.loads(b'')",
    "import torch\nm = torch.load('m.pt')",
    "from torch import load",
    "import pandas as pd\ndf = pd.read_pickle('f')",
    "import numpy as np\na = np.load('a.npy', allow_pickle=True)",
    "import numpy as np\na = np.load('a.npy')",
    "import numpy\na = numpy.load('a.npz', mmap_mode='r')",
    "from numpy import load\na = load('a.npy')",
    "from numpy import load as L\na = L('a.npy')",
    "import numpy as np\nflag = True\na = np.load('a.npy', allow_pickle=flag)",
    "import numpy as np\na = np.lib.format.read_array(f, allow_pickle=True)",
])
def test_scanner_flags_each_pattern(snippet):
    assert scan_source(snippet), f"scanner missed: {snippet!r}"


@pytest.mark.parametrize("snippet", [
    "import numpy as np\na = np.load('a.npy', allow_pickle=False)",
    "import numpy as np\nwith np.load(f, allow_pickle=False) as z:\n    pass",
    "# import pickle  (a comment is not code)",
    "s = 'pickle.loads is banned'",
    "import json\nd = json.load(f)",
    "import numpy as np\nnp.save('a.npy', np.zeros(3), allow_pickle=False)",
])
def test_scanner_allows_safe_code(snippet):
    assert scan_source(snippet) == []


def test_pickled_payloads_may_be_written_only_by_tests():
    write = "import numpy as np\nnp.save(buf, objs, allow_pickle=True)"
    read = "import numpy as np\nnp.load(buf, allow_pickle=True)"
    assert scan_source(write) and scan_source(write, allow_pickle_writes=False)  # never in the packages
    assert scan_source(write, allow_pickle_writes=True) == []  # tests build hostile files on purpose
    assert scan_source(read, allow_pickle_writes=True)  # but nothing may read with pickle

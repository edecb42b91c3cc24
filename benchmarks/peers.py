"""Peer libraries (menpofit, dlib) live in their own cached virtual environments, never in ours.

``ensure_venv(name, requirements)`` builds ``peers/NAME`` under the workbench's cache folder
(:func:`animator.cache.cache_root`: ``$AAM_WORKBENCH_CACHE``, else ``~/.cache/aam-workbench``) once
and returns its python; ``run_in_venv`` runs a worker script there and parses the JSON line it
prints last.
"""

import json
import os
import subprocess
import sys

from animator.cache import user_cache_dir


def ensure_venv(name, requirements):
    """Create (once) a venv with ``requirements`` installed; return its python executable."""
    root = os.path.join(user_cache_dir("peers"), name)
    py = os.path.join(root, "bin", "python")
    stamp = os.path.join(root, "requirements.txt")
    want = "\n".join(requirements) + "\n"
    if os.path.exists(py) and os.path.exists(stamp) and open(stamp).read() == want:
        return py
    subprocess.run([sys.executable, "-m", "venv", "--clear", root], check=True)
    subprocess.run([py, "-m", "pip", "install", "-q", "--upgrade", "pip"], check=True)
    subprocess.run([py, "-m", "pip", "install", "-q", *requirements], check=True)
    with open(stamp, "w") as f:
        f.write(want)
    return py


def run_in_venv(py, script, args, timeout=None):
    """Run ``script`` with the venv's python; return the JSON object of its last stdout line."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    out = subprocess.run([py, script, *map(str, args)], check=True, capture_output=True, text=True,
                         timeout=timeout, env=env)
    lines = [ln for ln in out.stdout.splitlines() if ln.strip()]
    if not lines:
        raise RuntimeError(f"{script} printed nothing; stderr:\n{out.stderr[-2000:]}")
    return json.loads(lines[-1])

"""The numba cache folder: writable or off, and fresh whenever any of lawine's sources changes.

numba checks a cached kernel against its own file only, so a kernel that inlines a function of
another module would load stale machine code after that module changed (:mod:`engine.jit`).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _tree(root: Path) -> None:
    for package in ("engine", "systems"):
        (root / package).mkdir(parents=True)
        (root / package / "__init__.py").write_text("")
    (root / "systems" / "kernel.py").write_text("x = 1\n")


def test_the_source_stamp_changes_with_any_source_file_and_only_then(tmp_path):
    from engine.jit import source_stamp

    _tree(tmp_path)
    first = source_stamp(tmp_path, ("engine", "systems"))
    assert source_stamp(tmp_path, ("engine", "systems")) == first
    (tmp_path / "systems" / "notes.txt").write_text("not a source")
    assert source_stamp(tmp_path, ("engine", "systems")) == first
    kernel = tmp_path / "systems" / "kernel.py"
    kernel.write_text("x = 22\n")  # resized
    resized = source_stamp(tmp_path, ("engine", "systems"))
    assert resized != first
    st = kernel.stat()
    os.utime(kernel, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # touched: same size, later time
    touched = source_stamp(tmp_path, ("engine", "systems"))
    assert touched != resized
    (tmp_path / "engine" / "more.py").write_text("")  # added
    assert source_stamp(tmp_path, ("engine", "systems")) != touched


def test_the_cache_goes_into_a_folder_named_by_the_stamp_of_lawines_sources(tmp_path):
    from engine.jit import source_stamp

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", "import os, engine.jit as j; print(j.CACHE_ENABLED); "
                          "print(os.environ['NUMBA_CACHE_DIR'])"], cwd=ROOT, env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == ["True", str(tmp_path / "cache" / source_stamp(ROOT))]


def test_stamp_folders_unused_for_a_week_are_pruned_and_nothing_else(tmp_path):
    from engine.jit import STALE_S, _prune

    names = ("0123456789abcdef", "fedcba9876543210", "my-notes", "aaaabbbbccccdddd")
    old, recent, other, keep = (tmp_path / name for name in names)
    for folder in (old, recent, other, keep):
        folder.mkdir()
        (folder / "index.nbi").write_text("")
    past = time.time() - STALE_S - 60.0
    for folder in (old, other, keep):
        os.utime(folder, (past, past))
    _prune(tmp_path, keep.name)
    assert not old.exists() and recent.exists() and other.exists() and keep.exists()


def test_a_child_process_uses_its_parents_cache_folder_not_one_inside_it(tmp_path):
    # (the folder chosen was written back into NUMBA_CACHE_DIR, and a child took it for its base:
    # base/stamp/stamp, compiling everything again)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    child = ("import os, subprocess, sys, engine.jit; print(os.environ['NUMBA_CACHE_DIR']); sys.stdout.flush(); "
             "subprocess.run([sys.executable, '-c', 'import os, engine.jit; print(os.environ[\"NUMBA_CACHE_DIR\"])'], "
             "check=True)")
    out = subprocess.run([sys.executable, "-c", child], cwd=ROOT, env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    assert len(out) == 2 and out[0] == out[1] and Path(out[0]).parent == tmp_path / "cache", out


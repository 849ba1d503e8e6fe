"""jitcache: numba's cache keyed by the compiled code's sources (no stale kernels).

The trap it closes: numba keys a cached kernel on its own file only, so a changed callee in
another file leaves the old machine code in use.  A temporary two-package project shows the
trap with numba's plain cache and its absence with :func:`jitcache.configure`.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import jitcache

REPO = Path(jitcache.__file__).resolve().parents[1]

CALLEE = "from numba import njit\n\n\n@njit(cache=True)\ndef f():\n    return {value}\n"
KERNEL = ("from numba import njit\n\nfrom pa.callee import f\n\n\n"
          "@njit(cache=True)\ndef g():\n    return f() + 10\n")
HELPER = "def unrelated():\n    return {value}\n"


def _project(root: Path) -> None:
    for pkg in ("pa", "pb"):
        (root / pkg).mkdir(parents=True)
        (root / pkg / "__init__.py").write_text("")
    (root / "pa" / "callee.py").write_text(CALLEE.format(value=1))
    (root / "pb" / "kernel.py").write_text(KERNEL)
    (root / "pb" / "helper.py").write_text(HELPER.format(value=1))


def _run(root: Path, cache: Path, keyed: bool) -> int:
    """g() in a fresh interpreter, numba's cache under ``cache`` (keyed by jitcache or not)."""
    code = textwrap.dedent(f"""
        import sys
        sys.path[:0] = [{str(root)!r}, {str(REPO)!r}]
        if {keyed!r}:
            import jitcache
            jitcache.configure(root=__import__("pathlib").Path({str(root)!r}),
                               packages=("pa", "pb"))
        from pb.kernel import g
        print(g())
    """)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=300, cwd=root)
    assert out.returncode == 0, out.stderr
    return int(out.stdout.split()[-1])


def _edit_callee(root: Path, value: int) -> None:
    """Change the callee only; the kernel's file keeps its mtime and size (numba's key)."""
    kernel = root / "pb" / "kernel.py"
    st = kernel.stat()
    (root / "pa" / "callee.py").write_text(CALLEE.format(value=value))
    os.utime(kernel, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_changed_callee_is_recompiled_with_jitcache_and_stale_without(tmp_path):
    plain, keyed = tmp_path / "plain", tmp_path / "keyed"
    _project(plain)
    _project(keyed)
    assert _run(plain, tmp_path / "cache-plain", keyed=False) == 11
    assert _run(keyed, tmp_path / "cache-keyed", keyed=True) == 11
    _edit_callee(plain, 2)
    _edit_callee(keyed, 2)
    # numba's own cache: the kernel's entry is still valid by its key -> the old callee
    assert _run(plain, tmp_path / "cache-plain", keyed=False) == 11
    # keyed by the sources: a new directory, compiled again with the new callee
    assert _run(keyed, tmp_path / "cache-keyed", keyed=True) == 12
    # and the directory of the first key is still there (a cache, not a rebuild each time)
    dirs = sorted(p.name for p in (tmp_path / "cache-keyed").iterdir() if p.is_dir())
    assert len(dirs) == 2 and all(d.startswith("src-") for d in dirs)


def test_key_follows_the_compiled_closure_only(tmp_path):
    _project(tmp_path)
    k0 = jitcache.source_key(tmp_path, ("pa", "pb"))
    closure = {p.relative_to(tmp_path).as_posix()
               for p in jitcache.compiled_closure(tmp_path, ("pa", "pb"))}
    assert closure == {"pa/__init__.py", "pa/callee.py", "pb/__init__.py", "pb/kernel.py"}
    (tmp_path / "pb" / "helper.py").write_text(HELPER.format(value=2))   # not compiled
    assert jitcache.source_key(tmp_path, ("pa", "pb")) == k0
    (tmp_path / "pa" / "callee.py").write_text(CALLEE.format(value=3))
    assert jitcache.source_key(tmp_path, ("pa", "pb")) != k0


def test_explicit_cache_dir_is_the_parent_and_is_not_nested(tmp_path):
    """An explicit NUMBA_CACHE_DIR (the Makefile's, shared with the vcan VM) is the parent; a
    child that inherits an already keyed directory keys it again under the same parent."""
    _project(tmp_path)
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "vm-cache")}
    d1 = jitcache.configure(tmp_path, ("pa", "pb"), env=env)
    assert d1.parent == tmp_path / "vm-cache" and env["NUMBA_CACHE_DIR"] == str(d1)
    assert jitcache.configure(tmp_path, ("pa", "pb"), env=env) == d1     # idempotent
    (tmp_path / "pa" / "callee.py").write_text(CALLEE.format(value=4))
    d2 = jitcache.configure(tmp_path, ("pa", "pb"), env=env)            # inherited, re-keyed
    assert d2.parent == d1.parent and d2 != d1


def test_the_project_closure_holds_the_kernels_and_not_the_shells():
    """What is compiled and what it calls is in the key; the bus shell and CLI are not."""
    names = {p.relative_to(REPO).as_posix() for p in jitcache.compiled_closure()}
    assert {"firmware_sim/step.py", "firmware_sim/ekf.py", "firmware_sim/records.py",
            "bench/plant/kernels.py", "bench/studies/mc_kernels.py",
            "bench/plant/parameters.py"} <= names
    assert not names & {"firmware_sim/process.py", "firmware_sim/node.py", "firmware_sim/shell.py",
                        "bench/loop/supervisor.py", "bench/cli.py"}


def test_importing_the_packages_sets_the_keyed_directory(tmp_path):
    code = ("import os, firmware_sim, jitcache\n"
            "print(os.environ['NUMBA_CACHE_DIR'])\n"
            "import numba.core.config as c\nprint(c.CACHE_DIR)\n")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=120, cwd=REPO)
    assert out.returncode == 0, out.stderr
    want = str(tmp_path / f"src-{jitcache.source_key()}")
    assert out.stdout.split() == [want, want]


def test_the_key_is_remembered_by_the_files_signature(tmp_path, monkeypatch):
    """The memo gives the key without reading the sources while no file changed; an edit that
    keeps the size and sets the mtime back (the trap above) still changes the signature (its
    ctime), so the key is computed again from the new contents."""
    root, parent = tmp_path / "proj", tmp_path / "cache"
    _project(root)
    monkeypatch.setattr(jitcache, "SETTLED_S", 0.2)
    time.sleep(0.3)
    k0 = jitcache.remembered_key(parent, root, ("pa", "pb"))
    assert k0 == jitcache.source_key(root, ("pa", "pb"))
    assert (parent / jitcache.MEMO_NAME).is_file()
    real = jitcache.source_key
    monkeypatch.setattr(jitcache, "source_key", lambda *a: pytest.fail("sources read"))
    assert jitcache.remembered_key(parent, root, ("pa", "pb")) == k0     # from the memo
    callee = root / "pa" / "callee.py"
    st = callee.stat()
    callee.write_text(CALLEE.format(value=5))                # same size
    os.utime(callee, ns=(st.st_atime_ns, st.st_mtime_ns))    # same mtime
    assert callee.stat().st_size == st.st_size and callee.stat().st_mtime_ns == st.st_mtime_ns
    monkeypatch.setattr(jitcache, "source_key", real)
    k1 = jitcache.remembered_key(parent, root, ("pa", "pb"))
    assert k1 == jitcache.source_key(root, ("pa", "pb")) != k0


def test_a_signature_is_not_remembered_while_files_are_fresh(tmp_path, monkeypatch):
    """A file written just now (within SETTLED_S) may be written again within the same
    timestamp tick: its signature is not remembered (computed each time until it settles)."""
    root, parent = tmp_path / "proj", tmp_path / "cache"
    _project(root)
    assert jitcache.remembered_key(parent, root, ("pa", "pb")) == \
        jitcache.source_key(root, ("pa", "pb"))
    assert not (parent / jitcache.MEMO_NAME).exists()
    parent.mkdir()
    (parent / jitcache.MEMO_NAME).write_text("not json")        # a broken memo: ignored
    monkeypatch.setattr(jitcache, "SETTLED_S", 0.2)
    time.sleep(0.3)
    jitcache.remembered_key(parent, root, ("pa", "pb"))
    assert len(json.loads((parent / jitcache.MEMO_NAME).read_text())) == 1

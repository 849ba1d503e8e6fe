"""numba's on-disk cache in a directory keyed by the sources of the compiled code.

numba (0.60-0.68) keys a cached kernel on its *own* source file only (path, mtime, size): when
a function it calls, or a constant it reads, changes in another file, the cached machine code
is loaded unchanged and the process silently runs the old code (issue 10 hit this: stale
Monte Carlo figures until the caches were removed by hand).  :func:`configure` makes that
impossible in normal use: before any compiled module is imported it points
``NUMBA_CACHE_DIR`` at ``PARENT/src-<key>``, where ``key`` is a hash of every source file that
compiled code can depend on, so that any change to them selects a new, empty directory.

- **Which files.** The modules of the project packages (:data:`PACKAGES`) that import numba,
  and everything they import from the project, transitively (module-level or not), with the
  ``__init__.py`` of every package on the way: a kernel can only call or read what its module
  imports.  Editing a module outside that closure (the bus shell, the supervisor, the CLI)
  keeps the key, so it does not cost a recompilation of every kernel.
- **Which parent.** An explicit ``NUMBA_CACHE_DIR`` is honoured as the parent (the vcan
  stage's User-Mode Linux guest sees the checkout's own ``.cache/numba`` over hostfs: the same
  sources, the same key, and what the host compiled, since tools/vcan_vm floors the sources'
  mtimes to the whole seconds hostfs shows).  A ``NUMBA_CACHE_DIR`` that already
  ends in ``src-<16 hex>`` was set by :func:`configure` in a parent process: its directory is
  the parent again (so a child started after an edit re-keys instead of nesting).  Without
  one: ``.cache/numba`` of the checkout when it is writable, else the user's cache directory
  (``$XDG_CACHE_HOME`` or ``~/.cache``, ``edt-bench/numba``).
- **Cleanup.** Each call touches its directory; sibling ``src-*`` directories unused for
  :data:`PRUNE_AFTER_S` are removed.

Called by ``firmware_sim/__init__.py`` and ``bench/__init__.py``, so every entry point of
both packages (``edt-fsw``, ``edt-bench``, the tests, ``python -m bench...``) runs it first.

- **Cost.** Finding the closure reads and parses every module of the packages: ~75 ms on a
  host, but seconds per process where every file access is slow (the vcan stage's guest). So
  the key is remembered in ``PARENT/.source-keys.json`` against a *signature* of the packages'
  files (each one's path, size, mtime and ctime in ns: any write changes the ctime, which
  ``os.utime`` cannot set back) and computed again only when the signature is new. A
  signature is remembered only once every file is older than :data:`SETTLED_S` (as git's
  "racy" index entries: an edit within the file system's timestamp tick of the one before
  could leave the signature unchanged). The guest, whose ctimes are whole seconds, adds its
  own signature to the memo once.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import sys
import time
from pathlib import Path

#: The project's top-level packages (where compiled code and what it imports live).
PACKAGES = ("protocols", "telemetry", "firmware_sim", "bench")
#: The checkout (or site-packages) holding them.
ROOT = Path(__file__).resolve().parent.parent
#: Sibling key directories not touched for this long are removed.
PRUNE_AFTER_S = 7 * 86400.0
KEY_CHARS = 16
#: The memo of keys by signature, in the parent directory (module doc: Cost).
MEMO_NAME = ".source-keys.json"
MEMO_ENTRIES = 16
#: A signature is remembered only when its newest file is older than this [s].
SETTLED_S = 2.0

_KEYED = re.compile(r"^src-[0-9a-f]{%d}$" % KEY_CHARS)
_USES_NUMBA = re.compile(r"^\s*(?:import\s+numba|from\s+numba[\s.])", re.M)
# "from a.b import (c, d)" / "from a.b import c, d" / "import a.b as x, c"
_FROM = re.compile(r"^\s*from\s+([\w.]+)\s+import\s+(\([^)]*\)|[^\n]*)", re.M)
_IMPORT = re.compile(r"^\s*import\s+([^\n]+)", re.M)


def _modules(root: Path, packages) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` of ``packages`` under ``root``."""
    out = {}
    for pkg in packages:
        base = root / pkg
        if not base.is_dir():
            continue
        for path in base.rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _imported(text: str) -> set[str]:
    """Dotted names a source imports (for ``from X import a``: X and X.a)."""
    names = set()
    for mod, what in _FROM.findall(text):
        names.add(mod)
        for item in re.sub(r"#[^\n]*", "", what).strip("() \t\n").split(","):
            item = item.strip().split(" as ")[0].strip()
            if item:
                names.add(f"{mod}.{item}")
    for line in _IMPORT.findall(text):
        for item in re.sub(r"#.*", "", line).split(","):
            item = item.strip().split(" as ")[0].strip()
            if item:
                names.add(item)
    return names


def compiled_closure(root: Path = ROOT, packages=PACKAGES) -> list[Path]:
    """The files compiled code can depend on (module doc), sorted."""
    mods = _modules(root, packages)
    texts = {name: path.read_text(encoding="utf-8", errors="replace")
             for name, path in mods.items()}
    todo = [name for name, text in texts.items() if _USES_NUMBA.search(text)]
    seen = set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts)) if ".".join(parts[:i]) in mods]
        todo += [m for m in _imported(texts[name]) if m in mods and m not in seen]
    return sorted(mods[name] for name in seen)


def source_key(root: Path = ROOT, packages=PACKAGES) -> str:
    """Hash of the closure's paths (relative to ``root``) and contents."""
    h = hashlib.sha256()
    for path in compiled_closure(root, packages):
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        h.update(path.read_bytes() + b"\0")
    return h.hexdigest()[:KEY_CHARS]


def signature(root: Path = ROOT, packages=PACKAGES) -> tuple[str, float]:
    """(hash of every package file's path, size, mtime and ctime in ns, the newest of those
    times [s]): what any edit of a file the key could depend on changes."""
    h = hashlib.sha256()
    newest = 0
    for _name, path in sorted(_modules(root, packages).items()):
        st = path.stat()
        h.update(f"{path.relative_to(root).as_posix()}\0{st.st_size}\0{st.st_mtime_ns}\0"
                 f"{st.st_ctime_ns}\n".encode())
        newest = max(newest, st.st_mtime_ns, st.st_ctime_ns)
    return h.hexdigest(), newest / 1e9


def remembered_key(parent: Path, root: Path = ROOT, packages=PACKAGES) -> str:
    """:func:`source_key`, from the memo in ``parent`` when the packages' signature is in it
    (module doc: Cost); a new key is added to the memo once the files have settled."""
    sig, newest = signature(root, packages)
    memo_file = parent / MEMO_NAME
    try:
        memo = json.loads(memo_file.read_text())
    except (OSError, ValueError):
        memo = {}
    if not isinstance(memo, dict):
        memo = {}
    key = memo.get(sig)
    if isinstance(key, str) and re.fullmatch(r"[0-9a-f]{%d}" % KEY_CHARS, key):
        return key
    key = source_key(root, packages)
    if time.time() - newest > SETTLED_S:
        memo = {sig: key, **{k: v for k, v in list(memo.items())[:MEMO_ENTRIES - 1] if k != sig}}
        tmp = memo_file.with_name(f"{MEMO_NAME}.{os.getpid()}.tmp")
        try:
            parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps(memo))
            os.replace(tmp, memo_file)
        except OSError:
            tmp.unlink(missing_ok=True)
    return key


def _default_parent(root: Path) -> Path:
    if (root / "pyproject.toml").is_file() and os.access(root, os.W_OK):
        return root / ".cache" / "numba"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "edt-bench" / "numba"


def cache_parent(env=None, root: Path = ROOT) -> Path:
    """Where the keyed directories live (module doc: explicit, inherited or default)."""
    env = os.environ if env is None else env
    given = env.get("NUMBA_CACHE_DIR", "")
    if not given:
        return _default_parent(root)
    p = Path(given)
    return p.parent if _KEYED.match(p.name) else p


def _prune(parent: Path, keep: Path) -> None:
    now = time.time()
    try:
        siblings = list(parent.iterdir())
    except OSError:
        return
    for d in siblings:
        try:
            if d != keep and _KEYED.match(d.name) and now - d.stat().st_mtime > PRUNE_AFTER_S:
                shutil.rmtree(d, ignore_errors=True)
        except OSError:
            pass


def configure(root: Path = ROOT, packages=PACKAGES, env=None) -> Path | None:
    """Point ``NUMBA_CACHE_DIR`` (in ``env``, default ``os.environ``) at the keyed directory.

    Returns it, or None when no directory can be created (numba's own default then applies,
    with its stale-cache trap; a warning says so).  Idempotent.
    """
    env = os.environ if env is None else env
    parent = cache_parent(env, root)
    target = parent / f"src-{remembered_key(parent, root, packages)}"
    try:
        target.mkdir(parents=True, exist_ok=True)
        os.utime(target)
    except OSError as exc:
        print(f"warning: jitcache: cannot use {target} ({exc}); numba's default cache applies",
              file=sys.stderr)
        return None
    env["NUMBA_CACHE_DIR"] = str(target)
    if env is os.environ and "numba.core.config" in sys.modules:
        sys.modules["numba.core.config"].reload_config()     # numba already imported
    _prune(target.parent, target)
    return target


__all__ = ["configure", "source_key", "remembered_key", "signature", "compiled_closure",
           "cache_parent", "PACKAGES"]

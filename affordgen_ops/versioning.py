"""Code versions derived from the code itself, so a cache is never called up to date after its code changed.

Each Dagster asset's ``code_version`` is :func:`code_version` of the modules its stage runs: a hash of
the source files of those modules and of every project package they import, found by reading their
``import`` statements (inside functions too). The unit is a *package*: reaching any module of
``affordgen_ops.trajectories`` takes in every file of that package, since packages here load modules by
name (``importlib``) where no import statement shows it. A top-level module (``affordgen_ops/conventions.py``)
is taken alone.

Stable across machines and checkouts: the hash covers each file's relative path (POSIX form, sorted)
and its bytes, nothing of the absolute location, mtimes or the Python version. Third-party packages are
not hashed (``requirements/lock.txt`` pins them). Editing a comment also changes the version: a
needless re-run is cheap next to a stale cache.

    code_version("assets.trajectories", "affordgen_ops.trajectories")   # one line per asset
"""

from __future__ import annotations

import ast
import hashlib
from collections.abc import Iterable
from functools import cache
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent
#: Imports followed from file to file (the library); other project modules count only when named.
FOLLOWED_PACKAGES = ("affordgen_ops",)
VERSION_LENGTH = 16


def _unit_files(root: Path, dotted: str) -> list[Path]:
    """The files ``dotted`` stands for under ``root``: a second-level package's whole tree, a module's file.

    ``affordgen_ops.trajectories.generate`` is the package ``affordgen_ops/trajectories/``;
    ``affordgen_ops.conventions.TASKS`` the module ``affordgen_ops/conventions.py``; ``affordgen_ops`` its
    ``__init__.py``.
    """
    parts = dotted.split(".")
    if len(parts) == 1:
        init, single = root / parts[0] / "__init__.py", root / f"{parts[0]}.py"
        return [init] if init.is_file() else [single] if single.is_file() else []
    unit = root / parts[0] / parts[1]
    if (unit / "__init__.py").is_file():
        return sorted(p for p in unit.rglob("*.py") if "__pycache__" not in p.parts)
    if unit.with_suffix(".py").is_file():
        return [unit.with_suffix(".py")]
    return []


def _imports(path: Path, root: Path) -> set[str]:
    """Dotted names of the followed packages that ``path`` imports (absolute and relative imports).

    Read once per file version and process (``_parsed_imports``): every asset's version walks much the same
    files, and parsing them all again for each made importing the Definitions take seconds, paid by every
    run and step process at its start.
    """
    stat = path.stat()
    return _parsed_imports(path, root, stat.st_mtime_ns, stat.st_size)


@cache
def _parsed_imports(path: Path, root: Path, mtime_ns: int, size: int) -> frozenset[str]:
    tree = ast.parse(path.read_bytes(), filename=str(path))
    package = ".".join(path.relative_to(root).with_suffix("").parts[:-1])
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join([*base, node.module] if node.module else base)
            else:
                module = node.module or ""
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)  # ``from pkg import submodule``
    return frozenset(n for n in names if n.split(".")[0] in FOLLOWED_PACKAGES)


def source_files(modules: Iterable[str], root: Path = PROJECT_ROOT) -> list[Path]:
    """Every project source file the given modules depend on (themselves included), sorted."""
    root = Path(root)
    units: dict[str, list[Path]] = {}  # a package's files, listed once per call (not once per import of it)

    def files_of(dotted: str) -> list[Path]:
        unit = ".".join(dotted.split(".")[:2])  # what ``_unit_files`` reads of a dotted name
        if unit not in units:
            units[unit] = _unit_files(root, unit)
        return units[unit]

    seen: set[Path] = set()
    pending = [f for m in modules for f in files_of(m)]
    missing = [m for m in modules if not files_of(m)]
    if missing:
        raise ValueError(f"no source under {root} for {', '.join(missing)}")
    while pending:
        path = pending.pop()
        if path in seen:
            continue
        seen.add(path)
        for name in _imports(path, root):
            pending.extend(f for f in files_of(name) if f not in seen)
    return sorted(seen, key=lambda p: p.relative_to(root).as_posix())


def hash_files(files: Iterable[Path], root: Path = PROJECT_ROOT) -> str:
    """SHA-256 over (relative POSIX path, content hash) of each file, in sorted order."""
    digest = hashlib.sha256()
    for path in sorted(files, key=lambda p: Path(p).relative_to(root).as_posix()):
        digest.update(Path(path).relative_to(root).as_posix().encode() + b"\0")
        digest.update(hashlib.sha256(Path(path).read_bytes()).digest())
    return digest.hexdigest()


@cache
def _cached_version(modules: tuple[str, ...], root: Path) -> str:
    return hash_files(source_files(modules, root), root)[:VERSION_LENGTH]


def code_version(*modules: str, root: Path | None = None) -> str:
    """The code version of a stage that runs ``modules`` (dotted names; packages or modules of the project).

    Cached per process for the project's own tree; pass ``root`` to version another copy of it (tests).
    """
    if not modules:
        raise ValueError("code_version needs at least one module")
    return _cached_version(tuple(sorted(modules)), Path(root or PROJECT_ROOT).resolve())

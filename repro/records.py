"""Work records of the reproduction's frames, rendered by volren once and kept on disk.

``Records(setting).work(case, mode, view=0, octree=True)`` is the dashsim input of one
frame: a :class:`dashsim.FrameWork` (nonadaptive) or :class:`dashsim.AdaptiveWork`
(adaptive: w_max 4, threshold 16 under the case's rule), with every traced ray's memory
reads (:mod:`volren.access_trace`) so the DASH memory model can charge stalls.  Frames are
rendered with the paper's 8 x 8 tiles (``tile=4`` for Table 2's 4 x 4 row: the octree
traversal's cell counts depend on the tile, so a 4 x 4 record coarsened to 8 x 8 is not
quite the 8 x 8 frame); larger tiles are the 8 x 8 record coarsened.  View ``k`` is the
paper's first view rotated ``3 k`` degrees about y (Fig. 7's sequence).

Records are files ``<folder>/<case>-<source>-<mode>-v<k>[-nooct][-t<tile>]-<key>.npz``; the key hashes the
case, the options and the record-making source (:func:`source_hash`), so a changed renderer
re-renders instead of reusing stale counts.  Each record has a check file beside it
(``<record>.npz.check``: its name, size and SHA-256); a record whose check does not agree
(damaged, replaced, or written without one) is rendered again.  The folder is
``$VOLREN_RECORDS``, else ``~/.cache/volren/records``.  Writes are atomic (``record.save``).
``Records.spec`` gives a frame as a Dask job carries it (its path; the worker loads it with
:func:`load_record`): the workers of ``bench/report.py --scheduler`` must see the folder at
the same path.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import astuple, replace
from functools import lru_cache
from pathlib import Path

from .setting import Case, Setting
from .setting import setting as default_setting

RECORDS_ENV = "VOLREN_RECORDS"
MODES = ("nonadaptive", "adaptive")
RECORD_TILE = 8
BASE_VIEW = (90.0, -36.0)  # the C reference's view (docs/c-reference.md, "The view")


def records_dir() -> Path:
    env = os.environ.get(RECORDS_ENV)
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or "~/.cache"
    return Path(base).expanduser() / "volren" / "records"


# The record-making source: every module of volren but its command line, this package's
# record makers (this module and the settings whose cases it renders), and the modules of
# dashsim that volren imports, followed import by import (the record contract: schema, work,
# accesses, files, errors, and what they import).  Not followed: this package's own imports
# of dashsim (they read records and ship them to Dask workers, they make none), and
# dashsim's package __init__ where volren imports a submodule of it (``from dashsim import
# files``, ``from dashsim.schema import ...``): it re-exports the simulator, which makes no
# record.
RECORD_SEEDS = ("repro/records.py", "repro/setting.py")
RECORD_PACKAGES = ("volren", "dashsim", "repro")


def _module_file(root: Path, parts: list[str]) -> Path | None:
    """The file of module ``parts`` in the tree (``a/b.py`` or ``a/b/__init__.py``), if any."""
    if not parts or parts[0] not in RECORD_PACKAGES:
        return None
    module = root.joinpath(*parts).with_suffix(".py")
    if module.is_file():
        return module
    init = root.joinpath(*parts, "__init__.py")
    return init if init.is_file() else None


def _imported_modules(path: Path, root: Path) -> set[Path]:
    """The files of this tree's packages that ``path`` imports (anywhere in the module)."""
    import ast

    package = list(path.relative_to(root).parent.parts)
    found: set[Path | None] = set()
    for node in ast.walk(ast.parse(path.read_bytes(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(_module_file(root, a.name.split(".")) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module.split(".") if node.module else []
            if node.level:
                base = package[: len(package) - node.level + 1] + base
            for a in node.names:  # a submodule imported by name, else a name the module defines
                found.add(_module_file(root, [*base, a.name]) or _module_file(root, base))
    return {f for f in found if f is not None}


def record_sources(root: str | os.PathLike | None = None) -> list[Path]:
    """The files whose content :func:`source_hash` covers, under the tree ``root`` (this
    checkout by default; see the comment above :data:`RECORD_SEEDS`), sorted by their path
    under ``root``."""
    root = Path(__file__).resolve().parents[1] if root is None else Path(root).resolve()
    todo = [p for p in (root / "volren").rglob("*.py") if p.relative_to(root / "volren").parts[0] != "cli"]
    todo += [root / s for s in RECORD_SEEDS]
    seen: set[Path] = set()
    while todo:
        p = todo.pop()
        if p in seen or not p.is_file():
            continue
        seen.add(p)
        top = p.relative_to(root).parts[0]
        todo += [
            q for q in _imported_modules(p, root) if not (top == "repro" and q.relative_to(root).parts[0] == "dashsim")
        ]
    return sorted(
        (p for p in seen if p.relative_to(root).parts[:2] != ("volren", "cli")),
        key=lambda q: q.relative_to(root).as_posix(),
    )


@lru_cache(maxsize=4)
def source_hash(root: str | os.PathLike | None = None) -> str:
    """A hash of the source that makes the records (:func:`record_sources`, each file's
    path and bytes): any change to it re-renders."""
    root = Path(__file__).resolve().parents[1] if root is None else Path(root).resolve()
    h = hashlib.sha256()
    for p in record_sources(root):
        h.update(p.relative_to(root).as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


def _check_path(path: Path) -> Path:
    return path.with_name(path.name + ".check")


def _file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 22), b""):
            h.update(chunk)
    return h.hexdigest()


def _seal(path: Path) -> None:
    """Write the record's check file: the name it was made for, its size and SHA-256."""
    from volren.atomic import write_bytes

    check = {"record": path.name, "bytes": path.stat().st_size, "sha256": _file_digest(path)}
    write_bytes(_check_path(path), [json.dumps(check).encode("utf-8")])


def _sealed(path: Path) -> bool:
    """Whether ``path`` is the whole record made for its name (its check file agrees)."""
    try:
        check = json.loads(_check_path(path).read_text())
        return (
            isinstance(check, dict)
            and check.get("record") == path.name
            and check.get("bytes") == path.stat().st_size
            and check.get("sha256") == _file_digest(path)
        )
    except (OSError, ValueError):
        return False


def view_angles(k: int) -> tuple[float, float]:
    """View ``k`` of the rotation: the base view turned ``3 k`` degrees about y."""
    return BASE_VIEW[0], BASE_VIEW[1] + 3.0 * k


@lru_cache(maxsize=8)
def scene_of(case: Case):
    """The prepared :class:`volren.scene.Scene` of a case (cached)."""
    from volren import prepare
    from volren.volume import Volume, dataset, resample

    vol = dataset(case.source)
    if case.shape is not None:
        vol = Volume(resample(vol, case.shape).data, spacing=(1.0, 1.0, 1.0), name=case.name, kind=vol.kind)
    if case.unit_spacing:
        vol = Volume(vol.data, spacing=(1.0, 1.0, 1.0), name=vol.name, kind=vol.kind)
    return prepare(vol, c_reference=case.c_reference)


def camera_of(case: Case, view: int = 0):
    from volren.camera import orthographic

    return orthographic(scene_of(case).shape, *view_angles(view), size=case.size)


def adaptive_options(case: Case, threshold: float = 16.0, wmax: int = 4):
    """The paper's adaptive rule (difference > 16), the C reference's (>= 16) in its mode."""
    from volren.adaptive import AdaptiveOptions
    from volren.rules import rules_for

    return AdaptiveOptions(wmax=wmax, threshold=threshold, compare=rules_for(case.c_reference).compare)


def load_record(path, mode: str, name: str):
    """A record as dashsim's work object under ``name``: an :class:`dashsim.AdaptiveWork`
    (adaptive; its own rule) or a :class:`dashsim.FrameWork`."""
    import dashsim

    if mode == "adaptive":
        return dashsim.AdaptiveWork.load(path, name=name)
    return replace(dashsim.FrameWork.load(path), name=name)


class Records:
    """The work records of one :class:`Setting`, rendered on first use (see the module doc)."""

    def __init__(self, setting: Setting | None = None, folder: str | os.PathLike | None = None, progress: bool = True):
        self.setting = default_setting() if setting is None else setting
        self.folder = Path(folder) if folder is not None else records_dir()
        self.progress = progress
        self._loaded: dict = {}
        self._specs: dict = {}

    def case(self, name: str | Case) -> Case:
        return name if isinstance(name, Case) else self.setting.case(name)

    def path(self, case, mode: str, view: int = 0, octree: bool = True, tile: int = RECORD_TILE) -> Path:
        case = self.case(case)
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        key = hashlib.sha256(repr((astuple(case), mode, view, octree, tile, source_hash())).encode())
        oct_ = "" if octree else "-nooct"
        t = "" if tile == RECORD_TILE else f"-t{tile}"
        return self.folder / f"{case.name}-{case.source}-{mode}-v{view}{oct_}{t}-{key.hexdigest()[:10]}.npz"

    def render(self, case, mode: str, view: int = 0, octree: bool = True, tile: int = RECORD_TILE) -> Path:
        """Render the frame and write its record (with access traces); returns the path."""
        from volren import RenderOptions, access_trace, render, render_adaptive

        case = self.case(case)
        path = self.path(case, mode, view, octree, tile)
        scene, cam = scene_of(case), camera_of(case, view)
        opts = RenderOptions(tile=tile, octree=octree)
        if mode == "adaptive":
            frame = render_adaptive(scene, cam, opts, adaptive_options(case))
        else:
            frame = render(scene, cam, opts)
        self.folder.mkdir(parents=True, exist_ok=True)
        access_trace.save_work(path, frame, scene, cam, opts, accesses=True)
        _seal(path)
        return path

    def ready(self, case, mode: str, view: int = 0, octree: bool = True, tile: int = RECORD_TILE) -> Path:
        """The frame's record on disk: rendered first if missing, damaged, replaced or unchecked."""
        case = self.case(case)
        path = self.path(case, mode, view, octree, tile)
        if not (path.is_file() and _sealed(path)):
            if self.progress:
                print(
                    f"rendering {case.label} {mode} view {view}{'' if octree else ' (octree off)'} "
                    f"tile {tile} with access traces -> {path}",
                    flush=True,
                )
            self.render(case, mode, view, octree, tile)
        return path

    def name(self, case, mode: str, view: int = 0, octree: bool = True, tile: int = RECORD_TILE) -> str:
        """The frame's name in dashsim's results (``head-adaptive-v3``, ...)."""
        return (
            f"{self.case(case).name}-{mode}"
            + ("" if view == 0 else f"-v{view}")
            + ("" if octree else "-nooct")
            + ("" if tile == RECORD_TILE else f"-t{tile}")
        )

    def work(self, case, mode: str, view: int = 0, octree: bool = True, tile: int = RECORD_TILE):
        """The dashsim work object of a frame (loaded once per Records)."""
        case = self.case(case)
        key = (case, mode, view, octree, tile)
        if key not in self._loaded:
            path = self.ready(case, mode, view, octree, tile)
            self._loaded[key] = load_record(path, mode, self.name(case, mode, view, octree, tile))
        return self._loaded[key]

    def spec(self, case, mode: str, view: int = 0, octree: bool = True, tile: int = RECORD_TILE):
        """The frame as a Dask job carries it (:class:`dashsim.cluster.Load`): its record's
        absolute path (rendered here first if need be), which the worker loads itself."""
        from dashsim.cluster import Load

        case = self.case(case)
        key = (case, mode, view, octree, tile)
        if key not in self._specs:  # checked once (its check file hashes the whole record)
            path = self.ready(case, mode, view, octree, tile).resolve()
            self._specs[key] = Load(load_record, (str(path), mode, self.name(case, mode, view, octree, tile)))
        return self._specs[key]

    def forget(self) -> None:
        """Drop loaded records (they hold the access traces: hundreds of MB for the head)."""
        self._loaded.clear()

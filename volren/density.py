"""Electron-density maps from atomic models: PDB records -> atoms -> a Gaussian sum on a grid.

Pure NumPy (never imports jax).  :func:`density_from_pdb` gives a uint8 volume of kind
``"density"``; :func:`pdb_grid` gives its grid in angstroms.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .errors import VolumeError, VolumeFormatError, positive_int_env
from .voxels import Volume

__all__ = [
    "DEFAULT_SIGMA",
    "METHODS",
    "read_pdb_atoms",
    "read_structure_atoms",
    "pdb_grid",
    "density_from_atoms",
    "density_from_pdb",
    "density_from_structure",
    "gemmi_density",
]

METHODS = ("gaussian", "gemmi")
"""How a map is computed from atoms: ``"gaussian"`` (the default, :func:`density_from_atoms`:
one Gaussian of peak Z and width sigma per atom) or ``"gemmi"`` (:func:`gemmi_density`:
gemmi's X-ray electron density from the atoms' scattering factors and B-factors)."""

# Atomic numbers of the elements that occur in macromolecular models (and a few more).
_Z = {
    "H": 1,
    "D": 1,
    "HE": 2,
    "LI": 3,
    "BE": 4,
    "B": 5,
    "C": 6,
    "N": 7,
    "O": 8,
    "F": 9,
    "NE": 10,
    "NA": 11,
    "MG": 12,
    "AL": 13,
    "SI": 14,
    "P": 15,
    "S": 16,
    "CL": 17,
    "AR": 18,
    "K": 19,
    "CA": 20,
    "SC": 21,
    "TI": 22,
    "V": 23,
    "CR": 24,
    "MN": 25,
    "FE": 26,
    "CO": 27,
    "NI": 28,
    "CU": 29,
    "ZN": 30,
    "GA": 31,
    "GE": 32,
    "AS": 33,
    "SE": 34,
    "BR": 35,
    "KR": 36,
    "RB": 37,
    "SR": 38,
    "MO": 42,
    "RU": 44,
    "RH": 45,
    "PD": 46,
    "AG": 47,
    "CD": 48,
    "SN": 50,
    "I": 53,
    "XE": 54,
    "CS": 55,
    "BA": 56,
    "GD": 64,
    "W": 74,
    "OS": 76,
    "IR": 77,
    "PT": 78,
    "AU": 79,
    "HG": 80,
    "PB": 82,
    "U": 92,
}
_WATER = {"HOH", "WAT", "DOD", "H2O", "TIP", "TIP3", "SOL"}

DEFAULT_SIGMA = 1.0
"""Default Gaussian width (angstroms) of one atom in :func:`density_from_pdb`.  At 1 A
two bonded atoms (1.2-1.5 A apart) merge into one connected density, while atoms more
than ~3.5 A apart stay separate, so isovalue contours give the blobby molecular
surfaces of the paper's density maps; the map's maximum falls on the heaviest atoms
(on 1ubi, within one voxel of the sulfur of Met 1).  Wider Gaussians (1.6 A) blur
side chains together and move the maximum between atoms."""


# Bounds on one map's work, checked before the grid is allocated or any atom is splatted
# (the environment variables lift them).  The grid: float64 cells while it is summed (the
# default 300 x 300 x 91 is 8.2 million, 66 MB).  The splat: grid cells added over all atoms
# (each atom's +-3 sigma box; 1ubi's 660 atoms 21 million).  The grid is fitted to the atoms'
# box, so atoms packed into a tiny box each cover most of the grid: 1,000 atoms within 1 A
# were 5 billion cell updates (22 s) and are refused; a real protein's atoms overlap a cell
# some tens at a time (sigma 1 A), far below the bound.
MAX_GRID_CELLS = 1 << 27  # 1 GiB of float64
MAX_SPLAT_CELLS = 1 << 30  # about 4 s


def _limit(env: str, default: int) -> int:
    return positive_int_env(env, default, VolumeError)


def max_grid_cells() -> int:
    """The bound on a map's grid cells: :data:`MAX_GRID_CELLS` or $VOLREN_MAX_GRID_CELLS."""
    return _limit("VOLREN_MAX_GRID_CELLS", MAX_GRID_CELLS)


def max_splat_cells() -> int:
    """The bound on grid cells splatted over all atoms: :data:`MAX_SPLAT_CELLS` or
    $VOLREN_MAX_SPLAT_CELLS."""
    return _limit("VOLREN_MAX_SPLAT_CELLS", MAX_SPLAT_CELLS)


def _element(line: str, lineno: int, path: Path) -> int:
    """Atomic number of one ATOM/HETATM record."""
    el = "".join(ch for ch in line[76:78] if ch.isalpha()).upper()
    if not el:
        # Fallback on the atom name (columns 13-16).  The format right-justifies the
        # element in columns 13-14 (" CA " is an alpha carbon, "CA  " calcium), but many
        # writers left-justify protein atom names, so a two-letter element is trusted
        # only on HETATM records (ions, ligands); otherwise the first letter is used.
        name = line[12:16]
        two = name[:2].upper()
        if line.startswith("HETATM") and two.isalpha() and two in _Z:
            el = two
        else:
            el = "".join(ch for ch in name if ch.isalpha()).upper()[:1]
    if el not in _Z:
        raise VolumeFormatError(f"{path}:{lineno}: unknown element {el!r} in record {line.rstrip()!r}")
    return _Z[el]


def read_pdb_atoms(path: str | os.PathLike, *, include_water: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Parse ATOM/HETATM records of a PDB file.

    Returns ``(xyz, Z)``: ``xyz`` float64 ``(n_atoms, 3)`` in angstroms (columns 31-38,
    39-46, 47-54), ``Z`` int64 ``(n_atoms,)`` atomic numbers from the element field
    (columns 77-78, else guessed from the atom name).  Only the first MODEL and the
    first alternate location of each atom are kept; waters (HOH, WAT, ...) are skipped
    unless ``include_water``.  A file without atoms raises :class:`VolumeFormatError`.
    """
    path = Path(path)
    xyz: list[tuple[float, float, float]] = []
    zs: list[int] = []
    first_alt = None
    with open(path, encoding="ascii", errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            rec = line[:6]
            if rec.startswith("ENDMDL"):
                break  # first model only
            if rec not in ("ATOM  ", "HETATM"):
                continue
            if not include_water and line[17:21].strip().upper() in _WATER:
                continue
            alt = line[16:17]
            if alt.strip():
                if first_alt is None:
                    first_alt = alt
                if alt != first_alt:
                    continue
            try:
                p = (float(line[30:38]), float(line[38:46]), float(line[46:54]))
            except ValueError as exc:
                raise VolumeFormatError(
                    f"{path}:{lineno}: bad coordinates in columns 31-54 of {line.rstrip()!r}"
                ) from exc
            if not all(np.isfinite(p)):
                raise VolumeFormatError(f"{path}:{lineno}: non-finite coordinates {p}")
            xyz.append(p)
            zs.append(_element(line, lineno, path))
    if not xyz:
        raise VolumeFormatError(
            f"{path}: no atoms: no ATOM/HETATM records" + ("" if include_water else " (waters skipped)")
        )
    return np.array(xyz, dtype=np.float64), np.array(zs, dtype=np.int64)


def pdb_grid(xyz: np.ndarray, shape: Sequence[int], margin: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """The grid :func:`density_from_pdb` uses: ``(origin, step)``, each float64 ``(3,)``
    in angstroms.  Voxel ``i`` along an axis is at ``origin + i * step``; voxel 0 and
    voxel ``n - 1`` lie ``margin`` outside the atoms' bounding box."""
    xyz = np.asarray(xyz, dtype=np.float64)
    n = np.array(shape, dtype=np.float64)
    if n.shape != (3,) or np.any(n < 3):
        raise VolumeError(f"pdb_grid: shape must be 3 sides >= 3, got {shape}")
    limit = max_grid_cells()
    if float(np.prod(n)) > limit:
        raise VolumeError(
            f"pdb_grid: shape {tuple(int(k) for k in n)} has {np.prod(n):.4g} cells, above the limit "
            f"of {limit} (set VOLREN_MAX_GRID_CELLS to lift it)"
        )
    lo = xyz.min(axis=0) - margin
    hi = xyz.max(axis=0) + margin
    step = (hi - lo) / (n - 1)
    if np.any(step <= 0):
        raise VolumeError(f"pdb_grid: zero extent along some axis (bounding box {lo}..{hi}); use margin > 0")
    return lo, step


def density_from_pdb(
    path: str | os.PathLike,
    shape: Sequence[int] = (300, 300, 91),
    sigma: float | None = None,
    margin: float = 3.0,
    *,
    include_water: bool = False,
    method: str = "gaussian",
) -> Volume:
    """An electron-density map of a PDB model, as a uint8 :class:`Volume` of kind "density".

    rho(p) = sum over atoms of Z * exp(-|p - p_atom|^2 / (2 sigma^2)): one isotropic
    Gaussian per atom with peak height its atomic number Z and width ``sigma``
    angstroms (default :data:`DEFAULT_SIGMA` = 1.0 A), evaluated only within +-3 sigma
    of the atom (the Gaussian is below 1.1% of its peak beyond) as a separable outer
    product on the atom's local box.  The grid has the requested ``shape`` and spans
    the atoms' bounding box plus ``margin`` angstroms on every side (:func:`pdb_grid`),
    so its step differs per axis; ``spacing`` holds that step *relative* to the
    smallest one (min spacing = 1).  The map is scaled so its maximum is 255 and
    rounded to uint8.

    ``method="gemmi"`` computes gemmi's density on the same grid instead
    (:func:`density_from_structure`, :func:`gemmi_density`).
    """
    path = Path(path)
    if _method(method) == "gemmi":
        return density_from_structure(path, shape, sigma, margin, include_water=include_water, method=method)
    xyz, zs = read_pdb_atoms(path, include_water=include_water)
    return density_from_atoms(xyz, zs, shape, sigma, margin, name=path.stem)


def _method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"density method must be one of {', '.join(METHODS)}, got {method!r}")
    return method


def _read_structure(path: Path, include_water: bool):
    """A gemmi Structure of ``path`` with waters (unless ``include_water``) and all but
    the first alternate location removed."""
    from .formats import require

    gemmi = require("gemmi", "reading mmCIF structures")
    try:
        st = gemmi.read_structure(str(path))
    except (RuntimeError, ValueError) as exc:
        raise VolumeFormatError(f"{path}: not a readable structure: {exc}") from exc
    if not include_water:
        st.remove_waters()
    st.remove_alternative_conformations()
    if len(st) == 0:
        raise VolumeFormatError(f"{path}: no models")
    return st


def read_structure_atoms(path: str | os.PathLike, *, include_water: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Atoms of a PDB or mmCIF model through gemmi (the ``io`` extra): ``(xyz, Z)`` as
    :func:`read_pdb_atoms` returns them, first model only, the first alternate
    location of each atom, waters skipped unless ``include_water``."""
    path = Path(path)
    return _structure_atoms(_read_structure(path, include_water), path, include_water)


def _structure_atoms(st, path: Path, include_water: bool) -> tuple[np.ndarray, np.ndarray]:
    xyz, zs = [], []
    for chain in st[0]:
        for res in chain:
            for atom in res:
                xyz.append((atom.pos.x, atom.pos.y, atom.pos.z))
                zs.append(atom.element.atomic_number)
    if not xyz:
        raise VolumeFormatError(f"{path}: no atoms" + ("" if include_water else " (waters skipped)"))
    return np.array(xyz, np.float64), np.array(zs, np.int64)


def density_from_structure(
    path: str | os.PathLike,
    shape: Sequence[int] = (300, 300, 91),
    sigma: float | None = None,
    margin: float = 3.0,
    *,
    include_water: bool = False,
    method: str = "gaussian",
) -> Volume:
    """:func:`density_from_pdb` for any structure file gemmi reads (mmCIF, PDB): the same
    Gaussian sum on the same grid (``method="gaussian"``, the default), or
    (``method="gemmi"``) gemmi's electron density (:func:`gemmi_density`) on that grid,
    ``sigma`` then being the width of an extra Gaussian blur (default
    :data:`DEFAULT_SIGMA`; 0 for none), scaled to uint8 the same way (maximum -> 255)."""
    path = Path(path)
    name = path.stem.split(".")[0]
    method = _method(method)  # before reading: a bad method is an options error, not a file's
    st = _read_structure(path, include_water)
    xyz, zs = _structure_atoms(st, path, include_water)
    if method == "gaussian":
        return density_from_atoms(xyz, zs, shape, sigma, margin, name=name)
    shape = tuple(int(n) for n in shape)
    origin, step = pdb_grid(xyz, shape, margin)
    rho = gemmi_density(st, origin, step, shape, DEFAULT_SIGMA if sigma is None else sigma)
    return _to_volume(rho, step, name)


def gemmi_density(
    st, origin, step, shape, sigma: float = DEFAULT_SIGMA, *, cutoff: float = 1e-5, check: bool = True
) -> np.ndarray:
    """gemmi's X-ray electron density (``gemmi.DensityCalculatorX``, electrons per cubic
    angstrom) of the first model of gemmi Structure ``st``, at the points ``origin + i *
    step`` (angstroms, per axis), ``i`` in ``shape``: a float32 array of that shape.

    Each atom is its IT92 X-ray form factor (four Gaussians + constant) smeared by its
    isotropic B-factor (or anisotropic ADPs) plus ``blur`` = 8 pi^2 ``sigma``^2 (an extra
    Gaussian of width ``sigma`` angstroms, 0 for none), times its occupancy, summed out
    to where it falls below ``cutoff``.  The model is moved alone into a P1 box
    (symmetry mates and the file's cell are dropped) whose grid points are exactly
    ours: the atoms are shifted by ``-origin``, the cell is ``N * step`` with ``N`` =
    ``shape`` plus enough points that no periodic image reaches ``shape``'s points, and
    the first ``shape`` points are returned (no interpolation).  ``st`` is not changed.

    With ``sigma = 0``, atoms whose B-factor is 0 (1ubi has some) are near-delta
    functions: gemmi then gives a huge peak at whichever grid point falls nearest and
    can give NaN at some points; non-finite values raise ValueError unless ``check`` is
    False.
    """
    from .formats import require

    gemmi = require("gemmi", "gemmi's density calculator")
    sigma = float(sigma)
    if not sigma >= 0:
        raise ValueError(f"gemmi density: sigma must be >= 0, got {sigma}")
    origin = np.asarray(origin, np.float64)
    step = np.asarray(step, np.float64)
    shape = np.array([int(n) for n in shape])
    st = st.clone()
    del st[1:]  # the first model only
    shift = gemmi.Position(*(-origin))
    atoms = [a for ch in st[0] for res in ch for a in res]
    for a in atoms:
        a.pos = a.pos + shift
    dc = gemmi.DensityCalculatorX()
    dc.blur = 8.0 * np.pi**2 * sigma**2
    dc.cutoff = cutoff
    # How far any atom's density reaches; the box must be at least (atoms' extent +
    # reach) wide on each axis for periodic images to stay clear of our points.
    reach = max((dc.estimate_radius(a) for a in atoms), default=0.0)
    xyz = np.array([(a.pos.x, a.pos.y, a.pos.z) for a in atoms]).reshape(-1, 3)
    top = xyz.max(axis=0) if len(xyz) else np.zeros(3)
    bottom = xyz.min(axis=0) if len(xyz) else np.zeros(3)
    need = np.maximum(top + reach, (shape - 1) * step) - np.minimum(bottom - reach, 0.0)
    n = np.maximum(shape, np.ceil(need / step).astype(np.int64) + 2)
    st.cell = gemmi.UnitCell(*(n * step), 90.0, 90.0, 90.0)
    st.spacegroup_hm = "P 1"
    st.setup_cell_images()
    dc.grid.set_unit_cell(st.cell)
    dc.grid.spacegroup = gemmi.SpaceGroup("P 1")
    dc.grid.set_size(*(int(k) for k in n))
    dc.put_model_density_on_grid(st[0])
    rho = np.array(dc.grid, copy=True)[: shape[0], : shape[1], : shape[2]]
    if check and not np.all(np.isfinite(rho)):
        raise ValueError(
            f"gemmi density: {np.count_nonzero(~np.isfinite(rho))} non-finite values "
            f"(atoms with B = 0 and sigma = 0?); use sigma > 0"
        )
    return np.ascontiguousarray(rho)


def _to_volume(rho: np.ndarray, step: np.ndarray, name: str) -> Volume:
    """``rho`` scaled so its maximum is 255, rounded to uint8; spacing = ``step`` relative
    to its smallest."""
    peak = float(rho.max())
    if not peak > 0:
        raise ValueError("density map: no positive density on the grid")
    data = np.clip(np.rint(rho * (255.0 / peak)), 0, 255).astype(np.uint8)
    sx, sy, sz = (float(s) for s in step / step.min())
    return Volume(data, spacing=(sx, sy, sz), name=name, kind="density")


def density_from_atoms(
    xyz, zs, shape=(300, 300, 91), sigma: float | None = None, margin: float = 3.0, *, name: str = ""
) -> Volume:
    """The Gaussian sum of :func:`density_from_pdb` for atoms ``xyz`` (angstroms, (n, 3))
    of atomic numbers ``zs`` (n,)."""
    sigma = DEFAULT_SIGMA if sigma is None else float(sigma)
    if not sigma > 0:
        raise VolumeError(f"density_from_pdb: sigma must be positive, got {sigma}")
    shape = tuple(int(n) for n in shape)
    xyz = np.asarray(xyz, np.float64)
    zs = np.asarray(zs)
    origin, step = pdb_grid(xyz, shape, margin)
    reach = 3.0 * sigma
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    # Index window of each atom per axis, for all atoms at once.
    lo = np.clip(np.ceil((xyz - reach - origin) / step), 0, np.array(shape) - 1).astype(np.int64)
    hi = np.clip(np.floor((xyz + reach - origin) / step), 0, np.array(shape) - 1).astype(np.int64) + 1
    _check_splat(lo, hi, xyz, shape, sigma, margin)
    rho = np.zeros(shape, np.float64)
    coords = [origin[a] + step[a] * np.arange(shape[a]) for a in range(3)]
    for p, z, l, h in zip(xyz, zs, lo, hi):  # noqa: E741 - l, h: each atom's lo and hi box corners
        gx = np.exp(-((coords[0][l[0] : h[0]] - p[0]) ** 2) * inv2s2) * float(z)
        gy = np.exp(-((coords[1][l[1] : h[1]] - p[1]) ** 2) * inv2s2)
        gz = np.exp(-((coords[2][l[2] : h[2]] - p[2]) ** 2) * inv2s2)
        rho[l[0] : h[0], l[1] : h[1], l[2] : h[2]] += gx[:, None, None] * gy[None, :, None] * gz[None, None, :]
    return _to_volume(rho, step, name)


def _check_splat(lo: np.ndarray, hi: np.ndarray, xyz: np.ndarray, shape, sigma: float, margin: float) -> None:
    """VolumeError when the atoms' windows ``[lo, hi)`` (n, 3) cover more grid cells in all
    than :func:`max_splat_cells`: the splat's cost, known before any of it is done."""
    cells = float(np.prod(np.maximum(hi - lo, 0), axis=1, dtype=np.float64).sum())
    limit = max_splat_cells()
    if cells > limit:
        box = np.ptp(xyz, axis=0) + 2 * margin
        raise VolumeError(
            f"density_from_pdb: {len(xyz)} atoms in a box of {' x '.join(f'{b:.3g}' for b in box)} A "
            f"cover {cells:.3g} cells of the {' x '.join(map(str, shape))} grid (sigma {sigma:g} A), "
            f"above the limit of {limit} (set VOLREN_MAX_SPLAT_CELLS to lift it); a larger margin, "
            f"a smaller shape or sigma shrinks each atom's footprint"
        )

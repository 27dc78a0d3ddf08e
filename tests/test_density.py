"""volren.density's gemmi method: gemmi's electron density on our grid, the molecule alone."""

from __future__ import annotations

import numpy as np
import pytest

from volren.density import density_from_pdb, density_from_structure, gemmi_density, pdb_grid

gemmi = pytest.importorskip("gemmi")

ATOMS = (("S", (0.0, 0.0, 0.0), 10.0), ("O", (5.0, 1.5, 2.0), 20.0))  # element, xyz (A), B (A^2)
SHAPE = (40, 30, 20)


def _two_atoms(tmp_path, suffix=".pdb"):
    """Two atoms in a small P 21 21 21 cell (whose symmetry mates would fall inside the
    map's box if they were generated), written by gemmi."""
    st = gemmi.Structure()
    st.cell = gemmi.UnitCell(7.0, 8.0, 9.0, 90, 90, 90)
    st.spacegroup_hm = "P 21 21 21"
    model = gemmi.Model("1")
    chain = gemmi.Chain("A")
    for i, (el, xyz, b) in enumerate(ATOMS, 1):
        res = gemmi.Residue()
        res.name = "MET" if el == "S" else "GLY"
        res.seqid = gemmi.SeqId(i, " ")
        a = gemmi.Atom()
        a.name = "SD" if el == "S" else "O"
        a.element = gemmi.Element(el)
        a.pos = gemmi.Position(*xyz)
        a.b_iso = b
        a.occ = 1.0
        res.add_atom(a)
        chain.add_residue(res)
    model.add_chain(chain)
    st.add_model(model)
    st.setup_entities()
    path = tmp_path / f"two{suffix}"
    if suffix == ".pdb":
        st.write_pdb(str(path))
    else:
        st.make_mmcif_document().write_file(str(path))
    return path


def _expected(sigma: float, origin, step):
    """The two atoms' IT92 densities (B + 8 pi^2 sigma^2) summed at our grid points."""
    pts = [origin[a] + step[a] * np.arange(SHAPE[a]) for a in range(3)]
    x, y, z = np.meshgrid(*pts, indexing="ij")
    rho = np.zeros(SHAPE)
    blur = 8 * np.pi**2 * sigma**2
    for el, p, b in ATOMS:
        r2 = (x - p[0]) ** 2 + (y - p[1]) ** 2 + (z - p[2]) ** 2
        coef = gemmi.Element(el).it92
        rho += np.vectorize(lambda v, coef=coef, b=b: coef.calculate_density_iso(v, b + blur))(r2)
    return rho


@pytest.mark.parametrize("sigma", [0.0, 1.0])
def test_gemmi_density_is_the_atoms_alone_on_our_grid(tmp_path, sigma):
    path = _two_atoms(tmp_path)
    st = gemmi.read_structure(str(path))
    xyz = np.array([p for _, p, _ in ATOMS])
    origin, step = pdb_grid(xyz, SHAPE, 3.0)
    rho = gemmi_density(st, origin, step, SHAPE, sigma)
    assert rho.shape == SHAPE and rho.dtype == np.float32
    # value for value the two atoms' own densities: no symmetry mate, no periodic image,
    # the same points (no interpolation)
    want = _expected(sigma, origin, step)
    np.testing.assert_allclose(rho, want, rtol=2e-4, atol=2e-4 * want.max())
    assert str(st.spacegroup_hm) == "P 21 21 21"  # the caller's structure is not changed


def test_gemmi_method_maxima_at_the_atoms_shape_and_spacing(tmp_path):
    path = _two_atoms(tmp_path)
    v = density_from_pdb(path, shape=SHAPE, method="gemmi")
    g = density_from_pdb(path, shape=SHAPE)  # the default Gaussian sum, same grid
    assert v.shape == SHAPE and v.data.dtype == np.uint8 and v.kind == "density"
    assert v.spacing == g.spacing
    assert v.data.max() == 255
    xyz = np.array([p for _, p, _ in ATOMS])
    origin, step = pdb_grid(xyz, SHAPE, 3.0)
    # the global maximum at the grid point nearest the sulfur, and a local maximum at the oxygen
    for k, (_, p, _) in enumerate(ATOMS):
        near = tuple(np.rint((np.array(p) - origin) / step).astype(int))
        box = v.data[tuple(slice(max(i - 2, 0), i + 3) for i in near)]
        assert v.data[near] == box.max(), (k, near)
        if k == 0:
            assert v.data[near] == 255
    # mmCIF reads the same
    w = density_from_structure(_two_atoms(tmp_path, ".cif"), shape=SHAPE, method="gemmi")
    np.testing.assert_array_equal(w.data, v.data)


def test_unknown_method():
    with pytest.raises(ValueError, match="gaussian, gemmi"):
        density_from_structure("nothing.pdb", method="fft")

"""Readers through the format libraries (volren[io]): each writes a small file with the
format's own library and reads it back.  The orientation phantom (1 cube on +x, 2 on +y,
3 on +z) on a grid whose sides all differ shows any flipped or swapped axis, and the
spacing is chosen anisotropic so a lost or permuted spacing shows too."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from volren import formats
from volren.phantoms import phantom_orientation
from volren.volume import Volume, VolumeFormatError, load

SHAPE = (24, 26, 30)
SPACING = (0.5, 0.75, 2.0)


@pytest.fixture(scope="module")
def phantom() -> Volume:
    return phantom_orientation(SHAPE)


def _same(vol: Volume, ref: Volume, spacing=SPACING):
    assert vol.shape == ref.shape
    np.testing.assert_array_equal(vol.data, ref.data)
    np.testing.assert_allclose(vol.spacing, spacing, rtol=1e-6)


def test_npy_order(tmp_path, phantom):
    np.save(tmp_path / "xyz.npy", phantom.data)
    np.save(tmp_path / "zyx.npy", phantom.data.transpose(2, 1, 0))
    _same(load(tmp_path / "xyz.npy"), phantom, (1, 1, 1))
    _same(load(tmp_path / "zyx.npy", order="zyx"), phantom, (1, 1, 1))
    with pytest.raises(ValueError, match="order must be"):
        load(tmp_path / "xyz.npy", order="yxz")


def test_nifti(tmp_path, phantom):
    nib = pytest.importorskip("nibabel")
    affine = np.diag([*SPACING, 1.0])
    nib.save(nib.Nifti1Image(phantom.data, affine), tmp_path / "ras.nii.gz")
    v = load(tmp_path / "ras.nii.gz")
    _same(v, phantom)
    assert v.name == "ras"
    # The same object stored left-posterior-superior (x and y flipped in the file): read
    # back in RAS, the cubes are where they were.
    lps = np.diag([-SPACING[0], -SPACING[1], SPACING[2], 1.0])
    lps[:3, 3] = [(SHAPE[0] - 1) * SPACING[0], (SHAPE[1] - 1) * SPACING[1], 0]
    nib.save(nib.Nifti1Image(np.ascontiguousarray(phantom.data[::-1, ::-1, :]), lps), tmp_path / "lps.nii")
    _same(load(tmp_path / "lps.nii"), phantom)


def test_nrrd(tmp_path, phantom):
    nrrd = pytest.importorskip("nrrd")
    nrrd.write(str(tmp_path / "p.nrrd"), phantom.data, {"spacings": list(SPACING)}, index_order="F")
    _same(load(tmp_path / "p.nrrd"), phantom)
    hdr = {"space": "right-anterior-superior", "space directions": np.diag(SPACING)}
    nrrd.write(str(tmp_path / "d.nrrd"), phantom.data, hdr, index_order="F")
    _same(load(tmp_path / "d.nrrd"), phantom)


def test_tiff_stack(tmp_path, phantom):
    tifffile = pytest.importorskip("tifffile")
    stack = np.ascontiguousarray(phantom.data.transpose(2, 1, 0))  # (z, y, x): one page a slice
    tifffile.imwrite(
        tmp_path / "p.tif",
        stack,
        imagej=True,
        resolution=(1 / SPACING[0], 1 / SPACING[1]),
        metadata={"spacing": SPACING[2], "axes": "ZYX"},
    )
    _same(load(tmp_path / "p.tif"), phantom)


def test_zarr(tmp_path, phantom):
    zarr = pytest.importorskip("zarr")
    z = zarr.create_array(store=str(tmp_path / "p.zarr"), shape=SHAPE[::-1], dtype="uint8", chunks=(8, 8, 8))
    z[...] = phantom.data.transpose(2, 1, 0)
    z.attrs["spacing"] = list(SPACING[::-1])  # in the array's (z, y, x) order
    _same(load(tmp_path / "p.zarr"), phantom)


def test_mrc(tmp_path, phantom):
    gemmi = pytest.importorskip("gemmi")
    m = gemmi.Ccp4Map()
    m.grid = gemmi.FloatGrid(
        phantom.data.astype(np.float32), gemmi.UnitCell(*(n * s for n, s in zip(SHAPE, SPACING)), 90, 90, 90)
    )
    m.update_ccp4_header()
    m.write_ccp4_map(str(tmp_path / "p.mrc"))
    v = load(tmp_path / "p.mrc")
    assert v.kind == "density" and v.data.dtype == np.float32
    np.testing.assert_array_equal(v.data, phantom.data.astype(np.float32))
    np.testing.assert_allclose(v.spacing, SPACING, rtol=1e-6)


def test_mmcif_matches_pdb(tmp_path):
    gemmi = pytest.importorskip("gemmi")
    from volren.density import density_from_pdb

    pdb = tmp_path / "tiny.pdb"
    pdb.write_text(
        "ATOM      1  N   GLY A   1       0.000   0.000   0.000  1.00  0.00           N\n"
        "ATOM      2  CA  GLY A   1       1.460   0.000   0.000  1.00  0.00           C\n"
        "ATOM      3  C   GLY A   1       2.000   1.420   0.000  1.00  0.00           C\n"
        "ATOM      4  O   GLY A   1       1.250   2.400   0.500  1.00  0.00           O\n"
        "HETATM    5  O   HOH A   2       5.000   5.000   5.000  1.00  0.00           O\n"
        "END\n"
    )
    st = gemmi.read_structure(str(pdb))
    st.setup_entities()
    st.make_mmcif_document().write_file(str(tmp_path / "tiny.cif"))
    a = density_from_pdb(pdb, shape=(16, 18, 12))
    b = load(tmp_path / "tiny.cif", shape=(16, 18, 12))
    np.testing.assert_array_equal(a.data, b.data)
    assert a.spacing == b.spacing and b.kind == "density"


def _write_dicom_series(folder, data_xyz, spacing, slope=1.0, intercept=-1024.0):
    pytest.importorskip("pydicom")
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    folder.mkdir()
    series = generate_uid()
    nz = data_xyz.shape[2]
    for k in reversed(range(nz)):  # written in reverse: the reader sorts by position
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.2"
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = Dataset()
        ds.file_meta = meta
        ds.SOPClassUID = meta.MediaStorageSOPClassUID
        ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
        ds.SeriesInstanceUID = series
        ds.Modality = "CT"
        ds.Rows, ds.Columns = data_xyz.shape[1], data_xyz.shape[0]
        ds.PixelSpacing = [spacing[1], spacing[0]]  # row spacing (y), column spacing (x)
        ds.ImageOrientationPatient = [1, 0, 0, 0, 1, 0]
        ds.ImagePositionPatient = [0.0, 0.0, k * spacing[2]]
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
        ds.RescaleSlope, ds.RescaleIntercept = slope, intercept
        ds.PixelData = np.ascontiguousarray(data_xyz[:, :, k].T.astype(np.uint16)).tobytes()
        ds.save_as(str(folder / f"slice{k:03d}.dcm"), enforce_file_format=True)


def test_dicom_series(tmp_path, phantom):
    pytest.importorskip("pydicom")
    stored = phantom.data.astype(np.uint16) * 5 + 1000  # cubes 2000, background 1000
    _write_dicom_series(tmp_path / "series", stored, SPACING)
    for target in (tmp_path / "series", tmp_path / "series" / "slice000.dcm"):
        v = load(target)
        assert v.data.dtype == np.int16  # Hounsfield units
        np.testing.assert_array_equal(v.data, stored.astype(np.int32) - 1024)
        np.testing.assert_allclose(v.spacing, SPACING, rtol=1e-6)


def test_missing_library_names_the_extra(tmp_path, monkeypatch):
    (tmp_path / "x.nii").write_bytes(b"\0" * 400)
    monkeypatch.setitem(sys.modules, "nibabel", None)  # import nibabel -> ImportError
    with pytest.raises(formats.MissingDependencyError, match=r"nibabel.*pip install 'volren\[io\]'"):
        load(tmp_path / "x.nii")


@pytest.mark.parametrize("name", ["bad.nii", "bad.nrrd", "bad.tif", "bad.mrc", "bad.cif", "empty-folder"])
def test_bad_files_are_format_errors(tmp_path, name):
    module = {
        "bad.nii": "nibabel",
        "bad.nrrd": "nrrd",
        "bad.tif": "tifffile",
        "bad.mrc": "gemmi",
        "bad.cif": "gemmi",
        "empty-folder": "pydicom",
    }[name]
    pytest.importorskip(module)
    target = tmp_path / name
    if name == "empty-folder":
        target.mkdir()
    else:
        target.write_bytes(b"not a volume file")
    with pytest.raises(VolumeFormatError, match=name):
        load(target)


def test_cli_reads_nifti_and_names_missing_extra(tmp_path, phantom, capsys, monkeypatch):
    nib = pytest.importorskip("nibabel")
    from volren.cli import main

    nib.save(nib.Nifti1Image(phantom.data, np.diag([*SPACING, 1.0])), tmp_path / "p.nii.gz")
    assert main(["info", str(tmp_path / "p.nii.gz"), "--json"]) == 0
    import json

    d = json.loads(capsys.readouterr().out)
    assert d["volume"]["shape"] == list(SHAPE) and d["volume"]["spacing"] == list(SPACING)
    monkeypatch.setitem(sys.modules, "nibabel", None)
    assert main(["info", str(tmp_path / "p.nii.gz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'volren[io]'" in err[0]
    assert main(["info", str(tmp_path / "p.nii.gz"), "--order", "zyx"]) == 2
    assert "--order applies to" in capsys.readouterr().err

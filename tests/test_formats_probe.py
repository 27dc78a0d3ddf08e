"""The second hostile probe of the volume formats (issue 21, item 3): each format read as its
own conventions say, with its library's metadata handling, and every decode failure one
VolumeFormatError line naming the file and the format.  Every file is made here, small,
with the format's own library (a test skips where that library is missing)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from volren import formats
from volren.volume import VolumeFormatError, load

SHAPE = (8, 9, 5)  # (nx, ny, nz): sides that differ, so a swapped axis shows


def _volume(shape=SHAPE, dtype=np.uint8) -> np.ndarray:
    """A volume indexed [x, y, z] whose every voxel is distinct (mod 251)."""
    return (np.arange(np.prod(shape)).reshape(shape) % 251).astype(dtype)


def _one_line_naming(exc: pytest.ExceptionInfo, path, fmt: str) -> None:
    msg = str(exc.value)
    assert "\n" not in msg, msg
    assert str(path) in msg and fmt in msg, msg


def _flip_bytes(path, start: int, stop: int | None = None) -> None:
    """Damage a file in place: every byte of ``[start, stop)`` xor 0x5a."""
    b = bytearray(path.read_bytes())
    stop = len(b) if stop is None else stop
    for i in range(start, stop):
        b[i] ^= 0x5A
    path.write_bytes(bytes(b))


# --------------------------------------------------------------------------- compressed bodies


@pytest.mark.parametrize("encoding", ["gzip", "bzip2"])
def test_nrrd_corrupt_compressed_body(tmp_path, encoding):
    nrrd = pytest.importorskip("nrrd")
    p = tmp_path / f"v-{encoding}.nrrd"
    nrrd.write(str(p), _volume(), {"encoding": encoding}, index_order="F")
    np.testing.assert_array_equal(load(p).data, _volume())  # well formed: reads
    header = p.read_bytes().index(b"\n\n") + 2
    _flip_bytes(p, header + 12, len(p.read_bytes()) - 4)
    with pytest.raises(VolumeFormatError) as exc:
        load(p)
    _one_line_naming(exc, p, "NRRD")


def test_nrrd_truncated_gzip_body(tmp_path):
    nrrd = pytest.importorskip("nrrd")
    p = tmp_path / "t.nrrd"
    nrrd.write(str(p), _volume((40, 40, 30)), {"encoding": "gzip"}, index_order="F")
    p.write_bytes(p.read_bytes()[: -len(p.read_bytes()) // 3])
    with pytest.raises(VolumeFormatError) as exc:
        load(p)
    _one_line_naming(exc, p, "NRRD")


@pytest.mark.parametrize("damage", ["flipped", "truncated", "not-gzip"])
def test_nifti_gz_corrupt_stream(tmp_path, damage):
    nib = pytest.importorskip("nibabel")
    p = tmp_path / "v.nii.gz"
    nib.save(nib.Nifti1Image(_volume((40, 40, 30)), np.eye(4)), p)
    if damage == "flipped":
        _flip_bytes(p, 40, len(p.read_bytes()) - 8)
    elif damage == "truncated":
        p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])
    else:
        p.write_bytes(b"this is not a gzip stream " * 20)
    with pytest.raises(VolumeFormatError) as exc:
        load(p)
    _one_line_naming(exc, p, "NIfTI")


@pytest.mark.parametrize("zarr_format", [2, 3])
@pytest.mark.parametrize("damage", ["flipped", "short"])
def test_zarr_corrupt_chunk(tmp_path, damage, zarr_format):
    zarr = pytest.importorskip("zarr")
    p = tmp_path / "v.zarr"
    z = zarr.create_array(store=str(p), shape=SHAPE[::-1], dtype="uint8", chunks=(2, 9, 8), zarr_format=zarr_format)
    z[...] = _volume().transpose(2, 1, 0)
    chunk = sorted(f for f in p.rglob("*") if f.is_file() and not f.name.startswith(("zarr.json", ".z")))[0]
    if damage == "flipped":
        _flip_bytes(chunk, 4)
    else:
        chunk.write_bytes(b"xx")
    with pytest.raises(VolumeFormatError) as exc:
        load(p)
    _one_line_naming(exc, p, "zarr")


def test_tiff_corrupt_deflate_page(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    p = tmp_path / "z.tif"
    tifffile.imwrite(p, _volume((40, 40, 6)).transpose(2, 1, 0), photometric="minisblack", compression="zlib")
    with tifffile.TiffFile(p) as tf:
        start, n = tf.pages[0].dataoffsets[0], tf.pages[0].databytecounts[0]
    _flip_bytes(p, start + 2, start + n)
    with pytest.raises(VolumeFormatError) as exc:
        load(p)
    _one_line_naming(exc, p, "TIFF")


def test_tiff_truncated_file_is_one_line(tmp_path, capfd):
    tifffile = pytest.importorskip("tifffile")
    p = tmp_path / "t.tif"
    tifffile.imwrite(p, _volume().transpose(2, 1, 0), photometric="minisblack", compression="zlib")
    p.write_bytes(p.read_bytes()[:200])
    with pytest.raises(VolumeFormatError) as exc:
        load(p)
    _one_line_naming(exc, p, "TIFF")
    assert capfd.readouterr().err == ""  # tifffile's logged warnings are not printed too


def test_cli_reports_a_corrupt_body_in_one_line(tmp_path, capsys):
    nrrd = pytest.importorskip("nrrd")
    from volren.cli import main

    p = tmp_path / "v.nrrd"
    nrrd.write(str(p), _volume(), {"encoding": "gzip"}, index_order="F")
    _flip_bytes(p, p.read_bytes().index(b"\n\n") + 14)
    assert main(["info", str(p)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(p) in err[0] and "NRRD" in err[0], err


# --------------------------------------------------------------------------- TIFF metadata and colour


def _stack(tmp_path, name, **kw):
    tifffile = pytest.importorskip("tifffile")
    p = tmp_path / name
    tifffile.imwrite(p, np.ascontiguousarray(_volume().transpose(2, 1, 0)), **kw)
    return p


@pytest.mark.parametrize(
    "res, unit",
    [
        ((72, 72), "INCH"),
        ((300, 300), "INCH"),
        ((28.35, 28.35), "CENTIMETER"),
        ((10000, 10000), "CENTIMETER"),
        ((72, 72), "NONE"),
    ],
)
def test_tiff_print_resolution_is_not_spacing(tmp_path, res, unit):
    p = _stack(tmp_path, "dpi.tif", photometric="minisblack", resolution=res, resolutionunit=unit)
    v = load(p)
    np.testing.assert_array_equal(v.data, _volume())
    assert v.spacing == (1.0, 1.0, 1.0)


def test_tiff_imagej_72dpi_without_calibration_is_not_spacing(tmp_path):
    p = _stack(tmp_path, "ij72.tif", imagej=True, resolution=(72, 72), metadata={"axes": "ZYX"})
    assert load(p).spacing == (1.0, 1.0, 1.0)


def test_tiff_imagej_calibration_is_spacing(tmp_path):
    p = _stack(
        tmp_path, "iju.tif", imagej=True, resolution=(2, 4 / 3), metadata={"axes": "ZYX", "unit": "um", "spacing": 2.5}
    )
    np.testing.assert_allclose(load(p).spacing, (0.5, 0.75, 2.5), rtol=1e-6)
    q = _stack(tmp_path, "iju1.tif", imagej=True, resolution=(2, 2), metadata={"axes": "ZYX", "unit": "um"})
    np.testing.assert_allclose(load(q).spacing, (0.5, 0.5, 1.0), rtol=1e-6)  # ImageJ's default depth 1


def test_tiff_ome_physical_size_in_micrometres(tmp_path):
    p = _stack(
        tmp_path,
        "v.ome.tif",
        resolution=(72, 72),
        resolutionunit="INCH",
        metadata={
            "axes": "ZYX",
            "PhysicalSizeX": 0.5,
            "PhysicalSizeY": 0.75,
            "PhysicalSizeZ": 2000.0,
            "PhysicalSizeZUnit": "nm",
        },
    )
    v = load(p)
    assert v.name == "v"
    np.testing.assert_array_equal(v.data, _volume())
    np.testing.assert_allclose(v.spacing, (0.5, 0.75, 2.0), rtol=1e-6)


@pytest.mark.parametrize(
    "shape, kw",
    [
        ((64, 64, 4), {}),
        ((64, 64, 3), {}),
        ((3, 64, 64), {"photometric": "rgb", "planarconfig": "separate"}),
        ((5, 16, 16, 3), {}),
        ((4, 8, 8), {"photometric": "rgb"}),
    ],
)
def test_tiff_colour_picture_is_not_a_volume(tmp_path, shape, kw):
    tifffile = pytest.importorskip("tifffile")
    p = tmp_path / "rgb.tif"
    tifffile.imwrite(p, np.zeros(shape, np.uint8), **kw)
    with pytest.raises(VolumeFormatError, match="colour picture is not a volume") as exc:
        load(p)
    _one_line_naming(exc, p, "TIFF")


def test_tiff_multichannel_image_is_not_a_volume(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    p = tmp_path / "ch.tif"
    tifffile.imwrite(p, np.zeros((5, 3, 8, 8), np.uint8), imagej=True, metadata={"axes": "ZCYX"})
    with pytest.raises(VolumeFormatError, match="3 channels"):
        load(p)


@pytest.mark.parametrize("nz", [3, 4, 5])
def test_tiff_greyscale_stack_still_loads(tmp_path, nz):
    tifffile = pytest.importorskip("tifffile")
    data = _volume((8, 9, nz))
    p = tmp_path / "grey.tif"
    tifffile.imwrite(p, np.ascontiguousarray(data.transpose(2, 1, 0)), photometric="minisblack")
    v = load(p)
    np.testing.assert_array_equal(v.data, data)
    assert v.spacing == (1.0, 1.0, 1.0)


def test_tiff_single_greyscale_page_is_not_a_volume(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    p = tmp_path / "page.tif"
    tifffile.imwrite(p, np.zeros((16, 16), np.uint8))
    with pytest.raises(VolumeFormatError, match="not a volume"):
        load(p)


# --------------------------------------------------------------------------- DICOM


def _dicom_slice(
    path,
    pixels_yx,
    *,
    series,
    position,
    orientation=(1, 0, 0, 0, 1, 0),
    spacing=(0.5, 0.75),
    slope=1.0,
    intercept=0.0,
    syntax=None,
    description=None,
):
    """Write one single-frame CT slice (``pixels_yx`` rows by columns, uint16)."""
    pytest.importorskip("pydicom")
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.2"
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = syntax or ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID, ds.SOPInstanceUID = meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID
    ds.SeriesInstanceUID = series
    if description:
        ds.SeriesDescription = description
    ds.Modality = "CT"
    ds.Rows, ds.Columns = pixels_yx.shape
    ds.PixelSpacing = [spacing[1], spacing[0]]  # row spacing (y), column spacing (x)
    ds.ImageOrientationPatient = list(orientation)
    ds.ImagePositionPatient = [float(v) for v in position]
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
    ds.RescaleSlope, ds.RescaleIntercept = slope, intercept
    if syntax is None:
        ds.PixelData = np.ascontiguousarray(pixels_yx.astype("<u2")).tobytes()
    else:  # a compressed syntax: encapsulated bytes (a decoder would be needed to read them)
        from pydicom.encaps import encapsulate

        ds.PixelData = encapsulate([b"\xff\xd8\xff\xf7" + bytes(60) + b"\xff\xd9"])
        ds["PixelData"].VR = "OB"
    ds.save_as(str(path), enforce_file_format=True)


def _series(folder, data_xyz, *, dz=2.0, positions=None, uid=None, prefix="s", **kw) -> str:
    """Write ``data_xyz`` as a series of slices along +z (``positions`` overrides z)."""
    pytest.importorskip("pydicom")
    from pydicom.uid import generate_uid

    folder.mkdir(exist_ok=True)
    uid = uid or generate_uid()
    nz = data_xyz.shape[2]
    zs = [k * dz for k in range(nz)] if positions is None else positions
    for k in reversed(range(nz)):
        extra = {key: (v[k] if isinstance(v, list) else v) for key, v in kw.items()}
        _dicom_slice(folder / f"{prefix}{k:03d}.dcm", data_xyz[:, :, k].T, series=uid, position=(0, 0, zs[k]), **extra)
    return uid


def test_dicom_well_formed_series(tmp_path):
    data = _volume(dtype=np.uint16) * 3 + 1000
    _series(tmp_path / "ct", data, intercept=-1024.0)
    v = load(tmp_path / "ct")
    assert v.data.dtype == np.int16
    np.testing.assert_array_equal(v.data, data.astype(np.int32) - 1024)
    np.testing.assert_allclose(v.spacing, (0.5, 0.75, 2.0))


def test_dicom_two_series_are_not_merged(tmp_path):
    a, b = _volume(dtype=np.uint16), _volume(dtype=np.uint16) + 500
    # interleaved positions: merged, they would look like one evenly spaced series of 10 slices
    ua = _series(tmp_path / "two", a, positions=[2.0 * k for k in range(5)], prefix="a", description="bone")
    ub = _series(tmp_path / "two", b, positions=[2.0 * k + 1.0 for k in range(5)], prefix="b")
    with pytest.raises(VolumeFormatError, match="2 DICOM series") as exc:
        load(tmp_path / "two")
    assert ua in str(exc.value) and ub in str(exc.value) and "\n" not in str(exc.value)
    va, vb = load(tmp_path / "two" / "a002.dcm"), load(tmp_path / "two" / "b000.dcm")
    assert va.shape == vb.shape == SHAPE
    np.testing.assert_array_equal(va.data, a)
    np.testing.assert_array_equal(vb.data, b)


def test_dicom_gap_is_refused(tmp_path):
    _series(tmp_path / "gap", _volume(dtype=np.uint16), positions=[0.0, 2.0, 4.0, 8.0, 10.0])
    with pytest.raises(VolumeFormatError, match="not evenly spaced"):
        load(tmp_path / "gap")


def test_dicom_duplicate_position_is_refused(tmp_path):
    _series(tmp_path / "dup", _volume(dtype=np.uint16), positions=[0.0, 2.0, 2.0, 4.0, 6.0])
    with pytest.raises(VolumeFormatError, match="same position"):
        load(tmp_path / "dup")


def test_dicom_mixed_orientation_is_refused(tmp_path):
    tilted = (1, 0, 0, 0, 0.8, 0.6)
    orient = [(1, 0, 0, 0, 1, 0)] * 2 + [tilted] + [(1, 0, 0, 0, 1, 0)] * 2
    _series(tmp_path / "mix", _volume(dtype=np.uint16), orientation=orient)
    with pytest.raises(VolumeFormatError, match="ImageOrientationPatient") as exc:
        load(tmp_path / "mix")
    assert "s002.dcm" in str(exc.value)


def test_dicom_in_plane_shift_is_refused(tmp_path):
    pytest.importorskip("pydicom")
    folder = tmp_path / "shear"
    folder.mkdir()
    data = _volume(dtype=np.uint16)
    for k in range(SHAPE[2]):  # each slice 1 mm further along x: a sheared (gantry-tilted) stack
        _dicom_slice(folder / f"s{k}.dcm", data[:, :, k].T, series="1.2.3.4", position=(1.0 * k, 0, 2.0 * k))
    with pytest.raises(VolumeFormatError, match="shifted within their plane"):
        load(folder)


def test_dicom_huge_slope_does_not_wrap(tmp_path):
    data = _volume(dtype=np.uint16) + 1
    _series(tmp_path / "slope", data, slope=1e7, intercept=0.0)
    v = load(tmp_path / "slope")
    assert v.data.min() > 0  # int32 arithmetic wrapped these to negative numbers
    np.testing.assert_allclose(v.data, data.astype(np.float64) * 1e7, rtol=1e-6)


def test_dicom_fractional_slope_in_float64_then_float32(tmp_path):
    data = _volume(dtype=np.uint16) + 30000
    _series(tmp_path / "frac", data, slope=0.001, intercept=-0.5)
    v = load(tmp_path / "frac")
    assert v.data.dtype == np.float32
    np.testing.assert_array_equal(v.data, (data * 0.001 - 0.5).astype(np.float32))


def test_dicom_rescale_per_slice(tmp_path):
    data = _volume(dtype=np.uint16)
    slopes = [1.0, 2.0, 3.0, 4.0, 5.0]
    _series(tmp_path / "per", data, slope=slopes, intercept=-10.0)
    v = load(tmp_path / "per")
    np.testing.assert_array_equal(v.data, data.astype(np.int32) * np.array(slopes, np.int32) - 10)


def test_dicom_int32_range_stays_integer(tmp_path):
    data = _volume(dtype=np.uint16)
    _series(tmp_path / "i32", data, slope=1000.0, intercept=0.0)
    v = load(tmp_path / "i32")
    assert v.data.dtype == np.int32
    np.testing.assert_array_equal(v.data, data.astype(np.int64) * 1000)


def test_dicom_missing_decoder_is_one_line(tmp_path):
    pytest.importorskip("pydicom")
    from pydicom.pixels import get_decoder
    from pydicom.uid import JPEGLSLossless

    if get_decoder(JPEGLSLossless).is_available:
        pytest.skip("a JPEG-LS decoder is installed here")
    _series(tmp_path / "jls", _volume(dtype=np.uint16), syntax=JPEGLSLossless)
    with pytest.raises(VolumeFormatError, match="no decoder installed") as exc:
        load(tmp_path / "jls")
    _one_line_naming(exc, tmp_path / "jls", "JPEG-LS")
    assert ".dcm" in str(exc.value)


def test_dicom_decoder_that_never_returns_is_bounded(tmp_path, monkeypatch):
    pydicom = pytest.importorskip("pydicom")
    _series(tmp_path / "hang", _volume(dtype=np.uint16))
    release = threading.Event()

    def hang(self):
        release.wait(30)  # a decoder stuck in a loop; released when the test ends
        return np.zeros((int(self.Rows), int(self.Columns)), np.uint16)

    monkeypatch.setattr(pydicom.dataset.Dataset, "pixel_array", property(hang))
    t0 = time.perf_counter()
    try:
        with pytest.raises(VolumeFormatError, match=r"decoding took more than 0\.3 s") as exc:
            load(tmp_path / "hang", decode_timeout=0.3)
    finally:
        release.set()
    assert time.perf_counter() - t0 < 5
    _one_line_naming(exc, tmp_path / "hang", "DICOM")


def test_dicom_corrupt_pixel_data_is_one_line(tmp_path):
    pydicom = pytest.importorskip("pydicom")
    _series(tmp_path / "short", _volume(dtype=np.uint16))
    f = tmp_path / "short" / "s002.dcm"
    ds = pydicom.dcmread(f)
    ds.PixelData = ds.PixelData[:10]  # far fewer bytes than rows x columns
    ds.save_as(str(f))
    with pytest.raises(VolumeFormatError) as exc:
        load(tmp_path / "short")
    _one_line_naming(exc, f, "DICOM")


def test_dicom_named_file_that_is_not_dicom(tmp_path):
    _series(tmp_path / "ct", _volume(dtype=np.uint16))
    bad = tmp_path / "ct" / "notes.dcm"
    bad.write_bytes(b"not a DICOM file at all")
    np.testing.assert_array_equal(load(tmp_path / "ct").data, _volume())  # the folder still reads
    with pytest.raises(VolumeFormatError) as exc:
        load(bad)
    _one_line_naming(exc, bad, "DICOM")


# --------------------------------------------------------------------------- the axis-order option


def _zyx_array() -> np.ndarray:
    """The probe volume as an array indexed [z, y, x] (an image stack's order)."""
    return np.ascontiguousarray(_volume().transpose(2, 1, 0))


@pytest.mark.parametrize("order", ["xyz", "zyx"])
def test_axis_order_means_one_thing(tmp_path, order):
    """order names the stored array's index order, for .npy, zarr and raw alike."""
    zarr = pytest.importorskip("zarr")
    arr = _volume() if order == "xyz" else _zyx_array()  # the stored array, indexed in `order`
    np.save(tmp_path / "c.npy", arr)
    np.save(tmp_path / "f.npy", np.asfortranarray(arr))  # the container records the layout
    z = zarr.create_array(store=str(tmp_path / "v.zarr"), shape=arr.shape, dtype="uint8", chunks=(4, 4, 4))
    z[...] = arr
    (tmp_path / "v.raw").write_bytes(arr.tobytes(order="F"))  # raw: first index fastest
    for p, kw in [("c.npy", {}), ("f.npy", {}), ("v.zarr", {}), ("v.raw", {"shape": SHAPE, "dtype": np.uint8})]:
        v = load(tmp_path / p, order=order, **kw)
        np.testing.assert_array_equal(v.data, _volume(), err_msg=f"{p} with order={order!r}")


def test_axis_order_zarr_spacing_attribute_follows_the_array(tmp_path):
    zarr = pytest.importorskip("zarr")
    for order, attr in [("zyx", [2.0, 0.75, 0.5]), ("xyz", [0.5, 0.75, 2.0])]:
        arr = _zyx_array() if order == "zyx" else _volume()
        p = tmp_path / f"{order}.zarr"
        z = zarr.create_array(store=str(p), shape=arr.shape, dtype="uint8", chunks=(4, 4, 4))
        z[...] = arr
        z.attrs["spacing"] = attr
        v = load(p, order=order)
        np.testing.assert_array_equal(v.data, _volume())
        np.testing.assert_allclose(v.spacing, (0.5, 0.75, 2.0))


def test_axis_order_raw_default_is_x_fastest_like_den(tmp_path):
    (tmp_path / "v.raw").write_bytes(_zyx_array().tobytes())  # x fastest: a C dump of v[z][y][x]
    np.testing.assert_array_equal(load(tmp_path / "v.raw", shape=SHAPE, dtype=np.uint8).data, _volume())


@pytest.mark.parametrize("reader, args", [("read_npy", ()), ("read_raw", (SHAPE,)), ("read_zarr", ())])
def test_axis_order_one_check_one_message(tmp_path, reader, args):
    with pytest.raises(ValueError, match=r"order must be 'xyz' \(indexed \[x, y, z\]\) or 'zyx'"):
        getattr(formats, reader)(tmp_path / "missing", *args, order="yxz")


@pytest.mark.parametrize("orientation", range(1, 9))
def test_tiff_orientation_tag_is_applied(tmp_path, orientation):
    tifffile = pytest.importorskip("tifffile")
    shown = _zyx_array()  # (z, y, x) as displayed: row 0 at the top, column 0 on the left
    stored = shown.swapaxes(1, 2) if orientation >= 5 else shown  # undo what the reader must do
    flip_x = orientation in (2, 3, 6, 7)
    flip_y = orientation in (3, 4, 7, 8)
    if orientation >= 5:  # stored rows are the picture's columns: a flip of x is one of the stored rows
        stored = stored[:, :: -1 if flip_x else 1, :: -1 if flip_y else 1]
    else:
        stored = stored[:, :: -1 if flip_y else 1, :: -1 if flip_x else 1]
    p = tmp_path / f"o{orientation}.tif"
    tifffile.imwrite(
        p, np.ascontiguousarray(stored), photometric="minisblack", extratags=[(274, "H", 1, orientation, True)]
    )
    np.testing.assert_array_equal(load(p).data, _volume())


def test_tiff_min_is_white_is_inverted(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    p = tmp_path / "w.tif"
    tifffile.imwrite(p, 255 - _zyx_array(), photometric="miniswhite")
    np.testing.assert_array_equal(load(p).data, _volume())

"""Colour and image files: sRGB encoding, OpenImageIO I/O, CIEDE2000 image comparison.

NumPy + OpenImageIO + colour-science; never imports jax.  OpenImageIO is imported where a
file is read or written and colour-science where a colour difference is computed (it brings
in matplotlib and scipy: seconds), so ``import volren`` and a render that writes a PNG pay
for neither; the sRGB transfer functions are NumPy here, bit for bit colour-science's.

Contract
--------
* The renderer's output is **linear** RGBA float32 of shape ``(height, width, 4)``, row 0
  at the top, colour **premultiplied** by alpha over a black background (so the RGB
  channels alone are the displayed colour).  Functions here also accept ``(h, w, 3)``
  RGB and ``(h, w)`` / ``(h, w, 1)`` grey.
* File formats, chosen by extension (:data:`FORMATS`):

  ``.png``
      8-bit, sRGB-encoded (colour-science's sRGB inverse EOTF).  RGB by default; with
      ``alpha=True`` RGBA with *straight* alpha as the PNG standard requires (colour is
      un-premultiplied in linear light before encoding).
  ``.tif`` / ``.tiff``
      16-bit unsigned, sRGB-encoded, same alpha rule as PNG (more precision than PNG,
      still viewable).
  ``.exr``
      32-bit float, linear, every channel given (RGBA stays RGBA, premultiplied, the
      OpenEXR convention): a bit-exact round trip.

* Every write is atomic: pixels go to a temp file in the target's directory (named
  ``.NAME.XXXXXXXX.tmp.EXT`` so OpenImageIO still picks the format from the extension)
  which is then ``os.replace``\\ d onto the target.  On any error the temp file is
  removed, an existing target is left untouched, and :class:`ImageWriteError` (or
  ValueError for bad arguments) is raised.
* Colour differences are CIEDE2000 between linear sRGB images (sRGB primaries, D65
  white), computed on the displayable range ``[0, 1]``.
"""

from __future__ import annotations

import os
from itertools import pairwise
from pathlib import Path

import numpy as np

from .atomic import atomic_target
from .errors import OutputError, VolrenError

__all__ = [
    "FORMATS",
    "ImageWriteError",
    "linear_to_srgb",
    "srgb_to_linear",
    "linear_to_srgb8",
    "srgb8_to_linear",
    "write_image",
    "write_gray8",
    "read_image",
    "ciede2000",
    "error_stats",
    "to_display",
    "display8",
    "png_bytes",
    "write_gif",
]

FORMATS: dict[str, str] = {
    ".png": "8-bit sRGB-encoded, RGB (RGBA with straight alpha if alpha=True)",
    ".tif": "16-bit sRGB-encoded, RGB (RGBA with straight alpha if alpha=True)",
    ".tiff": "16-bit sRGB-encoded, RGB (RGBA with straight alpha if alpha=True)",
    ".exr": "32-bit float linear, all channels (premultiplied RGBA)",
}
GRAY8_FORMATS = (".png", ".tif", ".tiff", ".pgm")


class ImageWriteError(OutputError):
    """OpenImageIO could not write an image (no partial file is left behind)."""


# --------------------------------------------------------------------------- transfer functions

# IEC 61966-2-1 sRGB, in the operations and order colour-science 0.4 uses (float64,
# ``sign(x) * |x| ** p`` for its ``spow``), so the codes written are the same bit for bit
# (tests/test_images.py compares them); the threshold of the EOTF is the inverse EOTF's
# value at the linear threshold, as there.
_LIN_KNEE = 0.0031308
_ENC_KNEE = _LIN_KNEE * 12.92


def _spow(x: np.ndarray, p: float) -> np.ndarray:
    return np.sign(x) * np.abs(x) ** p


def _eotf_inverse_srgb(x: np.ndarray) -> np.ndarray:
    """Linear -> sRGB-encoded, float64 (no clipping)."""
    x = np.asarray(x, dtype=np.float64)
    return np.where(x <= _LIN_KNEE, x * 12.92, 1.055 * _spow(x, 1 / 2.4) - 0.055)


def _eotf_srgb(v: np.ndarray) -> np.ndarray:
    """sRGB-encoded -> linear, float64 (no clipping)."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= _ENC_KNEE, v / 12.92, _spow((v + 0.055) / 1.055, 2.4))


def linear_to_srgb(rgb: np.ndarray) -> np.ndarray:
    """Linear values -> sRGB-encoded values in [0, 1] (input clipped to [0, 1]), float32."""
    x = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    return np.asarray(_eotf_inverse_srgb(x), dtype=np.float32)


def srgb_to_linear(encoded: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] -> linear values, float32 (the sRGB EOTF)."""
    x = np.clip(np.asarray(encoded, dtype=np.float64), 0.0, 1.0)
    return np.asarray(_eotf_srgb(x), dtype=np.float32)


def linear_to_srgb8(rgb: np.ndarray) -> np.ndarray:
    """Linear values (any shape) -> 8-bit sRGB codes: clip to [0, 1], encode, round; uint8."""
    e = _eotf_inverse_srgb(np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0))
    return np.rint(np.asarray(e) * 255.0).astype(np.uint8)


def srgb8_to_linear(codes: np.ndarray) -> np.ndarray:
    """8-bit sRGB codes (any shape) -> linear float32 in [0, 1]."""
    return srgb_to_linear(np.asarray(codes, dtype=np.float64) / 255.0)


# --------------------------------------------------------------------------- helpers


def _as_hwc(img: np.ndarray, what: str = "image") -> np.ndarray:
    """``(h, w)`` or ``(h, w, c)`` with c in 1, 3, 4 -> float32 ``(h, w, c)``."""
    a = np.asarray(img)
    if a.dtype.kind not in "biuf":
        raise VolrenError(f"{what}: pixels must be numeric, got dtype {a.dtype}")
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[2] not in (1, 3, 4) or a.shape[0] < 1 or a.shape[1] < 1:
        raise VolrenError(f"{what}: expected shape (h, w), (h, w, 1), (h, w, 3) or (h, w, 4), got {np.shape(img)}")
    return a.astype(np.float32, copy=False)


def _rgb(img: np.ndarray, what: str) -> np.ndarray:
    """Colour channels as float64 ``(h, w, 3)``: grey replicated, alpha dropped (colour
    is premultiplied over black, so RGB alone is what is displayed)."""
    a = _as_hwc(img, what).astype(np.float64)
    if a.shape[2] == 1:
        return np.repeat(a, 3, axis=2)
    return a[:, :, :3]


def _extension(path: Path, allowed) -> str:
    ext = path.suffix.lower()
    if ext not in allowed:
        raise VolrenError(f"{path}: unsupported image extension {path.suffix!r}; supported: {', '.join(allowed)}")
    return ext


def _oiio_write(target: Path, tmp: Path, pixels: np.ndarray, *, names, alpha: bool, attrs=()) -> None:
    """Write ``pixels`` ``(h, w, c)`` (uint8, uint16 or float32) to ``tmp`` with OIIO."""
    import OpenImageIO as oiio

    h, w, c = pixels.shape
    fmt = {np.dtype(np.uint8): "uint8", np.dtype(np.uint16): "uint16", np.dtype(np.float32): "float"}[pixels.dtype]
    spec = oiio.ImageSpec(w, h, c, fmt)
    spec.channelnames = tuple(names)
    spec.alpha_channel = c - 1 if alpha else -1
    for k, v in attrs:
        spec.attribute(k, v)
    out = oiio.ImageOutput.create(str(tmp))
    if out is None:
        raise ImageWriteError(f"cannot write {target}: {oiio.geterror()}")
    try:
        if not out.open(str(tmp), spec):
            raise ImageWriteError(f"cannot write {target}: {out.geterror() or oiio.geterror()}")
        if not out.write_image(np.ascontiguousarray(pixels)):
            raise ImageWriteError(f"cannot write {target}: {out.geterror() or oiio.geterror()}")
    finally:
        ok = out.close()
    if not ok:
        raise ImageWriteError(f"cannot write {target}: {out.geterror() or oiio.geterror()}")


# --------------------------------------------------------------------------- writing


def write_image(path: str | os.PathLike, rgba: np.ndarray, *, alpha: bool = False) -> None:
    """Write a linear image (``(h, w, 4)`` premultiplied RGBA, or RGB / grey) to ``path``.

    The format follows the extension (:data:`FORMATS`): ``.png`` 8-bit sRGB, ``.tif`` /
    ``.tiff`` 16-bit sRGB, ``.exr`` float32 linear.  For PNG/TIFF, ``alpha=False`` (the
    default) writes the colour over black (RGB, or one grey channel); ``alpha=True``
    needs 4 channels and writes straight (un-premultiplied) RGBA.  EXR keeps every
    channel.  Atomic: see the module docstring.  Raises ValueError for a bad shape,
    non-finite pixels (PNG/TIFF) or an unknown extension, ImageWriteError if OIIO fails.
    """
    path = Path(path)
    ext = _extension(path, tuple(FORMATS))
    img = _as_hwc(rgba, f"write_image({path})")
    c = img.shape[2]
    if ext == ".exr":
        names = {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}[c]
        pixels = np.ascontiguousarray(img, dtype=np.float32)
        with atomic_target(path, error=ImageWriteError) as tmp:
            _oiio_write(path, tmp, pixels, names=names, alpha=(c == 4), attrs=[("compression", "zip")])
        return
    if not np.isfinite(img).all():
        raise VolrenError(f"write_image({path}): {int((~np.isfinite(img)).sum())} non-finite pixel values")
    if alpha and c != 4:
        raise VolrenError(f"write_image({path}): alpha=True needs (h, w, 4) RGBA, got {img.shape}")
    colour_ch = img[:, :, :1] if c == 1 else img[:, :, :3]
    if alpha:
        a = np.clip(img[:, :, 3:4], 0.0, 1.0)
        # PNG/TIFF store straight alpha: divide the premultiplied colour by alpha in
        # linear light, before the (non-linear) sRGB encoding.
        with np.errstate(divide="ignore", invalid="ignore"):
            colour_ch = np.where(a > 0, colour_ch / np.where(a > 0, a, 1.0), 0.0)
        channels = np.concatenate([linear_to_srgb(colour_ch), a.astype(np.float32)], axis=2)
    else:
        channels = linear_to_srgb(colour_ch)
    scale, dtype = (255.0, np.uint8) if ext == ".png" else (65535.0, np.uint16)
    pixels = np.rint(channels.astype(np.float64) * scale).astype(dtype)
    names = {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}[pixels.shape[2]]
    # UnassociatedAlpha: our alpha is already straight; without it OIIO would divide again.
    with atomic_target(path, error=ImageWriteError) as tmp:
        _oiio_write(path, tmp, pixels, names=names, alpha=alpha, attrs=[("oiio:UnassociatedAlpha", 1)])


def write_gray8(path: str | os.PathLike, values_uint8: np.ndarray) -> None:
    """Write 8-bit codes as they are (no transfer function): ``(h, w)`` grey or
    ``(h, w, c)`` with c in 1, 3, 4, uint8 (or integers within 0..255).  For output that
    must match the C reference's 8-bit pixels code for code.  Extensions: .png, .tif,
    .tiff, .pgm (grey only).  Atomic."""
    path = Path(path)
    ext = _extension(path, GRAY8_FORMATS)
    a = np.asarray(values_uint8)
    if a.dtype != np.uint8:
        if a.dtype.kind not in "iu" or (a.size and (a.min() < 0 or a.max() > 255)):
            raise VolrenError(f"write_gray8({path}): needs uint8 codes 0..255, got dtype {a.dtype}")
        a = a.astype(np.uint8)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[2] not in (1, 3, 4):
        raise VolrenError(f"write_gray8({path}): expected shape (h, w) or (h, w, 1|3|4), got {np.shape(values_uint8)}")
    if ext == ".pgm" and a.shape[2] != 1:
        raise VolrenError(f"write_gray8({path}): .pgm holds one grey channel, got {a.shape[2]}")
    c = a.shape[2]
    names = {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}[c]
    with atomic_target(path, error=ImageWriteError) as tmp:
        _oiio_write(path, tmp, a, names=names, alpha=(c == 4), attrs=[("oiio:UnassociatedAlpha", 1)])


# --------------------------------------------------------------------------- reading


def read_image(path: str | os.PathLike, *, linear: bool = True) -> np.ndarray:
    """Read an image with OpenImageIO as float32 ``(h, w, c)``.

    Integer files (8/16-bit PNG, TIFF, ...) are taken to be sRGB-encoded: with
    ``linear=True`` (default) colour channels are decoded through the sRGB EOTF and,
    when there is an alpha channel, premultiplied by alpha, giving the same convention
    as the renderer's output; with ``linear=False`` the stored codes come back scaled to
    [0, 1] (straight alpha, as stored).  Float files (EXR) come back as stored.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"image not found: {path}")
    import OpenImageIO as oiio

    cfg = oiio.ImageSpec()
    cfg.attribute("oiio:UnassociatedAlpha", 1)  # give us the stored alpha, unaltered
    inp = oiio.ImageInput.open(str(path), cfg)
    if inp is None:
        raise OSError(f"cannot read {path}: {oiio.geterror()}")
    try:
        spec = inp.spec()
        px = inp.read_image("float")
        if px is None:
            raise OSError(f"cannot read {path}: {inp.geterror()}")
    finally:
        inp.close()
    px = np.asarray(px, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    is_float = spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
    if linear and not is_float:
        ai = spec.alpha_channel
        colour_idx = [i for i in range(spec.nchannels) if i != ai]
        px = px.copy()
        px[:, :, colour_idx] = srgb_to_linear(px[:, :, colour_idx])
        if 0 <= ai < spec.nchannels:
            px[:, :, colour_idx] *= px[:, :, ai : ai + 1]
    return px


# --------------------------------------------------------------------------- comparison


def _lab(rgb: np.ndarray) -> np.ndarray:
    """Linear sRGB ``(h, w, 3)`` in [0, 1] -> CIE Lab (D65), float64."""
    import colour

    srgb = colour.RGB_COLOURSPACES["sRGB"]
    xyz = colour.RGB_to_XYZ(rgb, srgb, apply_cctf_decoding=False)
    return np.asarray(colour.XYZ_to_Lab(xyz, srgb.whitepoint), dtype=np.float64)


def ciede2000(rgb_a: np.ndarray, rgb_b: np.ndarray) -> np.ndarray:
    """Per-pixel CIEDE2000 colour difference ``(h, w)`` float64 between two linear
    images (sRGB primaries, D65; RGBA uses the premultiplied RGB, grey is replicated).
    Values are clipped to [0, 1], the displayable range, then converted linear RGB ->
    XYZ -> Lab with colour-science.  Identical images give 0, black vs white 100."""
    a = _rgb(rgb_a, "ciede2000 first image")
    b = _rgb(rgb_b, "ciede2000 second image")
    if a.shape != b.shape:
        raise VolrenError(f"ciede2000: image shapes differ: {a.shape[:2]} vs {b.shape[:2]}")
    import colour

    la = _lab(np.clip(a, 0.0, 1.0))
    lb = _lab(np.clip(b, 0.0, 1.0))
    return np.asarray(colour.delta_E(la, lb, method="CIE 2000"), dtype=np.float64)


def error_stats(test: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """Summary of how ``test`` differs from ``ref`` (same shape, linear, 0..1 scale):

    ``ciede2000_mean``, ``ciede2000_p99``, ``ciede2000_max``: CIEDE2000 over pixels;
    ``rmse`` and ``max_abs``: over the RGB channels (alpha ignored, grey replicated),
    unclipped; ``pixels``: h * w.  Plain floats, JSON-ready.
    """
    a = _rgb(test, "error_stats test")
    b = _rgb(ref, "error_stats ref")
    if a.shape != b.shape:
        raise VolrenError(f"error_stats: image shapes differ: {a.shape[:2]} vs {b.shape[:2]}")
    de = ciede2000(a, b)
    d = a - b
    return {
        "ciede2000_mean": float(de.mean()),
        "ciede2000_p99": float(np.percentile(de, 99)),
        "ciede2000_max": float(de.max()),
        "rmse": float(np.sqrt(np.mean(d * d))),
        "max_abs": float(np.abs(d).max()),
        "pixels": float(a.shape[0] * a.shape[1]),
    }


def display8(rgba: np.ndarray, *, c_reference: bool = False) -> np.ndarray:
    """uint8 ``(h, w, 3)``: a frame as it is shown.  The linear colour (premultiplied over
    black) clipped to [0, 1] and sRGB-encoded, the codes a ``.png`` written by
    :func:`write_image` holds; with ``c_reference`` the C reference's 8-bit values of the
    grey channel as they are (``round(255 v)``, no encoding), replicated to RGB."""
    rgb = _rgb(rgba, "display8")
    if c_reference:
        g = np.clip(np.floor(rgb[..., 0].astype(np.float64) * 255.0 + 0.5), 0, 255).astype(np.uint8)
        return np.repeat(g[..., None], 3, axis=2)
    return linear_to_srgb8(rgb)


def png_bytes(img8: np.ndarray) -> bytes:
    """An 8-bit ``(h, w, 3)`` (or grey ``(h, w)``) image as PNG file bytes (OpenImageIO,
    through a temporary file): for ``_repr_png_`` in Jupyter."""
    import tempfile

    a = np.asarray(img8, np.uint8)
    if a.ndim == 2:
        a = a[:, :, None]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "frame.png"
        names = {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}[a.shape[2]]
        _oiio_write(path, path, a, names=names, alpha=a.shape[2] == 4)
        return path.read_bytes()


# A GIF frame's delay is a 16-bit count of 1/100 s: 0.01 s to 655.35 s a frame.
GIF_FPS_RANGE = (100.0 / 65535, 100.0)


def check_gif_fps(fps: float, what: str = "fps") -> None:
    """Raise VolrenError unless an animated GIF can hold ``fps`` frames a second
    (:data:`GIF_FPS_RANGE`: its delays are whole hundredths of a second, 16 bits)."""
    lo, hi = GIF_FPS_RANGE
    try:
        ok = lo <= float(fps) <= hi  # NaN fails
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise VolrenError(
            f"{what} {fps!r}: an animated GIF holds {lo:.5f} to {hi:g} frames a second (its frame "
            f"delay is 0.01 to 655.35 s)"
        )


def write_gif(path: str | os.PathLike, frames, *, fps: float = 15.0, loop: int = 0) -> None:
    """An animated GIF of 8-bit ``(h, w, 3)`` frames (:func:`display8`), ``fps`` frames a
    second, looping forever (``loop=0``), through imageio (the ``display`` extra).
    Atomic (temp file + ``os.replace``)."""
    try:
        import imageio.v3 as iio
    except ImportError:
        raise VolrenError("animated GIFs need imageio: pip install 'volren[display]'") from None
    path = Path(path)
    _extension(path, (".gif",))
    stack = np.stack([np.asarray(f, np.uint8) for f in frames])
    if stack.ndim != 4 or stack.shape[-1] != 3:
        raise VolrenError(f"write_gif({path}): frames must be (h, w, 3) uint8 of one size, got {stack.shape}")
    check_gif_fps(fps, f"write_gif({path}): fps")
    # the GIF writer (Pillow) merges identical consecutive frames into one, adding their delays
    run = longest = 1
    for a, b in pairwise(stack):
        run = run + 1 if np.array_equal(a, b) else 1
        longest = max(longest, run)
    if longest > 1 and round(100.0 / float(fps)) * longest > 65535:
        raise VolrenError(
            f"write_gif({path}): {longest} identical frames in a row at {fps:g} frames a second "
            f"make one frame of {longest / float(fps):g} s, beyond a GIF's 655.35 s"
        )
    with atomic_target(path, error=ImageWriteError) as tmp:
        try:
            iio.imwrite(tmp, stack, extension=".gif", duration=1000.0 / fps, loop=loop)
        except OSError as exc:
            raise ImageWriteError(f"cannot write {path}: {exc}") from exc


def to_display(rgba: np.ndarray, mode: str = "colour") -> np.ndarray:
    """Linear float32 ``(h, w, 3)`` to show or save.

    ``"grey"`` (or ``"gray"``): the mean of R, G, B replicated to three channels, as in
    the paper's grey CT images; ``"colour"`` (or ``"color"``): R, G, B as they are.
    Alpha is dropped (colour is premultiplied over black).
    """
    rgb = _rgb(rgba, "to_display").astype(np.float32)
    m = mode.lower()
    if m in ("grey", "gray"):
        return np.repeat(rgb.mean(axis=2, keepdims=True), 3, axis=2)
    if m in ("colour", "color"):
        return rgb
    raise VolrenError(f"to_display: mode must be 'grey' or 'colour', got {mode!r}")

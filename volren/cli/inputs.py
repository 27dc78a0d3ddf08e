"""What a command reads: the volume named by INPUT (with the .raw, --order and --spacing
options; :func:`default_input` without one) and the transfer function the options ask
for."""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import CLIError, _user_errors

DEFAULT_DATASET = "head-scaleddown2"
DEFAULT_BUILTIN = "phantom"


def default_input() -> str:
    """``head-scaleddown2`` when the shared data holds it, else the built-in phantom."""
    from ..volume import data_dir

    return DEFAULT_DATASET if (data_dir() / f"{DEFAULT_DATASET}.den").is_file() else DEFAULT_BUILTIN


def _load(args) -> Any:
    """The volume named by ``args.input`` (with the .raw options)."""
    from ..volume import file_suffix, load

    ext = file_suffix(args.input)
    is_raw = ext == ".raw"
    kw: dict[str, Any] = {}
    if is_raw:
        if args.raw_shape is None:
            raise CLIError(f"{args.input}: a .raw file needs --raw-shape X Y Z (and --raw-dtype, default uint8)")
        kw = {"shape": tuple(args.raw_shape), "dtype": args.raw_dtype if args.raw_dtype is not None else np.uint8}
    elif args.raw_shape is not None or args.raw_dtype is not None:
        raise CLIError(f"--raw-shape and --raw-dtype apply to .raw files only, not {args.input!r}")
    if args.order is not None:
        if ext not in (".npy", ".raw", ".zarr"):
            raise CLIError(f"--order applies to .npy, .raw and .zarr inputs only, not {args.input!r}")
        kw["order"] = args.order
    with _user_errors():
        volume = load(args.input, **kw)
        if args.spacing is not None:
            from ..volume import Volume

            volume = Volume(volume.data, spacing=tuple(args.spacing), name=volume.name, kind=volume.kind)
        return volume


def _transfer_function(args, volume):
    """The transfer function the options ask for, or None for the default."""
    from ..classify import ct_ramp_tf, iso_tf

    if args.ct_ramp is not None and args.iso:
        raise CLIError("--ct-ramp and --iso are two transfer functions: give one")
    if args.colormap is not None and not args.iso:
        raise CLIError("--colormap colours --iso surfaces: it needs --iso")
    if getattr(args, "c_reference", False) and args.iso:
        raise CLIError("--c-reference reproduces the C reference's CT classification: it takes --ct-ramp, not --iso")
    with _user_errors():
        if args.ct_ramp is not None and getattr(args, "c_reference", False):
            low, high = args.ct_ramp
            if low != int(low) or high != int(high) or not 0 <= low < high <= 255:
                raise CLIError(
                    f"--c-reference's --ct-ramp is a ramp of its 8-bit tables: integers 0 <= LOW < "
                    f"HIGH <= 255, got {low:g} {high:g}"
                )
            # its opacity tables step in whole gradient units: the scaled gradient scale, rounded
            return ct_ramp_tf(low, high, grad_scale=float(round(1.75 * (high - low))))
        if args.ct_ramp is not None:
            return ct_ramp_tf(*args.ct_ramp)
        if args.iso:
            values = [v for v, _ in args.iso]
            given = [o for _, o in args.iso]
            opacities = None if all(o is None for o in given) else [0.5 if o is None else o for o in given]
            return iso_tf(values, opacities, args.thickness, colormap=args.colormap, data=volume.data)
    return None


def _tf_settings(tf) -> dict[str, Any]:
    from dataclasses import asdict

    return asdict(tf)

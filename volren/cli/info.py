"""The ``volren info`` command: a volume's shape, values, opacity under the transfer
function and octree occupancy, as text or JSON."""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np

from .errors import _user_errors
from .inputs import _load, _tf_settings, _transfer_function
from .outputs import _json_default


def info_dict(volume, tf=None) -> dict[str, Any]:
    """What ``volren info`` reports, JSON-ready."""
    from ..camera import reference_side
    from ..scene import prepare
    from ..volume import describe

    with _user_errors(f"cannot classify {volume.name!r}"):
        scene = prepare(volume, tf)
    opacity = np.asarray(scene.classified.opacity)
    nonzero = int(np.count_nonzero(opacity))
    levels = scene.octree.levels
    return {
        "volume": describe(volume),
        "working_shape": list(scene.shape),
        "transfer_function": type(scene.tf).__name__,
        "transfer_function_settings": _tf_settings(scene.tf),
        "opacity": {
            "voxels": int(opacity.size),
            "nonzero_voxels": nonzero,
            "nonzero_fraction": nonzero / opacity.size if opacity.size else 0.0,
            "max": float(opacity.max()) / 255.0 if opacity.size else 0.0,
            "max_uint8": int(opacity.max()) if opacity.size else 0,
        },
        "octree": {
            "levels": len(levels),
            "top": scene.octree.top,
            "level_shapes": [list(lv.shape) for lv in levels],
            "occupied": list(scene.octree.occupied_counts()),
            "cells": [int(lv.size) for lv in levels],
        },
        "voxel": list(scene.voxel),
        "c_reference_side": reference_side(tuple(n - 2 for n in volume.shape)),
        "prep_seconds": float(scene.prep_seconds),
    }


def _format_info(d: dict[str, Any]) -> str:
    v, op, oc = d["volume"], d["opacity"], d["octree"]
    x = " x ".join
    lines = [
        f"name            {v['name']}",
        f"kind            {v['kind']} ({d['transfer_function']} classification)",
        f"shape           {x(map(str, v['shape']))} voxels, {v['dtype']}, {v['nbytes']} bytes",
        f"values          min {v['min']:g}, max {v['max']:g}, mean {v['mean']:.4g}",
        f"spacing         {x(f'{s:g}' for s in v['spacing'])}",
        f"working shape   {x(map(str, d['working_shape']))} ("
        + ("input" if len(set(v["spacing"])) == 1 else f"resampled to cubic voxels of {d['voxel'][0]:.4g}")
        + " minus 1 voxel on every side)",
        (
            f"opacity         {100 * op['nonzero_fraction']:.2f}% of voxels non-zero "
            f"({op['nonzero_voxels']} of {op['voxels']}), max {op['max']:.4f} ({op['max_uint8']}/255)"
        ),
        f"octree          {oc['levels']} levels (0 ... {oc['top']}), occupied / cells per level:",
    ]
    for level, (shape, occ, cells) in enumerate(zip(oc["level_shapes"], oc["occupied"], oc["cells"])):
        lines.append(f"  level {level:<2d}      {occ:>10d} / {cells:<10d} ({x(map(str, shape))})")
    side = d["c_reference_side"]
    lines.append(f"C-ref image     {side} x {side}")
    return "\n".join(lines)


def _info(args) -> int:
    volume = _load(args)
    d = info_dict(volume, _transfer_function(args, volume))
    text = json.dumps(d, indent=2, default=_json_default) if args.json else _format_info(d)
    print(text)
    sys.stdout.flush()  # a closed pipe shows here, inside main, not at interpreter exit
    return 0

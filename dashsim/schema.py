"""The records dashsim reads, key by key: the one place their ``.npz`` schema is written down.

volren writes them (``TileWork.save``, ``AdaptiveTrace.save``, and the access traces of
``volren.accesses`` in the same files); dashsim reads them as plain NumPy and never imports
volren.  A test renders a frame, saves it and checks the file against these lists.

TileWork (``FrameWork.load``)
    ``tile`` (int), ``image_shape`` (2,), ``shading_entries`` (int, optional: 0), the
    per-tile int64 (tiles_y, tiles_x) counters :data:`COUNTERS`, optionally the counters
    :data:`OPTIONAL`, and any further per-tile arrays as ``extra_<name>``
    (``extra_cycles_direct``: cycles charged directly, synthetic frames).
AdaptiveTrace (``AdaptiveWork.load``; recognised by ``region_size``)
    :data:`TRACE_KEYS` (the scalars ``wmax``, ``tile``, ``width``, ``height``; per region
    ``region_size``, ``region_xy``, ``region_split``, ``region_parent``; per pixel (h, w)
    ``traced``, ``samples``, ``cells_visited``, ``cells_skipped``, ``colour`` (h, w, 4)),
    and the rule it was decided by, :data:`RULE_KEYS` (optional).  volren also writes
    ``region_tile``, ``region_corners`` and ``traced_level``, which dashsim recomputes or
    does not need.
Access traces (``dashsim.accesses.AccessTrace``; optional in either record)
    :data:`ACCESS_KEYS`, defined in ``volren/accesses.py``'s docstring: per ray (R,) its
    reads as byte addresses (CSR: ``acc_addresses`` uint32 (N,), ``acc_offsets`` (R + 1,)),
    its pixel and its pixel write, the replay's own counts, and the layout table of the
    arrays the addresses fall in.
"""

COUNTERS = ("rays_cast", "rays_hit", "samples", "cells_visited", "cells_skipped", "rays_early")
# Counters of every volren TileWork that older records (and synthetic frames) may lack.
OPTIONAL = ("rays_traced", "pixels_interpolated")
TILEWORK_SCALARS = ("tile", "image_shape", "shading_entries")

TRACE_KEYS = ("wmax", "tile", "width", "height", "region_size", "region_xy", "region_split",
              "region_parent", "traced", "samples", "cells_visited", "cells_skipped", "colour")
RULE_KEYS = ("threshold", "compare", "c_reference", "metric")
# The 13-bit normal-code table's computed entries (DESIGN.md 3.1; volren's shading.N_CODES):
# what an adaptive trace, which does not store it, is assumed to have rebuilt.
DEFAULT_SHADING_ENTRIES = 7_938

ACCESS_KEYS = ("acc_addresses", "acc_offsets", "acc_pixel", "acc_write", "acc_samples", "acc_cells_visited",
               "acc_cells_skipped", "acc_layout_name", "acc_layout_base", "acc_layout_bytes",
               "acc_layout_writable", "acc_align", "acc_octree_levels", "acc_width", "acc_height")

"""Page placement: which cluster's memory is the home of each page of the program's data.

The paper (section 3): pages are interleaved round-robin over the clusters in use "as long
as there is enough physical memory in those clusters" (14 MB usable of each cluster's 16 MB).
:func:`page_homes` gives page ``i`` to cluster ``i mod C`` of the ``C`` clusters in use while
they have room; the pages left over spill round-robin to the machine's other clusters (the
head's ~58 MB does not fit in the 4 clusters of P <= 16).  ``one_cluster`` puts every page
on cluster 0, whatever its size: the hot spot that interleaving avoids.  :func:`frame_ids`
gives each page its physical frame's colour (physically indexed caches, :mod:`dashsim.memory`).
"""

from __future__ import annotations

import numpy as np

from .errors import OptionsError


def page_homes(
    total_bytes: int,
    page_bytes: int,
    clusters_in_use: int,
    machine_clusters: int,
    usable_bytes: int,
    one_cluster: bool = False,
) -> np.ndarray:
    """Home cluster of every page, int16 (ceil(total_bytes / page_bytes),).

    Raises ValueError when the data do not fit in the machine's memory.
    """
    if page_bytes < 1 or clusters_in_use < 1 or machine_clusters < clusters_in_use:
        raise OptionsError("page placement: need page_bytes >= 1 and 1 <= clusters in use <= clusters")
    pages = -(-int(total_bytes) // int(page_bytes))
    if one_cluster:
        return np.zeros(pages, np.int16)
    cap = int(usable_bytes) // int(page_bytes)
    C = int(clusters_in_use)
    first = min(pages, C * cap)
    homes = np.empty(pages, np.int16)
    homes[:first] = np.arange(first) % C
    rest = pages - first
    others = int(machine_clusters) - C
    if rest:
        if others < 1 or rest > others * cap:
            raise OptionsError(
                f"{total_bytes} bytes do not fit in the memory of {machine_clusters} clusters "
                f"of {usable_bytes} usable bytes"
            )
        homes[first:] = C + np.arange(rest) % others
    return homes


def frame_ids(page_home: np.ndarray, frames_per_cluster: int, colours: int) -> np.ndarray:
    """Per virtual page (homes ``page_home``, int (pages,)) a page id with its physical
    frame's colour: page ``v`` gets the next free frame of its home cluster ``h``, frame
    ``h * frames_per_cluster + rank`` (``rank``: the pages of ``h`` before ``v``); the id
    is ``j * colours + frame mod colours``, ``j`` numbering the pages of that colour, so
    ids are unique, compact and ``id mod colours == frame mod colours``: int64 (pages,)."""
    hp = np.asarray(page_home, np.int64)
    n = len(hp)
    if not n:
        return np.zeros(0, np.int64)
    order = np.argsort(hp, kind="stable")
    sh = hp[order]
    start = np.searchsorted(sh, sh, side="left")
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n) - start
    if int(rank.max()) >= frames_per_cluster:
        raise OptionsError(f"physical indexing: a cluster holds more than its {frames_per_cluster} frames")
    frame = hp * frames_per_cluster + rank
    colour = frame % colours
    o2 = np.lexsort((frame, colour))
    sc = colour[o2]
    j = np.empty(n, np.int64)
    j[o2] = np.arange(n) - np.searchsorted(sc, sc, side="left")
    return j * colours + colour

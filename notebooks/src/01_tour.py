# %% [markdown]
# # 1. A tour: load, classify, render, rotate, save
#
# The paper's three data sets (its Figures 3-5), nonadaptively and adaptively.  The head and headsmall are resampled from the real CT scan `head-scaleddown2`; the paper's ribonuclease map is replaced by an electron-density map of ubiquitin (`1ubi.pdb`) on the same 300 x 300 x 91 grid.  Everything runs on the shared data (`$VOLREN_DATA`); with `VOLREN_QUICK=1` on small stand-ins.

# %%
import numpy as np
import matplotlib.pyplot as plt
from repro import notebook, tables

st, rec = notebook.start()  # one XLA CPU device per core (before JAX starts), the compilation
# cache, the setting (VOLREN_QUICK=1: CI's small stand-ins), its records

# %% [markdown]
# ## Load and classify
#
# A volume, its transfer function and what classification makes of it: opacity, shading codes and the opacity octree that lets rays leap over empty space.

# %%
from repro.records import scene_of, camera_of, adaptive_options
from volren.volume import dataset

head = st.case("head")
vol = dataset(head.source)
print(vol)
scene = scene_of(head)
op = scene.classified.opacity  # uint8 opacity of the working volume
lv0 = scene.octree.levels[0]  # octree level 0: cells with any opacity
print(
    scene.shape,
    "voxels;",
    f"{np.count_nonzero(op) / op.size:.1%} of voxels non-transparent,",
    f"{lv0.mean():.1%} of octree cells occupied, {len(scene.octree.levels)} levels",
)
fig, ax = plt.subplots(1, 2, figsize=(9, 4))
z = vol.shape[2] // 2
ax[0].imshow(vol.data[:, :, z].T, cmap="gray", origin="lower")
ax[0].set_title(f"CT slice z={z}")
ax[1].imshow(op[:, :, op.shape[2] // 2].T, cmap="magma", origin="lower")
ax[1].set_title("opacity, same slice")
for a in ax:
    a.axis("off")

# %% [markdown]
# ## Render one frame, and compare it with the float64 reference

# %%
from volren import render, render_adaptive
from volren.reference import render_reference
from volren.images import error_stats

cam = camera_of(head)
frame = render(scene, cam)
ref = render_reference(scene, cam)
print(frame.stats if hasattr(frame, "stats") else frame.work.totals())
print("against the float64 reference:", {k: round(v, 4) for k, v in error_stats(frame.rgba, ref).items()})
frame

# %% [markdown]
# ## Rotate
#
# Six views, 30 degrees apart about y, from the same compiled kernel.

# %%
from volren.camera import orthographic

fig, axes = plt.subplots(1, 6, figsize=(15, 2.8))
for k, ax in enumerate(axes):
    f = render(scene, orthographic(scene.shape, 90, -36 + 30 * k))
    ax.imshow(f.srgb8())
    ax.set_title(f"{-36 + 30 * k} deg", fontsize="small")
    ax.axis("off")

# %% [markdown]
# ## Save images
#
# PNG (8-bit sRGB) and OpenEXR (linear float) through OpenImageIO, written atomically; read back to check.

# %%
import tempfile
import pathlib
from volren import write_image
from volren.images import read_image

tmp = pathlib.Path(tempfile.mkdtemp())
write_image(tmp / "head.png", frame.rgba)
write_image(tmp / "head.exr", frame.rgba)
back = read_image(tmp / "head.exr")
print(
    sorted(p.name for p in tmp.iterdir()),
    "EXR round trip max difference:",
    float(np.abs(back[..., :3] - frame.rgba[..., :3]).max()),
)

# %% [markdown]
# ## The three data sets, nonadaptive and adaptive (the paper's Figures 3-5)
#
# Adaptive sampling casts rays at the corners of 4 x 4 regions, subdivides where the corners differ by more than 16 (the C reference's mode: 16 or more), and interpolates the rest.  Bottom row: the pixels actually traced.

# %%
fig, axes = plt.subplots(3, len(st.cases), figsize=(4.2 * len(st.cases), 12.5))
for j, case in enumerate(st.cases):
    s, c = scene_of(case), camera_of(case)
    full = render(s, c)
    ad = render_adaptive(s, c, adaptive=adaptive_options(case))
    t, u = full.work.totals(), ad.work.totals()
    axes[0, j].imshow(full.srgb8())
    axes[0, j].set_title(
        f"{case.label}: nonadaptive\n{t['rays_traced']:,} rays, {t['samples']:,} samples", fontsize="small"
    )
    axes[1, j].imshow(ad.srgb8())
    axes[1, j].set_title(
        f"adaptive: {u['rays_traced']:,} rays, {u['samples']:,} samples\n"
        f"ΔE00 mean {error_stats(ad.rgba, full.rgba)['ciede2000_mean']:.2f} against nonadaptive",
        fontsize="small",
    )
    axes[2, j].imshow(ad.trace.traced, cmap="gray")
    axes[2, j].set_title("traced pixels", fontsize="small")
for a in axes.flat:
    a.axis("off")
plt.tight_layout()

# %% [markdown]
# ## One frame on the simulated DASH
#
# The head's work record (per-tile counts and every ray's memory reads) on 48 processors with task queues and the DASH memory model: which processor traced each tile, and the frame time.

# %%
costs = notebook.fitted_costs(rec)  # (printed)

# %%
r = tables.simulate(rec.work("head", "nonadaptive"), 48, costs=costs)
print(
    f"{r.frame_ms:.0f} ms at 48 processors, speedup {r.speedup:.1f} over the SGI 4D/320; shares",
    {k: round(v, 3) for k, v in r.shares().items()},
)
r.plot_owners()

# %% [markdown]
# # 5. Run time against error
#
# How much speed each optimization buys, and at what error: the sample step, the early-termination cutoff, the octree, adaptive sampling's threshold and region size w_max, and the tile size, each varied from the default.  Error is measured against the float64 reference at step 1/4 that composites every sample; time is the real steady-state frame on this machine and the simulated 48-processor DASH frame.

# %%
import matplotlib.pyplot as plt
from IPython.display import Markdown, display
from repro import notebook

st, rec = notebook.start()  # one XLA CPU device per core (before JAX starts), the compilation
# cache, the setting (VOLREN_QUICK=1: CI's small stand-ins), its records

# %%
from repro import pareto, notes

pts = pareto.sweep(rec, progress=False)
fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
pareto.plot(pts, axes)
# %%
display(Markdown(pareto.markdown(pts)))
display(Markdown(notes.pareto(pts)))

# %% [markdown]
# ## The default against the truth, pixel by pixel

# %%
from volren import render
from volren.images import ciede2000
from repro.records import scene_of, camera_of

case = rec.case(st.pareto_case)
f = render(scene_of(case), camera_of(case))
truth = pareto.truth(rec, case)
de = ciede2000(f.rgba[..., :3], truth[..., :3])
fig, ax = plt.subplots(1, 2, figsize=(9, 4))
ax[0].imshow(f.srgb8())
ax[0].set_title("default")
ax[0].axis("off")
im = ax[1].imshow(de, cmap="viridis")
ax[1].set_title("CIEDE2000 against float64, step 1/4")
ax[1].axis("off")
plt.colorbar(im, ax=ax[1])

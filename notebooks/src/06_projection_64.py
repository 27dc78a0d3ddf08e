# %% [markdown]
# # 6. The paper's projection for 64 processors
#
# The paper expected 4 frames/s on 256^3 voxels and 15 frames/s on 128^3 with the 64-processor DASH: its 48-processor adaptive times (340 and 90 ms) scaled by 48/64.  Here the simulator runs 64 processors (16 clusters) on the head and headsmall as made here and on cubic 256^3 and 128^3 volumes resampled from the CT scan.

# %%
import matplotlib.pyplot as plt
from IPython.display import Markdown, display
from repro import notebook, tables
from repro.rows import markdown

st, rec = notebook.start()  # one XLA CPU device per core (before JAX starts), the compilation
# cache, the setting (VOLREN_QUICK=1: CI's small stand-ins), its records

# %%
costs = notebook.fitted_costs(rec)  # (printed)

# %%
from repro import notes

rp, resp = tables.projection(rec, costs)
display(Markdown(markdown(rp)))
display(Markdown(notes.projection(rp, st)))

# %% [markdown]
# ## Frames per second against processors (adaptive)

# %%
fig, ax = plt.subplots(figsize=(5.5, 4))
names = ["head", "headsmall"] + [c.name for c in st.projection_cases]
for name in names:
    w = rec.work(
        rec.case(name) if name in ("head", "headsmall") else next(c for c in st.projection_cases if c.name == name),
        "adaptive",
    )
    Ps = [p for p in st.P if p >= 8]
    ax.plot(Ps, [1000 / tables.simulate(w, p, costs=costs).frame_ms for p in Ps], "o-", ms=3, label=name)
for key, fps in (("256^3", 4), ("128^3", 15)):
    ax.plot([64], [fps], "k*", ms=9)
    ax.annotate(f"paper {key}", (64, fps), fontsize="x-small", xytext=(-50, 5), textcoords="offset points")
ax.set_xlabel("processors")
ax.set_ylabel("adaptive frames per second")
ax.legend(fontsize="x-small")
ax.grid(alpha=0.3)

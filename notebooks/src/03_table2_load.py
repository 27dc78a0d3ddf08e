# %% [markdown]
# # 3. Table 2: load distribution across 48 processors
#
# Task queues (each processor's own queue, stealing when empty), static interleaved tiles (a sweep of tile sizes; the paper reported the best), static contiguous blocks and one central queue, for both modes; per-processor timelines; which processor traced each tile (the paper's Figure 1); and for adaptive sampling the cost of sharing corner pixels between processors.

# %%
import matplotlib.pyplot as plt
from IPython.display import Markdown, display
from repro import notebook, tables
from repro.rows import markdown, select

st, rec = notebook.start()  # one XLA CPU device per core (before JAX starts), the compilation
# cache, the setting (VOLREN_QUICK=1: CI's small stand-ins), its records

# %%
costs = notebook.fitted_costs(rec)  # (printed)

# %%
from repro import notes

r2, res2 = tables.table2(rec, costs)
display(Markdown(markdown(r2)))
display(Markdown(notes.table2(r2, st)))

# %% [markdown]
# ## Variation against tile size (static interleaved)

# %%
fig, ax = plt.subplots(figsize=(5.5, 3.8))
for mode in ("nonadaptive", "adaptive"):
    pts = [
        (int(r["scheme"].split(":")[1]), r["ours"])
        for r in select(r2, mode=mode, quantity="variation")
        if r["scheme"].startswith("static-interleaved")
    ]
    ax.plot(*zip(*pts), "o-", label=f"static interleaved, {mode}")
    tq = select(r2, mode=mode, scheme="task-queue:8", quantity="variation")[0]["ours"]
    ax.axhline(tq, ls=":", color="C0" if mode == "nonadaptive" else "C1", label=f"task queue 8 x 8, {mode}")
ax.axhline(0.04, color="k", lw=0.6, label="paper: task queue below 4%")
ax.set_xlabel("tile side (pixels)")
ax.set_ylabel("(max - min) / max")
ax.legend(fontsize="x-small")
# %% [markdown]
# ## The paper's Figure 1: who traced which tile

# %%
fig, axes = plt.subplots(2, 3, figsize=(12, 8))
for i, mode in enumerate(("nonadaptive", "adaptive")):
    for ax, s in zip(axes[i], ("task-queue:8", "static-interleaved:8", "static-contiguous:8")):
        res2[mode][s].plot_owners(ax=ax)
        ax.set_title(f"{mode}: {s}", fontsize="small")

# %% [markdown]
# ## Per-processor timelines

# %%
for mode in ("nonadaptive", "adaptive"):
    for s in ("task-queue:8", "static-interleaved:8"):
        res2[mode][s].plot_timeline()
        plt.title(f"{mode}, {s}: {res2[mode][s].frame_ms:.1f} ms")

# %% [markdown]
# ## Adaptive mode: what sharing corner pixels costs each scheme
#
# A region's corner pixels are shared with its neighbours; when a neighbour's owner has not traced a corner yet, the region waits in a queue (wait-queue entries) or, when no other work is left, the processor busy-waits.  Task queues keep neighbouring tiles on one processor; interleaving spreads them, so more corners are shared across processors.

# %%
print(
    f"{'scheme':24s} {'rays':>7s} {'wait-queue':>10s} {'busy waits':>10s} {'busy-wait ms':>12s} {'shared corners':>14s}"
)
for s, r in res2["adaptive"].items():
    d = r.adaptive.summary()
    print(
        f"{s:24s} {d['rays_traced']:7d} {d['wait_queue_entries']:10d} {d['busy_waits']:10d} "
        f"{r.machine.ms(d['busy_wait_cycles']):12.2f} {d['shared_corners']:14d}"
    )

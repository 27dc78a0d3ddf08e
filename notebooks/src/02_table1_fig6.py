# %% [markdown]
# # 2. Table 1 and Fig. 6: rays, samples, time and speedup
#
# Every frame simulated on the DASH model with its memory system (caches, page placement, latencies); speedups against the modelled SGI 4D/320 uniprocessor, as the paper's.  The compute costs are fitted once so that the head's uniprocessor frames take the paper's uniprocessor times; the rest is predicted.

# %%
import matplotlib.pyplot as plt
from IPython.display import Markdown, display
from repro import notebook, tables
from repro.rows import markdown

st, rec = notebook.start()  # one XLA CPU device per core (before JAX starts), the compilation
# cache, the setting (VOLREN_QUICK=1: CI's small stand-ins), its records

# %%
costs = notebook.fitted_costs(rec)  # (printed)

# %% [markdown]
# ## Table 1 (48 processors)

# %%
from repro import notes

r1, res1 = tables.table1(rec, costs)
display(Markdown(markdown(r1)))
display(Markdown(notes.table1(r1, st)))

# %% [markdown]
# ## Fig. 6: speedup against P, both modes, and with the octree off

# %%
r6, curves = tables.fig6(rec, costs)
fig, ax = plt.subplots(figsize=(6.5, 5))
tables.plot_fig6(curves, ax)
# %%
display(Markdown(markdown([r for r in r6 if r["P"] in (8, 16, 32, 48, 64)])))
display(Markdown(notes.fig6(r6, st)))

# %% [markdown]
# ## Where a 48-processor frame's time goes
#
# Compute, memory stall, synchronization and idle for each frame of Table 1.

# %%
for (name, mode), r in res1.items():
    s = r.shares()
    print(
        f"{name:13s} {mode:12s} {r.frame_ms:7.1f} ms  compute {s['compute']:.1%}  stall {s['memory_stall']:.1%}  "
        f"sync {s['sync']:.1%}  idle {s['idle']:.1%}"
    )

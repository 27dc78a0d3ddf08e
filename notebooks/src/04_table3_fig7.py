# %% [markdown]
# # 4. Table 3, caches off, and Fig. 7
#
# Where the time goes on one SGI 4D/320 processor and on 48 DASH processors (CPU utilization, memory overhead, the increase of the summed memory stall over the uniprocessor's, synchronization and idle), the frame without caches, and the temporal locality of a rotation: 10 frames turning 3 degrees each, caches kept from frame to frame against flushed before each.

# %%
from IPython.display import Markdown, display
from repro import notebook, tables
from repro.rows import markdown

st, rec = notebook.start()  # one XLA CPU device per core (before JAX starts), the compilation
# cache, the setting (VOLREN_QUICK=1: CI's small stand-ins), its records

# %%
costs = notebook.fitted_costs(rec)  # (printed)

# %%
from repro import notes

r3, d3 = tables.table3(rec, costs)
display(Markdown(markdown(r3)))
display(Markdown(notes.table3(r3, st)))

# %% [markdown]
# ### Where the stalls come from (48 processors, nonadaptive)
#
# Reads served at each level of the memory system, from the model's counters.

# %%
m = d3["nonadaptive"]["result"].memory
print({k: v for k, v in m.levels().items()} if hasattr(m, "levels") else m)

# %% [markdown]
# ## Fig. 7: interframe cache effects

# %%
r7, series = tables.fig7(rec, costs)
tables.plot_fig7(series)
display(Markdown(markdown(r7)))
display(Markdown(notes.fig7(r7, st)))

"""volren: a JAX volume ray tracer (Nieh & Levoy 1992)."""

"""Readable references for the compiled per-tick chain.

Plain, slow, paper-shaped NumPy code with no caches beyond what the model itself defines and no
fast paths. The compare tests (``tests/equivalence/``) fly or replay recorded episodes
through these and through the kernels in ``vgswarm`` and check that they agree to rounding.
Nothing in ``src/`` imports this package.
"""

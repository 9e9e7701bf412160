"""Unit tests: one module or face of the package at a time, compiled kernels against their oracles."""

"""Plain numpy forms of the compiled kernels and the single environment written out without the engine."""

"""Reference answers to the notebooks' exercises (``solutions=True`` in a notebook's parameters
cell uses them; the tests run the self-checks with them)."""

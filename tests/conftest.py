import os

# Tests are dominated by XLA compile time on a 2-core CPU: the lowest backend optimisation
# level compiles 3-4x faster and runs these small programs about 2x slower.
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import os
import tempfile

# Tests are dominated by XLA compile time on a 2-core CPU: the lowest backend optimisation
# level compiles 3-4x faster and runs these small programs about 2x slower, and XLA:CPU's
# older elemental emitters compile faster than its fusion emitters (a session test: 14 s
# against 21 s; BENCHMARKS.md, "The test suite").
TEST_XLA_FLAGS = "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"
os.environ.setdefault("XLA_FLAGS", TEST_XLA_FLAGS)
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# One persistent compilation cache for the whole run, empty at its start (so a run is as
# cold as CI's), shared by the xdist workers (they inherit the environment set here) and by
# the commands the tests run (the benchmark and the grid search read RND_DAGGER_JAX_CACHE):
# a program that several tests compile alike is compiled once.
if "RND_DAGGER_JAX_CACHE" not in os.environ:
    os.environ["RND_DAGGER_JAX_CACHE"] = tempfile.mkdtemp(prefix="rnd_dagger_jax_tests_xla_")

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["RND_DAGGER_JAX_CACHE"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

# How long benchmark.build_programs takes for the paper preset, per env's Program. Run from
# the repository root: PYTHONPATH=. python THIS
import time
t=time.perf_counter()
import jax
from experiments import benchmark
t1=time.perf_counter()
args = benchmark.parse_args(["--preset", "paper", "--out", "/tmp/bp-out"], gpu_present=True)
run = benchmark.run_descriptor(args)
t2=time.perf_counter()
import time as T
orig = benchmark.Program.__init__
def timed(self, env, *a, **k):
    s=T.perf_counter(); orig(self, env, *a, **k); print(env, "Program", round(T.perf_counter()-s,2))
benchmark.Program.__init__ = timed
ps = benchmark.build_programs(args, run)
t3=time.perf_counter()
print(f"imports {t1-t:.1f} parse {t2-t1:.1f} build {t3-t2:.1f}")

# How long jax.eval_shape of a program's init takes, and init.trace after it (a cache hit or a
# second trace?), on RaceCar's quick program. Run from the repository root: PYTHONPATH=. python THIS
import time, sys, jax
from experiments import benchmark
args = benchmark.parse_args(["--envs", "racecar", "--preset", "quick", "--out", "/tmp/sp-out"], gpu_present=False)
run = benchmark.run_descriptor(args)
p = [q for q in benchmark.build_programs(args, run) if isinstance(q, benchmark.Program)][0]
init, step = p.seeds.compile(*benchmark.over_methods(p.session, args.method_axis, p.shared_fit, p.lanes, args.fits))
t = time.perf_counter(); sh = jax.eval_shape(init, p.hp_in, p.keys_in); t1 = time.perf_counter()
tr = init.trace(p.hp_in, p.keys_in); t2 = time.perf_counter()
tr.lower(); t3 = time.perf_counter()
print(f"eval_shape {t1-t:.2f} s, trace after it {t2-t1:.2f} s, lower {t3-t2:.2f} s")
print(jax.tree.structure(sh) == jax.tree.structure(tr.out_info), jax.tree.map(lambda a,b: a.shape==b.shape and a.dtype==b.dtype, sh, tr.out_info) == jax.tree.map(lambda a: True, sh))

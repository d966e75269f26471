"""Throwaway (session 34): SessionCheckpointer.save's blocked time on a Maze-paper-sized state (CPU). Arg: seconds between saves."""
import sys, time, tempfile, pathlib, shutil
import jax, jax.numpy as jnp, numpy as np
from rnd_dagger_jax import buffer as buffer_lib
from experiments.runner import checkpoint
L, S = 6, 8
C, od, ad, rd = 29600, 137, 5, 411
P = 38e6  # policy floats x3 (params, mu, nu): Maze ~ 170 MB
class St:  # a plain pytree: a Buffer and a blob of params
    pass
def state(count):
    buf = buffer_lib.Buffer(obs=jnp.ones((L, S, C, od)), action=jnp.ones((L, S, C, ad)),
                            rnd_input=jnp.ones((L, S, C, rd)), episode=jnp.ones((L, S, C), jnp.int32),
                            t=jnp.ones((L, S, C), jnp.int32), count=jnp.full((L, S), count, jnp.int32))
    return {"buffer": buf, "params": jnp.ones((int(P // 4 // 3 * 3),))}
# SessionCheckpointer reads state.buffer: wrap in a struct
from flax import struct
@struct.dataclass
class S_:
    buffer: buffer_lib.Buffer
    params: jax.Array
d = pathlib.Path(tempfile.mkdtemp(dir="/tmp"))
ck = checkpoint.SessionCheckpointer(d / "ck", {"x": 1})
for i in range(11):
    st = S_(**state(9600 + 2000 * i)); jax.block_until_ready(st)
    t0 = time.perf_counter(); ck.save(i, st, [{}]); t1 = time.perf_counter()
    time.sleep(float(sys.argv[1]) if len(sys.argv) > 1 else 4.0)  # a round
    print(f"save {i}: blocked {t1 - t0:.3f} s", flush=True)
t0 = time.perf_counter(); ck.wait(); print(f"final wait {time.perf_counter() - t0:.3f}; blocked_s {ck.blocked_s:.2f}")
print(sum(f.stat().st_size for f in d.rglob("*") if f.is_file()) / 1e6, "MB on disk")
shutil.rmtree(d)

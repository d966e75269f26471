"""Throwaway: the library's bc.train vmapped over lanes, 16,000 valid rows a lane, HalfCheetah sizes."""
import sys, json
import jax, jax.numpy as jnp
from rnd_dagger_jax import networks, bc, buffer as buffer_lib, normalize, spaces
from experiments.tools import floors

net = networks.policy_network((256, 256), 6); space = spaces.Box(6)
U, B, R = 250, 256, 16000
def prog(n):
    def f(key):
        kb, kp, ks = jax.random.split(key, 3)
        def lane(kb, kp, ks):
            buf = buffer_lib.init(R, 17, 6, 0)
            buf = buf.replace(obs=jax.random.normal(kb, (R, 17)), count=jnp.int32(R))
            st = bc.init_members(net, kp, 17, 1, 1e-3)
            stats = normalize.compute_stats(buf.obs, buf.count)
            return bc.train(net, space, st, buf, stats, ks, U, B)[0].params
        return jax.vmap(lane)(*(jax.random.split(k, n) for k in (kb, kp, ks)))
    return f
res = {}
for n in [int(a) for a in sys.argv[1].split(",")]:
    t = floors.timed(jax.jit(prog(n)), jax.random.key(3))[2]
    res[n] = t
    print(f"bc.train vmap {n}: {t:.3f} s, {t/n*1e3:.1f} ms a lane", flush=True)
print(json.dumps(res))

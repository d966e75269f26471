"""Throwaway: is BC's per-lane cost on the CPU superlinear in lanes, and do groups help?"""
import sys, time, json
import jax, jax.numpy as jnp, optax
from rnd_dagger_jax import networks
from experiments.tools import floors

net = networks.policy_network((256, 256), 6)
U, B = 250, 256
res = {}
for n in [int(a) for a in sys.argv[1].split(",")]:
    fit = floors.fit_program(net, 17, 6, n, 1e-3, U, B)
    t = floors.timed(jax.jit(fit), jax.random.key(3))[2]
    res[f"vmap{n}"] = t
    print(f"vmap {n}: {t:.3f} s, {t/n*1e3:.1f} ms a lane", flush=True)
for n, g in [tuple(int(x) for x in a.split("/")) for a in sys.argv[2].split(",")] if len(sys.argv) > 2 else []:
    fit = floors.fit_program(net, 17, 6, g, 1e-3, U, B)
    def grouped(key):
        return jax.lax.map(fit, jax.random.split(key, n // g))
    t = floors.timed(jax.jit(grouped), jax.random.key(3))[2]
    res[f"map{n}/{g}"] = t
    print(f"{n} lanes in groups of {g}: {t:.3f} s, {t/n*1e3:.1f} ms a lane", flush=True)
print(json.dumps(res))

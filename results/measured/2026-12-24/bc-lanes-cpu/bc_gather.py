"""Throwaway: the bare BC loop with each lane's minibatch gathered from its own 16,000-row buffer."""
import sys, json
import jax, jax.numpy as jnp, optax
from rnd_dagger_jax import networks
from experiments.tools import floors

net = networks.policy_network((256, 256), 6)
U, B, R = 250, 256, 16000
opt = optax.adam(1e-3)

def fit_program(n):
    def fit(key):
        kb, kp, ks = jax.random.split(key, 3)
        obs = jax.random.normal(kb, (n, R, 17)); act = jnp.zeros((n, R, 6))
        params = jax.vmap(lambda k: net.init(k, obs[0, 0]))(jax.random.split(kp, n))
        def step(c, k):
            p, o = c
            idx = jax.vmap(lambda kk: jax.random.randint(kk, (B,), 0, R))(jax.random.split(k, n))
            x = jax.vmap(lambda b, i: b[i])(obs, idx); y = jax.vmap(lambda b, i: b[i])(act, idx)
            g = jax.vmap(jax.grad(lambda q, x, y: jnp.mean((net.apply(q, x) - y) ** 2)))(p, x, y)
            u, o = jax.vmap(opt.update)(g, o, p)
            return (optax.apply_updates(p, u), o), None
        (p, _), _ = jax.lax.scan(step, (params, jax.vmap(opt.init)(params)), jax.random.split(ks, U))
        return p
    return fit
res = {}
for n in [int(a) for a in sys.argv[1].split(",")]:
    t = floors.timed(jax.jit(fit_program(n)), jax.random.key(3))[2]
    res[n] = t
    print(f"gather vmap {n}: {t:.3f} s, {t/n*1e3:.1f} ms a lane", flush=True)
print(json.dumps(res))

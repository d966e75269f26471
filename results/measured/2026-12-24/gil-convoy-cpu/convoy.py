"""Throwaway: the GIL convoy: eager jax ops in the main thread while another thread runs Python."""
import sys, threading, time
import jax, jax.numpy as jnp, numpy as np
sw = float(sys.argv[1]) if len(sys.argv) > 1 else None
if sw: sys.setswitchinterval(sw)
leaves = [jnp.ones((6, 8, 3 + i)) for i in range(60)]
stop = threading.Event()
def hog():
    x = 0
    while not stop.is_set():
        for i in range(10000): x += i * i
def work(tag, k):
    t = time.perf_counter()
    out = [np.asarray(l[k]) for l in leaves]  # eager gathers, new index each call: compiles once per shape
    m = jax.device_get(leaves)
    return time.perf_counter() - t
work("warm", 0)
print("alone (cached):", round(work("a", 1), 3))
th = threading.Thread(target=hog); th.start(); time.sleep(0.2)
print("with a Python thread (cached):", round(work("b", 2), 3))
stop.set(); th.join()

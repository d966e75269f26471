"""Sharding a vmapped axis (seeds, grid points) over devices with JAX's own sharding.

One recipe serves every batched axis whose lanes never interact (seeds, grid points):

1. ``mesh = make_mesh(n)`` over the first ``n`` of ``jax.devices()`` (global in
   multi-process runs);
2. ``padded, n_real = pad_axis(tree, n_shards(mesh))`` repeats the last real lane so that
   the axis splits evenly; ``unpad_axis(out, n_real)`` drops the copies again;
3. ``shard_axis(padded, mesh)`` puts the axis on the mesh (other axes replicated) and
   ``replicate(tree, mesh)`` copies unbatched inputs to every device;
4. ``shard_batched(fn, mesh, in_axes, out_axes)`` compiles a batched ``fn`` (a ``vmap``, or
   nested ``vmap``\\ s) as ``jit(shard_map(fn))``: every device runs ``fn`` on its own lanes,
   with no communication between devices, and the outputs stay sharded for the next call;
5. ``fetch(tree)`` brings results to the host (``process_allgather`` in multi-process runs).

``sharded_run_seeds`` is ``run_seeds`` built from these steps. ``initialize_distributed``
starts a multi-process run (one process per host or per GPU; CPU processes over gloo).
"""

from __future__ import annotations

import functools
import inspect
import warnings
from typing import Any, Callable, Optional, Sequence, Tuple, Union

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AxisName = Union[str, Tuple[str, ...], None]


# --------------------------------------------------------------------------- processes

def initialize_distributed(coordinator_address: str, num_processes: int, process_id: int,
                           local_device_ids: Optional[Sequence[int]] = None) -> None:
    """``jax.distributed.initialize`` for a run of ``num_processes`` processes.

    Call it in every process before anything else touches JAX. ``coordinator_address`` is
    ``"host:port"`` of process 0; ``local_device_ids`` restricts a process to some of its
    host's GPUs (one process per GPU). CPU processes use gloo collectives.
    """
    if not isinstance(num_processes, int) or num_processes < 1:
        raise ValueError(f"num_processes = {num_processes!r} is invalid; allowed: an int >= 1")
    if not isinstance(process_id, int) or not 0 <= process_id < num_processes:
        raise ValueError(f"process_id = {process_id!r} is invalid; allowed: 0..{num_processes - 1}")
    try:  # CPU collectives across processes need an implementation (default 'none' in old jax)
        if jax.config.jax_cpu_collectives_implementation in (None, "", "none"):
            jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except AttributeError:
        pass
    jax.distributed.initialize(coordinator_address=coordinator_address, num_processes=num_processes,
                               process_id=process_id, local_device_ids=local_device_ids)


def is_main_process() -> bool:
    """True in process 0 (the one that should print and write files)."""
    return jax.process_index() == 0


# --------------------------------------------------------------------------- mesh

def make_mesh(n_devices: Optional[int] = None, axis_name: str = "batch") -> Mesh:
    """A 1-D mesh over the first ``n_devices`` of ``jax.devices()`` (all by default)."""
    devices = jax.devices()
    n = len(devices) if n_devices is None else n_devices
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= len(devices):
        raise ValueError(f"n_devices = {n_devices!r} is invalid; allowed: 1..{len(devices)} "
                         f"(devices visible: {len(devices)})")
    return Mesh(np.asarray(devices[: int(n)]), (axis_name,))


def _axis_name(mesh: Mesh, axis_name: AxisName):
    if axis_name is None:
        names = tuple(mesh.axis_names)
        return names[0] if len(names) == 1 else names
    return axis_name


def n_shards(mesh: Mesh, axis_name: AxisName = None) -> int:
    """How many pieces the batched axis is split into (all mesh axes by default)."""
    name = _axis_name(mesh, axis_name)
    names = name if isinstance(name, tuple) else (name,)
    return int(np.prod([mesh.shape[a] for a in names]))


def axis_spec(axis: Optional[int], mesh: Mesh, axis_name: AxisName = None) -> PartitionSpec:
    """``PartitionSpec`` putting array axis ``axis`` on the mesh (``None``: replicated)."""
    if axis is None:
        return PartitionSpec()
    if not isinstance(axis, int) or axis < 0:
        raise ValueError(f"axis = {axis!r} is invalid; allowed: an int >= 0 or None")
    return PartitionSpec(*([None] * axis), _axis_name(mesh, axis_name))


# --------------------------------------------------------------------------- padding

def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _axis_size(tree, axis: int) -> int:
    sizes = {int(np.shape(x)[axis]) if np.ndim(x) > axis else None for x in jax.tree.leaves(tree)}
    if not sizes:
        raise ValueError("the tree has no array leaves")
    if None in sizes or len(sizes) != 1:
        raise ValueError(f"every leaf must have the same size along axis {axis}; got sizes "
                         f"{sorted(s for s in sizes if s is not None)}"
                         + (" and leaves without that axis" if None in sizes else ""))
    return sizes.pop()


def pad_axis(tree, n_multiple: int, axis: int = 0):
    """Pad every leaf along ``axis`` to a multiple of ``n_multiple`` by repeating the last
    real entry (typed PRNG keys too). Returns ``(padded_tree, n_real)``."""
    if not isinstance(n_multiple, int) or n_multiple < 1:
        raise ValueError(f"n_multiple = {n_multiple!r} is invalid; allowed: an int >= 1")
    n_real = _axis_size(tree, axis)
    if n_real == 0:
        raise ValueError(f"axis {axis} is empty; allowed: at least one entry to repeat")
    n_pad = -n_real % n_multiple
    if n_pad == 0:
        return tree, n_real
    index = np.concatenate([np.arange(n_real), np.full(n_pad, n_real - 1)])
    take = lambda x: np.take(x, index, axis=axis) if isinstance(x, np.ndarray) else jnp.take(x, index, axis=axis)
    return jax.tree.map(take, tree), n_real


def unpad_axis(tree, n_real: int, axis: int = 0):
    """The first ``n_real`` entries of every leaf along ``axis`` (undoes ``pad_axis``).

    Meant for host values (``fetch`` first): slicing an array sharded along ``axis`` to an
    uneven size would gather it onto every device.
    """
    def cut(x):
        if np.shape(x)[axis] == n_real:
            return x
        if isinstance(x, np.ndarray):
            return x[(slice(None),) * axis + (slice(0, n_real),)]
        return jax.lax.slice_in_dim(x, 0, n_real, axis=axis)
    return jax.tree.map(cut, tree)


# --------------------------------------------------------------------------- placement

def _put(x, sharding: NamedSharding):
    """One leaf as a global array with ``sharding``: from its host value (the same on every
    process), or resharded if it already is a jax.Array."""
    if isinstance(x, jax.Array):
        if x.sharding.is_equivalent_to(sharding, x.ndim):
            return x
        if not x.is_fully_addressable:  # a global array of a multi-process run
            return jax.jit(lambda a: a, out_shardings=sharding)(x)
        if jax.process_count() == 1:
            return jax.device_put(x, sharding)
    if _is_key(x):
        impl = jax.random.key_impl(x)
        data = _put(jax.random.key_data(x), sharding)
        return jax.random.wrap_key_data(data, impl=impl)
    host = np.asarray(x)
    # Every process builds only its own devices' shards, each from its copy of the value.
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def shard_axis(tree, mesh: Mesh, axis: int = 0, axis_name: AxisName = None):
    """Place ``tree`` with array axis ``axis`` split over the mesh, other axes replicated.

    The axis must split evenly (see ``pad_axis``). Host values must be the same on every
    process: each process builds the shards of its own devices from its copy.
    """
    shards = n_shards(mesh, axis_name)
    size = _axis_size(tree, axis)
    if size % shards:
        raise ValueError(f"axis {axis} has {size} entries, not a multiple of the {shards} "
                         "devices; pad it first with pad_axis(tree, n_shards(mesh))")
    sharding = NamedSharding(mesh, axis_spec(axis, mesh, axis_name))
    return jax.tree.map(lambda x: _put(x, sharding), tree)


def replicate(tree, mesh: Mesh):
    """Place ``tree`` whole on every device of the mesh."""
    sharding = NamedSharding(mesh, PartitionSpec())
    return jax.tree.map(lambda x: _put(x, sharding), tree)


def fetch(tree):
    """Every leaf as a host numpy array (typed keys stay keys, on the local default device).

    In a multi-process run every process must call it: arrays spread over processes are
    gathered with ``process_allgather``, and every process gets the whole value.
    """
    def one(x):
        if _is_key(x):
            return jax.random.wrap_key_data(one(jax.random.key_data(x)), impl=jax.random.key_impl(x))
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            from jax.experimental import multihost_utils
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(x)
    return jax.tree.map(one, tree)


# --------------------------------------------------------------------------- compiling

def _shard_map(fn, mesh: Mesh, in_specs, out_specs):
    """``shard_map`` across jax versions, without the replication check (the lanes of a
    vmapped session never communicate, and some primitives lack replication rules)."""
    if hasattr(jax, "shard_map"):
        params = inspect.signature(jax.shard_map).parameters
        check = {"check_vma": False} if "check_vma" in params else {"check_rep": False}
        return jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs, **check)
    from jax.experimental.shard_map import shard_map
    return shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_rep=False)


def shard_batched(fn: Callable, mesh: Mesh, in_axes: Sequence[Optional[int]], out_axes: Any = 0,
                  donate_argnums: Union[int, Sequence[int]] = (), axis_name: AxisName = None) -> Callable:
    """Compile a batched ``fn`` with its batch axis split over the mesh.

    ``fn`` takes positional arguments and must treat the lanes of the batch axis
    independently (a ``vmap``; ``vmap`` of ``vmap`` for a grid of seeds). ``in_axes[i]`` is
    the batch axis of every leaf of argument ``i`` (``None``: replicated); ``out_axes`` the
    batch axis of every output leaf (an int, or a pytree prefix of the outputs). Returns
    ``jit(shard_map(fn))`` with matching in/out shardings: each device runs ``fn`` on its
    own lanes, nothing is communicated, and the outputs come back sharded, ready to be
    passed in again (``donate_argnums`` donates them). Inputs must already be placed
    (``shard_axis`` / ``replicate``) with batch sizes divisible by ``n_shards(mesh)``.
    """
    in_specs = tuple(axis_spec(a, mesh, axis_name) for a in in_axes)
    out_specs = jax.tree.map(lambda a: axis_spec(a, mesh, axis_name), out_axes,
                             is_leaf=lambda a: a is None)
    named = lambda spec: NamedSharding(mesh, spec)
    is_spec = lambda s: isinstance(s, PartitionSpec)
    return jax.jit(_shard_map(fn, mesh, in_specs, out_specs),
                   in_shardings=tuple(named(s) for s in in_specs),
                   out_shardings=jax.tree.map(named, out_specs, is_leaf=is_spec),
                   donate_argnums=donate_argnums)


def sharded_session_steps(session, mesh: Mesh, hp_axis: Optional[int] = None,
                          axis_name: AxisName = None):
    """The compiled ``(init, step)`` of ``sharded_run_seeds``, cached per session and mesh.

    ``init(hp, keys) -> (state, metrics)`` and ``step(hp, state) -> (state, metrics)``
    (state donated) take placed inputs (``replicate(hp)`` or ``shard_axis(hp, mesh,
    hp_axis)``, ``shard_axis(keys, mesh)``) and return sharded outputs, seeds first.
    """
    return _session_steps(session.init, session.iterate, mesh, hp_axis, axis_name)


@functools.lru_cache(maxsize=32)
def _session_steps(init_fn, iterate_fn, mesh, hp_axis, axis_name):
    init = shard_batched(jax.vmap(init_fn, in_axes=(hp_axis, 0)), mesh, (hp_axis, 0),
                         axis_name=axis_name)
    step = shard_batched(jax.vmap(iterate_fn, in_axes=(hp_axis, 0)), mesh, (hp_axis, 0),
                         donate_argnums=(1,), axis_name=axis_name)
    return init, step


# --------------------------------------------------------------------------- sessions

def sharded_run_seeds(session, hp, keys, mesh: Mesh,
                      callback: Optional[Callable[[int, Any, Any], None]] = None,
                      state: Any = None, start_iteration: int = 0, hp_axis: Optional[int] = None,
                      unpad_state: bool = True):
    """``rnd_dagger_jax.session.run_seeds`` with the seed axis split over ``mesh``.

    Seeds are padded to a multiple of ``n_shards(mesh)`` with copies of the last seed; the
    state stays on the devices, sharded and donated, across iterations. ``hp_axis``: ``None``
    shares ``hp`` between seeds; an int gives seed ``i`` the entry ``i`` of ``hp`` along
    that axis (a grid flattened into lanes, padded and sharded like the keys).

    Returns ``(state, metrics)`` with exactly ``len(keys)`` seeds: the per-iteration metrics
    as host numpy arrays (the same in every process), and the final state as host numpy
    arrays (typed keys stay keys), or, with ``unpad_state=False``, the padded sharded state
    left on the devices (its first ``len(keys)`` seeds are the real ones).
    ``callback(i, state, metrics)`` gets the unpadded numpy metrics and the PADDED sharded
    state (no copy; the next iteration donates it: fetch what you keep). ``state`` resumes
    from a returned state, padded or not. In a multi-process run every process calls this
    with the same arguments.
    """
    from rnd_dagger_jax import session as session_lib
    from rnd_dagger_jax.config import ANY, HyperParams, SessionConfig, validate_hyperparams, validate_triggers
    session_lib.check_keys(keys, "sharded_run_seeds")
    cfg = session.cfg
    checked = isinstance(hp, HyperParams) and isinstance(cfg, SessionConfig)  # else a duck-typed session
    if checked:  # as run_seeds checks: one point (hp_axis None) or one entry per seed
        if hp_axis is None:
            session_lib.check_point(hp, "sharded_run_seeds")
        validate_hyperparams(hp, any_method=cfg.method == ANY, any_methods=cfg.any_methods)
        validate_triggers(hp, cfg.method, cfg.zero_factor)
    shards = n_shards(mesh)
    keys, n_real = pad_axis(keys, shards)
    if hp_axis is None:
        hp_placed = replicate(hp, mesh)
    else:
        n_hp = _axis_size(hp, hp_axis)
        if n_hp != n_real:
            raise ValueError(f"hp has {n_hp} entries along hp_axis = {hp_axis}; allowed: one "
                             f"per seed ({n_real})")
        hp_placed = shard_axis(pad_axis(hp, shards, hp_axis)[0], mesh, hp_axis)
    init, step = sharded_session_steps(session, mesh, hp_axis)
    history = []
    if state is None:
        state, m = init(hp_placed, shard_axis(keys, mesh))
        history.append(unpad_axis(fetch(m), n_real))
        if callback is not None:
            callback(0, state, history[-1])
        start_iteration = 0
    else:
        n_state, n_padded = _axis_size(state, 0), _axis_size(keys, 0)
        if n_state < n_real:
            raise ValueError(f"state has {n_state} seeds; allowed: at least len(keys) = {n_real}")
        if n_state not in (n_real, n_padded):  # padded for another device count
            state = unpad_axis(fetch(state), n_real)
        state = shard_axis(pad_axis(state, shards)[0], mesh)
    for i in range(start_iteration, session.cfg.n_iterations):
        state, m = step(hp_placed, state)
        history.append(unpad_axis(fetch(m), n_real))
        if checked and hp_axis is None:  # the same round warnings as run_seeds
            for msg in session_lib.round_warnings(i + 1, cfg, hp, history[-1]):
                warnings.warn(msg, RuntimeWarning, stacklevel=2)
        if callback is not None:
            callback(i + 1, state, history[-1])
    if unpad_state:
        state = unpad_axis(fetch(state), n_real)
    return state, history

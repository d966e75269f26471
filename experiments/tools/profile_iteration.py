"""Where one benchmark round's time goes: collection, learning, evaluation.

    python -m experiments.tools.profile_iteration --env racecar --preset quick

Builds the benchmark's program for ``--methods`` (one ``method="any"`` session over methods
and ``--seeds`` seeds, as ``experiments.benchmark`` does: its ``init`` and ``iterate`` from
``benchmark.over_methods``, the first fit shared where the lanes fit alike, the methods
vmapped or, with ``--method-axis map`` as the benchmark runs them on a CPU, mapped one
after another with ``SessionConfig.method_branches``), runs ``init``, then times, each
compiled on its own and run twice (the second run is the figure):
- ``iterate``: one whole round (collect T samples, refit BC and RND, thresholds, evaluate);
- ``collect``: the round's collection alone (each lane's quota as ``iterate`` sets it), the
  rows' writes into D included (it returns the buffer, so XLA cannot drop them);
- ``evaluate``: the evaluation of the current learners alone.
Learning (BC, RND, thresholds) is what is left: ``iterate - collect - evaluate``.

``--floors`` adds each phase's floor at the same batch, timed the same way (issue 20):
- collection and evaluation: the env's bare batched step (``Rollout.step_batch``, the env's
  own solver options, zero actions) in a ``lax.scan``, as many steps at the same batch as
  the phase ran (collection: every lane steps until the round's slowest lane is done, so the
  executed frames are ``max frames x lanes x B``; the labelled-only count is printed too);
- learning: a bare jitted optax loop (Adam, the same learning rate) training the same policy
  MLP (all members) at the same batch for the same number of steps on a fixed array, and,
  where the program trains RND, the same for the RND predictor; thresholds and statistics
  have no floor of their own and stay in the session's side.
The ratio phase / floor says how far each half is from what its raw work costs. The floors
are those of the vmapped program, so ``--floors`` goes with ``--method-axis vmap`` only.
With ``--programs per-env`` (any methods in one program, as the benchmark runs them on an
accelerator) and ``--fits every`` every lane fits Ensemble-DAgger's N policies and, with
RND-DAgger in the program, an RND predictor; the fits their methods read are counted
(``fit_counts``), and learning is also set against a bare loop of those alone. With
``--fits read`` (the benchmark's default, ``Session.iterate_rows``) the round fits only those.

Learning is then broken down, each part compiled and timed alone on the collected state
(every lane, vmapped): ``Session.learn`` (statistics, BC, RND, thresholds), and the BC and
RND fits the session itself builds (``Session.fit_parts``: ``bc.train`` / ``rnd.train`` on the
buffer, minibatches gathered from D, normalised, the optimizer's clipping). What is left of learning
after ``learn`` is the round's own bookkeeping around it (the buffer's append, counters,
metrics); ``learn`` less the two fits is the statistics' and thresholds' passes over D.

``--collect-parts`` times the collection returning one of its outputs at a time (the counts,
the counters, the carry, each field of D): XLA drops what a program does not return, so the
differences say which rows' fields cost the collection its time (BENCHMARKS.md, "Against
the floors: the collection's writes into D").
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments.runner import cli, presets
from experiments.tools.floors import action_shape, bare_fit, bare_steps, timed
from rnd_dagger_jax import gates, seed_keys
from rnd_dagger_jax.config import ANY
from rnd_dagger_jax.session import learner_of

SINGLE = ("bc", "dagger", "lazy_dagger", "hg_dagger", "rnd_dagger")


def parse_args(argv):
    ap = cli.parser(__doc__, seeds=8)
    ap.add_argument("--methods", default=",".join(SINGLE))
    ap.add_argument("--floors", action="store_true",
                    help="also time each phase's floor (bare env step, bare optax loop)")
    ap.add_argument("--collect-parts", action="store_true",
                    help="also time the collection returning each of its outputs alone (which of D's "
                         "rows' fields costs the time)")
    ap.add_argument("--trace", default=None, metavar="DIR",
                    help="also run the round, its collection and its evaluation once each under "
                         "jax.profiler.trace (into DIR/<phase>) and print where their device time "
                         "goes (experiments.tools.kernel_trace)")
    ap.add_argument("--unroll", type=int, default=1,
                    help="SessionConfig.scan_unroll: the collection's chunk scan and the evaluation's "
                         "unrolled this many steps (default 1)")
    ap.add_argument("--programs", default="split",
                    help="with --method-axis vmap: split (default: the single-policy methods, or "
                         "Ensemble-DAgger alone) or per-env (any methods in one program, every lane "
                         "fitting Ensemble-DAgger's N policies: the benchmark's accelerator default)")
    ap.add_argument("--fits", default="read",
                    help="with --method-axis vmap, a round's fits as the benchmark's --fits: read (each "
                         "over the lanes whose methods read it; default) or every (every lane fits "
                         "every member and the RND predictor)")
    ap.add_argument("--method-axis", default="vmap",
                    help="the program's methods side by side (vmap, default) or one after another "
                         "(map, the benchmark's CPU default)")
    args = ap.parse_args(argv)
    cli.check_choice("--method-axis", args.method_axis, ("vmap", "map"))
    cli.check_choice("--fits", args.fits, ("read", "every"))
    if args.floors and args.method_axis != "vmap":
        raise ValueError("--floors: allowed with --method-axis vmap only (the floors are the vmapped program's)")
    cli.check_choice("--env", args.env, presets.ENVS + presets.TEST_ENVS)
    cli.check_choice("--preset", args.preset, presets.PRESETS)
    cli.check_choice("--programs", args.programs, presets.PROGRAMS)
    args.methods = args.methods.split(",")
    # mapped, Ensemble-DAgger joins the others' program, as in the benchmark's per-env program
    groups = presets.method_groups(args.methods, "per-env" if args.method_axis == "map" else args.programs)
    bad = [m for m in args.methods if m not in presets.METHODS or m == "expert"]
    if bad or len(groups) != 1:
        raise ValueError(f"--methods: {', '.join(bad) or ','.join(args.methods)} not allowed; allowed: "
                         f"any of {', '.join(SINGLE)}, or ensemble_dagger alone (one compiled program), "
                         "or any of them with --programs per-env")
    cli.check_positive("--seeds", args.seeds)
    cli.check_positive("--unroll", args.unroll)
    cli.check_seed(args.seed)
    return args


def main(argv=None) -> int:
    return cli.main(parse_args, profile, argv)


def profile(args) -> int:
    from experiments import benchmark
    from rnd_dagger_jax.session import shares_first_fit
    mapped = args.method_axis == "map"
    cfg, hp, session = presets.method_session(args.env, args.methods, args.preset,
                                              {"method_branches": mapped, "scan_unroll": args.unroll})
    ro = session.rollout

    def collect_returning(pick):
        """The collection of ``iterate``, alone, returning the round's counts and
        ``pick(carry, buffer, counters)``: what it does not return XLA drops from the program."""
        def collect(hp_m, s):
            beta = hp_m.beta0 ** s.iteration.astype(jnp.float32)
            quota = jnp.where(gates.prop(ANY, "collects", hp_m), cfg.samples_per_iteration, 0).astype(jnp.int32)
            carry, buf, counters, r = ro.collect_round(ANY, hp_m, learner_of(s), beta, s.carry, s.buffer,
                                                       s.counters, quota, cfg.step_cap,
                                                       max_quota=cfg.samples_per_iteration)[:4]
            return r.steps, r.episodes_started, pick(carry, buf, counters)
        return collect

    # everything returned: without the buffer, the rows' writes into D are not timed
    # (2026-12-23: collection read 1.9 s of a 22.5 s round, 10.6 s with them)
    collect = collect_returning(lambda *outs: outs)

    def evaluate(hp_m, s):
        return ro.evaluate(ro.policy_act_fn(learner_of(s), ANY, hp_m), s.key)

    def both(f):  # [methods, seeds]: methods vmapped or mapped (``benchmark.over_methods``)
        seeds = jax.vmap(f, in_axes=(None, 0))
        if mapped:
            return jax.jit(lambda h, s: jax.lax.map(lambda a: seeds(*a), (h, s)))
        return jax.jit(jax.vmap(seeds, in_axes=(0, 0)))
    batched_init, batched_step = benchmark.over_methods(session, args.method_axis, shares_first_fit(hp),
                                                        args.methods, args.fits)
    (state, _), init_first, init_s = timed(jax.jit(batched_init), hp, seed_keys(0, args.seeds, first=args.seed))
    rows = {"init (D0, first fit, evaluation)": (init_first, init_s)}
    programs = {"iterate (one round)": jax.jit(batched_step), "collect": both(collect), "evaluate": both(evaluate)}
    _, *rows["iterate (one round)"] = timed(programs["iterate (one round)"], hp, state)
    (steps, episodes, _), *rows["collect"] = timed(programs["collect"], hp, state)
    _, *rows["evaluate"] = timed(programs["evaluate"], hp, state)
    learn = rows["iterate (one round)"][1] - rows["collect"][1] - rows["evaluate"][1]

    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}; {args.env} preset {args.preset}, "
          f"methods {','.join(args.methods)}, {args.seeds} seeds, scan unroll {cfg.scan_unroll}; collection frames per lane "
          f"(method x seed, max): {int(np.max(steps))}; methods "
          + ("mapped" if mapped else f"vmapped, fits: {args.fits}"))
    print("| phase | first call, compile included (s) | run (s) | share of the round |")
    print("|---|---:|---:|---:|")
    it = rows["iterate (one round)"][1]
    for name, (first, run) in rows.items():
        share = f"{run / it:.0%}" if name in ("collect", "evaluate", "iterate (one round)") else ""
        print(f"| {name} | {first:.1f} | {run:.2f} | {share} |")
    print(f"| learning (iterate - collect - evaluate) | | {learn:.2f} | {learn / it:.0%} |")
    if args.floors:
        floors(args, cfg, hp, session, state, np.asarray(steps), np.asarray(episodes), rows, learn)
    if args.collect_parts:
        print("\ncollection returning one of its outputs (the rest dropped by XLA): what each costs")
        print("| returns | run (s) |")
        print("|---|---:|")
        parts = [("the counts alone", lambda c, b, k: ()), ("the counters", lambda c, b, k: k),
                 ("the carry", lambda c, b, k: c)] + [
                     (f"D's {name}", lambda c, b, k, name=name: getattr(b, name))
                     for name in ("count", "obs", "action", "rnd_input", "episode", "t")]
        for name, pick in parts:
            print(f"| {name} | {timed(both(collect_returning(pick)), hp, state)[2]:.3g} |")
        print(f"| everything | {rows['collect'][1]:.3g} |")
    if args.trace:
        from experiments.tools import kernel_trace
        seq = {"collect": sequential_steps(cfg, np.asarray(steps), np.asarray(episodes))[0],
               "evaluate": cfg.eval_steps}
        traced = []
        for name, f in programs.items():
            folder = f"{args.trace}/{name.split()[0]}"  # iterate, collect, evaluate
            wall = kernel_trace.trace_call(f, hp, state, log_dir=folder)
            traced.append((name, wall, seq.get(name), kernel_trace.summarize(folder)))
        print(f"\nwhere the device time goes (one traced call each, compiled; traces in {args.trace})")
        kernel_trace.print_summaries(traced)
    return 0


def sequential_steps(cfg, steps, episodes):
    """``(sequential env steps, envs a lane)`` of a round's collection (``floors``)."""
    if cfg.wave_width:  # B = 1; the batch is E episodes a lane, for whole waves
        waves = -(-int(episodes.max()) // cfg.wave_width)
        return waves * cfg.episode_limit, cfg.wave_width
    return int(steps.max()), cfg.n_envs


def floors(args, cfg, hp, session, state, steps, episodes, rows, learn_s) -> None:
    """Print each phase against its floor (module docstring). With episodes side by side
    (``cfg.wave_width`` = E), collection's floor is the bare step at batch lanes x E for
    ``episode_limit`` steps a wave, as many waves as the lane that took most episodes
    needed: an upper bound of the steps the waves ran (a wave stops once the round's end
    is known), so the ratio is a lower bound."""
    from rnd_dagger_jax import networks, rnd

    ro = session.rollout
    lanes = int(np.prod(steps.shape))  # methods x seeds
    e = cfg.n_eval_episodes
    a_shape = action_shape(ro)
    seq, n_envs = sequential_steps(cfg, steps, episodes)
    executed = seq * lanes * n_envs
    labelled = int(steps.sum()) * (1 if cfg.wave_width else n_envs)
    collect_floor = bare_steps(ro, lanes * n_envs, seq, a_shape)
    eval_floor = bare_steps(ro, lanes * e, cfg.eval_steps, a_shape)

    obs_dim = state.stats.mean.shape[-1]
    lr = float(np.max(np.asarray(hp.bc_lr)))
    policy = networks.policy_network(cfg.policy_hidden, cfg.action_space.out_size)
    bc_fit = lambda n: bare_fit(policy, obs_dim, cfg.action_space.out_size, n, lr, cfg.bc_updates,
                                cfg.bc_batch_size)
    trains_rnd = gates.computes_rnd(cfg)
    fitted, read, rnd_fitted, rnd_read = fit_counts(args.methods, args.seeds, cfg.n_members, trains_rnd, args.fits)
    bc_floor = bc_fit(fitted)
    rnd_floor = 0.0
    if trains_rnd:
        _, predictor = networks.rnd_networks(cfg.rnd_hidden, cfg.rnd_layers, cfg.rnd_out)
        width = rnd.input_width(rnd.input_spec(cfg), obs_dim, cfg.history_length + 1)
        rnd_fit = lambda n: bare_fit(predictor, width, cfg.rnd_out, n, float(np.max(np.asarray(hp.rnd_lr))),
                                     cfg.rnd_updates, cfg.rnd_batch_size) if n else 0.0
        rnd_floor = rnd_fit(rnd_fitted)
    read_floor = None
    if read < fitted or rnd_read < rnd_fitted:
        read_floor = bc_fit(read) + (rnd_fit(rnd_read) if rnd_read else 0.0)
    # learning's parts run in every lane (vmapped): their floors are every lane's fits
    every_bc, _, every_rnd, _ = fit_counts(args.methods, args.seeds, cfg.n_members, trains_rnd, "every")
    parts_floors = ((bc_floor, rnd_floor) if (every_bc, every_rnd) == (fitted, rnd_fitted)
                    else (bc_fit(every_bc), rnd_fit(every_rnd) if trains_rnd else 0.0))
    collect_s, eval_s = rows["collect"][1], rows["evaluate"][1]
    print(f"\nfloors at the same batch ({lanes} lanes; collection {executed} env steps executed at "
          f"batch {lanes * n_envs}, {labelled} of them "
          + ("taken by the rounds (the rest computed past their ends); " if cfg.wave_width
             else "in lanes still collecting; ") + "evaluation "
          f"{lanes * e * cfg.eval_steps} at batch {lanes * e}; BC {cfg.bc_updates} steps of "
          f"{fitted} MLPs {tuple(cfg.policy_hidden)} at batch {cfg.bc_batch_size}"
          + (f"; RND {cfg.rnd_updates} steps at batch {cfg.rnd_batch_size}" if rnd_floor else "") + ")")
    print(f"fits a round: BC {fitted} MLPs, {read} of them read by their methods; "
          f"RND {rnd_fitted} predictors, {rnd_read} read")
    print("| phase | session (s) | floor (s) | session / floor |")
    print("|---|---:|---:|---:|")
    phases = [("collect", collect_s, collect_floor), ("evaluate", eval_s, eval_floor),
              ("learning", learn_s, bc_floor + rnd_floor)]
    if read_floor is not None:
        phases.append(("learning against the fits read", learn_s, read_floor))
    for name, got, floor in phases:
        print(f"| {name} | {got:.4g} | {floor:.4g} | {got / max(floor, 1e-9):.2f}x |")
    print(f"collection: {executed / collect_s:,.0f} env steps/s executed against the bare step's "
          f"{executed / collect_floor:,.0f}; learning floor = BC {bc_floor:.2f} s + RND {rnd_floor:.2f} s")
    learning_parts(hp, session, state, learn_s, *parts_floors)


def fit_counts(methods, seeds: int, n_members: int, trains_rnd: bool, fits: str):
    """A round's fits in a vmapped program of ``methods`` x ``seeds`` lanes: ``(policy MLPs
    fitted, of them read by their methods, RND predictors fitted, of them read)``. A method
    reading the ensemble's doubt reads N members, the other methods that collect member 0,
    BC (which never refits) none; only those whose gate uses RND read the predictor
    (gates.METHOD_PROPERTIES; BENCHMARKS.md, "The extra members on an accelerator"). With
    ``fits`` every, every lane fits every member and (where the program trains it) the
    predictor; with read (``Session.iterate_rows``), what is read."""
    props = [gates.METHOD_PROPERTIES[m] for m in methods]
    read = seeds * sum((n_members if p.uses_ensemble_doubt else 1) * p.collects for p in props)
    rnd_read = seeds * sum(p.uses_rnd and p.collects for p in props) if trains_rnd else 0
    if fits == "every":
        return len(methods) * seeds * n_members, read, len(methods) * seeds if trains_rnd else 0, rnd_read
    return read, read, rnd_read, rnd_read


def learning_parts(hp, session, state, learn_s, bc_floor, rnd_floor) -> None:
    """Print learning broken down (module docstring): each part vmapped over methods and
    seeds as the vmapped program runs it, timed on its second call."""
    # the session's own fits (``Session.fit_parts``), with the keys its ``learn`` would split
    def bc_fit(hp_m, s):
        parts = session.fit_parts(hp_m, s, s.key)
        return parts.fit_bc(parts.start)

    def rnd_fit(hp_m, s):
        return session.fit_parts(hp_m, s, s.key).fit_rnd()

    # each part returns everything it computes (the refitted state, thresholds included):
    # what a program does not return, XLA drops from it
    lanes = lambda f: jax.jit(jax.vmap(jax.vmap(f, in_axes=(None, 0)), in_axes=(0, 0)))
    parts = [("Session.learn (statistics, BC, RND, thresholds)",
              timed(lanes(lambda h, s: session.learn(h, s, s.key)), hp, state)[2], bc_floor + rnd_floor),
             ("BC fit as the session calls it (bc.train)", timed(lanes(bc_fit), hp, state)[2], bc_floor)]
    if rnd_floor:
        parts.append(("RND fit as the session calls it (rnd.train)", timed(lanes(rnd_fit), hp, state)[2], rnd_floor))
    learn_part = parts[0][1]
    fits = sum(got for _, got, _ in parts[1:])
    print("\nlearning, broken down (each part alone, every lane)")
    print("| part | session (s) | floor (s) | session / floor |")
    print("|---|---:|---:|---:|")
    for name, got, floor in parts:
        print(f"| {name} | {got:.4g} | {floor:.4g} | {got / max(floor, 1e-9):.2f}x |")
    print(f"| statistics and thresholds (learn - fits) | {learn_part - fits:.4g} | | |")
    print(f"| the round's bookkeeping (learning - learn) | {learn_s - learn_part:.4g} | | |")


if __name__ == "__main__":
    sys.exit(main())

"""Play the expert: a person drives when RND-DAgger's gate calls them (or takes over at will,
HG-DAgger), the game runs faster than real time while the policy drives alone.

    python -m experiments.play --env racecar|maze --method rnd_dagger|hg_dagger
        [--expert keyboard|oracle] [--speedup 20] [--countdown 1.5] [--preset quick|paper|tiny]
        [--rounds K] [--labels T] [--initial-labels N0] [--seed 0] [--out results/play-...]
        [--resume] [--keys experiments/play_keys.toml] [--clock real|virtual] [--headless]
        [--no-sound] [--no-evaluate] [--autosave 60] [--fps 30]

The loop is ``experiments/runner/play/app.py``; keys are mapped in ``experiments/play_keys.toml``.
Output in ``--out``: ``metrics.json`` (the benchmark's schema and the person's wall-clock
time), ``frames/round_NN.jsonl`` (one record per frame: who drove, labelled, the measure and
its threshold, is_intervention / teleop_action, the frame's wall time), ``person_time.png``
(the paper's Fig. 5b), ``performance_vs_dataset.png`` and the checkpoint ``--resume`` reads.
Bad flags exit with code 2 before anything is built.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys

from experiments.runner.cli import EXIT_BAD_INPUT


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="racecar", help="racecar or maze")
    ap.add_argument("--method", default="rnd_dagger", help="rnd_dagger or hg_dagger")
    ap.add_argument("--expert", default="keyboard",
                    help="keyboard (a person) or oracle (the env's oracle plays the person)")
    ap.add_argument("--speedup", type=float, default=20.0,
                    help="game speed while the policy drives alone (x real time)")
    ap.add_argument("--countdown", type=float, default=1.5, help="seconds of warning before the person drives")
    ap.add_argument("--preset", default="quick", help="the benchmark preset the sizes and fits come from")
    ap.add_argument("--rounds", type=int, default=None, help="K collection rounds (default: the preset's)")
    ap.add_argument("--labels", type=int, default=None, help="T labels a round (default: the preset's)")
    ap.add_argument("--initial-labels", type=int, default=None, help="N0 labels of D0 (default: the preset's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=pathlib.Path, default=None, help="default: results/play-ENV-METHOD-EXPERT")
    ap.add_argument("--resume", action="store_true", help="continue the session in --out from its last checkpoint")
    ap.add_argument("--keys", type=pathlib.Path, default=None,
                    help="the key map (default: experiments/play_keys.toml)")
    ap.add_argument("--clock", default="real", help="real, or virtual (no waiting; --expert oracle only)")
    ap.add_argument("--headless", action="store_true", help="no window (SDL's dummy video driver)")
    ap.add_argument("--no-sound", action="store_true")
    ap.add_argument("--no-evaluate", action="store_true", help="do not evaluate the policy between rounds")
    ap.add_argument("--autosave", type=float, default=60.0, help="seconds of play between checkpoints (0: off)")
    ap.add_argument("--fps", type=float, default=30.0, help="pictures a second")
    return ap.parse_args(argv)


def config(args):
    from experiments.runner.play.app import PlayConfig
    from experiments.runner.play.controls import DEFAULT_KEYS
    return PlayConfig(env=args.env, method=args.method, expert=args.expert, preset=args.preset,
                      rounds=args.rounds, labels=args.labels, initial_labels=args.initial_labels,
                      speedup=args.speedup, countdown=args.countdown, seed=args.seed, out=args.out,
                      resume=args.resume, keys=args.keys or DEFAULT_KEYS, clock=args.clock, fps=args.fps,
                      autosave=args.autosave, sound=not args.no_sound,
                      evaluate=not args.no_evaluate).check()


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        cfg = config(args)
        if args.headless and cfg.expert != "oracle":
            raise ValueError("--headless is invalid with --expert keyboard; allowed: --headless with "
                             "--expert oracle (a person needs the window)")
        from experiments.runner.play.app import check_out
        check_out(cfg)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.headless:
        os.environ["SDL_VIDEODRIVER"] = "dummy"
        os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

    import jax
    cache = os.environ.get("RND_DAGGER_JAX_CACHE", str(pathlib.Path.home() / ".cache" / "rnd_dagger_jax" / "xla"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

    from experiments.runner.play.app import PlayApp
    try:
        app = PlayApp(cfg)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return app.run()


if __name__ == "__main__":
    sys.exit(main())
